"""Soft Actor-Critic and its learning-from-demonstration variants SACfD, SACBC and SAC(λ).

One agent, one update; the variant (``SACConfig.variant``) only adds terms:

- ``"sac"``: SAC (Haarnoja et al. 2018) with twin Q critics, Polyak-averaged target critics, a
  reparameterised tanh-Gaussian actor and a fixed or learned temperature α (target entropy
  −|A|). Paper 000's "SAC-d" is this agent on a dense-reward env; it has no code of its own.
- ``"sacfd"``: the replay buffer starts out holding the demonstrations, which are overwritten
  like any other transition once the buffer is full (paper 000, Table II note). SACBC and
  SAC(λ) start from the same buffer (the paper uses one set-up for every method).
- ``"sacbc"``: the actor loss gains a behaviour-cloning term on a demonstration batch (from a
  fixed copy of the demonstrations),
  ``bc_weight · mean (tanh(μ_θ(o_D)) − a_D)²`` (the deterministic action against the demo's,
  averaged over the batch and the action dimensions).
- ``"sac_lambda"``: SAC(λ) of paper 000 (Lee et al.). A discriminator D_w(o, a, log π_θ(a|o))
  augments the critics, Q̃ = Q − λ·log(1 − D) (eq. 4), in both the critic target and the actor
  loss (Sec. IV-C); D is trained with the positive-unlabeled objective of eq. (5), demonstrations
  being the positives and the replay buffer the unlabeled data; the positive set and the
  class prior η adapt as the agent beats the demonstrations' lap time (Sec. IV-B).

Where each equation of paper 000 lives:

- eq. (4), augmented critic Q̃ ............ `augmented_q_value` (used by `SAC.augmented_q`)
- eq. (5), PU discriminator objective L_D .. `pu_objective` (used by `SAC.discriminator_loss`)
- Sec. IV-C step 2, critic loss L_Q, ỹ .... `augmented_critic_target`, `SAC.critic_loss`
- Sec. IV-C step 3, actor loss L_π ........ `SAC.actor_loss`
- Sec. IV-B, adaptive prior ............... `beats_threshold`, `class_prior`, `adaptive_prior`;
  `SAC.end_episode` (promotion), `SAC.update_prior` (η)
- Algorithm 1, one gradient step ......... `SAC.update`; the outer loop is `train`

Spaces: any Gymnasium env with a Box observation (flattened) and a bounded Box action. The
actor acts in [-1, 1]^|A|; `SAC.act` rescales to the env's bounds, and the replay buffer stores
the [-1, 1] action.

Demonstrations: a dict of numpy arrays, one row per transition (see `racelab.agents.common`)::

    obs (N, *obs_shape), action (N, |A|) in env units, reward (N,), next_obs (N, *obs_shape),
    terminated (N,) bool, truncated (N,) bool, episode_id (N,) int,
    and optionally episode_lap_time (E,) float, indexed by episode id, NaN if no lap was completed.

`racelab.agents.common.collect_demonstrations(policy, env, episodes)` writes this format.
"""
from __future__ import annotations

import copy
import csv
import io
import math
import random
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm.auto import tqdm

from racelab.agents.common import (PROMOTED, ReplayBuffer, check_demonstrations, first_lap_time, flat_dim,
                                   load_checkpoint, read_tagged, mlp, save_checkpoint, seed_everything)
from racelab.atomic import append_line, atomic_write, truncate, write_text

VARIANTS = ("sac", "sacfd", "sacbc", "sac_lambda")
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
ATANH_EPS = 1e-3  # |a| <= 1 - eps before atanh, so log π of a saturated action stays finite
CSV_COLUMNS = ("env_step", "episode", "return", "length", "lap_completed", "lap_time_s", "wall_s")
# losses.csv, beside the log: one row per episode that had gradient steps, each loss averaged over them.
LOSS_COLUMNS = ("env_step", "episode", "updates", "loss_q", "loss_pi", "alpha", "loss_alpha", "loss_disc", "loss_bc",
                "q_mean")


@dataclass
class SACConfig:
    """All hyper-parameters. Defaults are scaled for a 2-core CPU; paper 000's values (Table II
    and Appendix A) are given in the comments where they differ."""

    variant: str = field(default="sac", metadata={"help": "one of VARIANTS"})
    hidden: tuple[int, ...] = field(default=(256, 256), metadata={
        "help": "actor and critic hidden layer sizes; paper: [2048, 2048, 1024, 512]", "min": 1, "max": 4096})
    disc_hidden: tuple[int, ...] = field(default=(256, 256), metadata={
        "help": "sac_lambda: discriminator hidden layer sizes; paper: [1024, 512, 128, 64]", "min": 1, "max": 4096})
    gamma: float = field(default=0.99, metadata={"help": "discount γ; paper: 1.00", "min": 0.0, "max": 1.0})
    polyak: float = field(default=0.995, metadata={
        "help": "ρ in target ← ρ·target + (1 − ρ)·online; the paper's value", "min": 0.0, "max": 1.0})
    alpha: float = field(default=0.2, metadata={
        "help": "temperature α: fixed, or the initial value when autotune; paper: 0.01", "min": 0.0})
    autotune: bool = field(default=True, metadata={"help": "learn α towards the target entropy −|A|"})
    lr_actor: float = field(default=3e-4, metadata={"help": "actor learning rate; paper: 1e-3", "min": 0.0})
    lr_critic: float = field(default=3e-4, metadata={"help": "critic learning rate; paper: 1e-3", "min": 0.0})
    lr_alpha: float = field(default=3e-4, metadata={"help": "temperature learning rate; paper: 1e-4", "min": 0.0})
    lr_disc: float = field(default=3e-4, metadata={"help": "discriminator learning rate; paper: 1e-4", "min": 0.0})
    batch_size: int = field(default=256, metadata={"help": "transitions per gradient step; paper: 1024", "min": 1, "max": 65_536})
    buffer_size: int = field(default=1_000_000, metadata={"help": "replay buffer capacity; paper: 1e6", "min": 1, "max": 10**8})
    learning_starts: int = field(default=1000, metadata={
        "help": "env steps of uniform random actions before the first update", "min": 0, "max": 10**9})
    update_every: int = field(default=1, metadata={"help": "env steps between rounds of updates; paper: 2000",
                                                   "min": 1, "max": 10**9})
    gradient_steps: int = field(default=1, metadata={"help": "gradient steps per round; paper: 300", "min": 1, "max": 10_000})
    bc_weight: float = field(default=1.0, metadata={"help": "sacbc: weight of the behaviour-cloning term",
                                                    "min": 0.0})
    lam: float = field(default=0.1, metadata={"help": "sac_lambda: λ of eq. (4); paper: 0.1", "min": 0.0})
    disc_every: int = field(default=1, metadata={
        "help": "sac_lambda: a discriminator step every k gradient steps; paper: 100 per 300 → 3", "min": 1, "max": 10**6})
    eta: float = field(default=0.5, metadata={
        "help": "sac_lambda: class prior η of eq. (5); the initial value when adaptive_prior", "min": 0.0, "max": 1.0})
    adaptive_prior: bool = field(default=True, metadata={
        "help": "sac_lambda: promote fast agent episodes, recompute η (Sec. IV-B)"})
    lap_time_threshold: float | None = field(default=None, metadata={
        "help": "promotion threshold (s); None: the demos' mean lap time", "min": 0.0})
    pu_nonnegative: bool = field(default=False, metadata={
        "help": "Kiryo et al.'s clamp of the negative-class risk; NOT in eq. (5)"})


# ----------------------------------------------------------------------------------------------
# Networks
# ----------------------------------------------------------------------------------------------
def tanh_gaussian_log_prob(mu: torch.Tensor, log_std: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """log π(a|o) of a = tanh(u), u ~ N(μ, σ²), summed over action dimensions.

    Change of variables: log π(a|o) = log N(u; μ, σ) − Σ log(1 − tanh²(u)), with the stable form
    log(1 − tanh²(u)) = 2·(log 2 − u − softplus(−2u)).
    """
    gauss = -0.5 * ((u - mu) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    return (gauss - 2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)


@contextmanager
def frozen(*modules):
    """No gradients into ``modules``' parameters inside the block (None entries are skipped): the actor
    step differentiates through the critics (and discriminator) without writing their ``.grad``."""
    params = [p for m in modules if m is not None for p in m.parameters()]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class Actor(nn.Module):
    """Tanh-Gaussian policy: â_θ(o) = tanh(μ_θ(o) + σ_θ(o) ⊙ ξ), ξ ~ N(0, I) (paper 000, eq. (1))."""

    def __init__(self, obs_dim: int, act_dim: int, hidden):
        super().__init__()
        self.trunk = mlp([obs_dim, *hidden], output_activation=nn.ReLU)
        self.mu = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)

    def _dist(self, obs):
        h = self.trunk(obs)
        return self.mu(h), self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, obs: torch.Tensor, deterministic: bool = False):
        """(â, log π(â|o)); reparameterised, so both carry gradients to θ. Deterministic: tanh(μ)."""
        mu, log_std = self._dist(obs)
        u = mu if deterministic else mu + log_std.exp() * torch.randn_like(mu)
        return torch.tanh(u), tanh_gaussian_log_prob(mu, log_std, u)

    def log_prob(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """log π(a|o) of a given action a in [-1, 1] (e.g. a demonstration's)."""
        mu, log_std = self._dist(obs)
        return tanh_gaussian_log_prob(mu, log_std, torch.atanh(action.clamp(-1 + ATANH_EPS, 1 - ATANH_EPS)))


class QNet(nn.Module):
    """Q_φ(o, a)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden):
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden, 1])

    def forward(self, obs, action):
        return self.net(torch.cat([obs, action], -1)).squeeze(-1)


class Discriminator(nn.Module):
    """The logit U_w(o, a, log π(a|o)); D_w = sigmoid(U_w) (paper 000, eq. (3) and (5))."""

    def __init__(self, obs_dim: int, act_dim: int, hidden):
        super().__init__()
        self.net = mlp([obs_dim + act_dim + 1, *hidden, 1])

    def forward(self, obs, action, logp):
        return self.net(torch.cat([obs, action, logp.unsqueeze(-1)], -1)).squeeze(-1)


def pu_objective(logit_pos: torch.Tensor, logit_unl: torch.Tensor, eta: float, nonnegative: bool = False):
    """Eq. (5), the discriminator's objective, to be MAXIMISED over w:

        L_D = η·E_D[log D] + E_B[log(1 − D)] − η·E_D[log(1 − D)]

    with D = sigmoid(U) on the positives (``logit_pos``, from the positive set D) and on the
    unlabeled data (``logit_unl``, from the agent's buffer B); log D = logsigmoid(U) and
    log(1 − D) = logsigmoid(−U). This is the unbiased PU estimator exactly as eq. (5) writes it.
    ``nonnegative=True`` is an option outside the paper (Kiryo et al. 2017): the negative-class
    part E_B[log(1 − D)] − η·E_D[log(1 − D)], which estimates (1 − η)·E_neg[log(1 − D)] ≤ 0, is
    clamped at 0 from above.
    """
    negative_part = F.logsigmoid(-logit_unl).mean() - eta * F.logsigmoid(-logit_pos).mean()
    if nonnegative:
        negative_part = negative_part.clamp(max=0.0)
    return eta * F.logsigmoid(logit_pos).mean() + negative_part


def augmented_q_value(q: torch.Tensor, disc_logit: torch.Tensor, lam: float) -> torch.Tensor:
    """Eq. (4): Q̃(o, a) = Q(o, a) − λ·log(1 − D_w(o, a, log π(a|o))), with D_w = sigmoid(U_w).

    Written with the logit, −log(1 − sigmoid(U)) = −logsigmoid(−U) = softplus(U), which is smooth
    and never infinite: its gradient reaches a and log π (hence θ) through U.
    """
    return q - lam * F.logsigmoid(-disc_logit)


def augmented_critic_target(reward, terminated, q1_next, q2_next, disc_logit_next, next_logp, gamma: float,
                            alpha, lam: float) -> torch.Tensor:
    """The critics' regression target of SAC(λ) (Sec. IV-C step 2, eq. (4) inside SAC's soft target):

        ỹ = r + γ·(1 − d)·[Q̃(o', â') − α·log π(â'|o')],  Q̃ = min(Q_φ̄1, Q_φ̄2) − λ·log(1 − D_w),

    for â' ~ π_θ(·|o') with log-probability ``next_logp``; ``q1_next``, ``q2_next`` are the target
    critics at (o', â') and ``disc_logit_next`` is U_w(o', â', log π(â'|o')). d = ``terminated``
    (a time-limit truncation still bootstraps). With ``disc_logit_next=None`` (or λ = 0) this is
    plain SAC's target.
    """
    q_next = torch.min(q1_next, q2_next)
    if disc_logit_next is not None:
        q_next = augmented_q_value(q_next, disc_logit_next, lam)
    return reward + gamma * (1 - terminated) * (q_next - alpha * next_logp)


def beats_threshold(lap_time: float | None, threshold: float | None) -> bool:
    """Sec. IV-B: an agent episode joins the positives when it completed a lap faster than the
    threshold (by default the demonstrations' mean lap time)."""
    return lap_time is not None and threshold is not None and bool(lap_time < threshold)


def class_prior(n_positive: int, n_total: int) -> float:
    """η of eq. (5): the positives' (demonstrations' and promoted transitions') share of the data."""
    return n_positive / n_total


def adaptive_prior(lap_times, lengths, threshold: float | None, n_demo: int) -> tuple[np.ndarray, float]:
    """The adaptive prior over a replay buffer holding ``n_demo`` demonstration transitions and the
    agent's episodes (``lengths[i]`` transitions each, lap time ``lap_times[i]``, NaN or None when
    no lap was completed): which episodes are promoted, and the class prior η that follows.

        promoted_i = (lap_time_i < threshold),  η = (n_demo + Σ_promoted length_i) / (n_demo + Σ length_i)

    This is what `SAC.end_episode` and `SAC.update_prior` compute step by step (as long as the
    ring has not started to overwrite old transitions).
    """
    promoted = np.array([beats_threshold(None if t is None or not np.isfinite(t) else float(t), threshold)
                         for t in lap_times], dtype=bool)
    lengths = np.asarray(lengths, dtype=np.int64)
    return promoted, class_prior(n_demo + int(lengths[promoted].sum()), n_demo + int(lengths.sum()))


# ----------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------
class SAC:
    """SAC and its demonstration variants; see the module docstring.

    ``demonstrations`` (module docstring format) are needed for every variant but "sac" when
    training; an agent built without them (e.g. by `SAC.load`) can still act.
    """

    kind = "sac"

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, config: SACConfig | None = None,
                 demonstrations: dict | None = None, seed: int | None = None):
        for name, space in (("observation", observation_space), ("action", action_space)):
            if not isinstance(space, gym.spaces.Box):
                raise ValueError(f"SAC needs a Box {name} space, got {space} (a Dict observation can be "
                                 "flattened with gymnasium.wrappers.FlattenObservation)")
        if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
            raise ValueError(f"SAC needs a bounded action space, got {action_space}")
        self.config = c = config or SACConfig()
        if c.variant not in VARIANTS:
            raise ValueError(f"unknown variant {c.variant!r}; choose one of {VARIANTS}")
        self.observation_space, self.action_space = observation_space, action_space
        obs_dim, act_dim = flat_dim(observation_space), flat_dim(action_space)
        self.act_low = action_space.low.astype(np.float32).ravel()
        self.act_high = action_space.high.astype(np.float32).ravel()

        self.actor = Actor(obs_dim, act_dim, c.hidden)
        self.q1, self.q2 = QNet(obs_dim, act_dim, c.hidden), QNet(obs_dim, act_dim, c.hidden)
        self.q1_target, self.q2_target = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        for p in (*self.q1_target.parameters(), *self.q2_target.parameters()):
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.lr_actor)
        self.critic_opt = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=c.lr_critic)
        self.log_alpha = torch.tensor(math.log(c.alpha), requires_grad=c.autotune)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=c.lr_alpha) if c.autotune else None
        self.target_entropy = -float(act_dim)
        self.disc = self.disc_opt = None
        if c.variant == "sac_lambda":
            self.disc = Discriminator(obs_dim, act_dim, c.disc_hidden)
            self.disc_opt = torch.optim.Adam(self.disc.parameters(), lr=c.lr_disc)
        self.eta = c.eta
        self.n_updates = 0
        self.metadata: dict = {}  # what `save` was given, restored by `load`

        # Paper 000 (Table II) initialises the replay buffer with the demonstrations for every method,
        # to be overwritten as it fills: so they go into the main ring, where the critics learn from
        # them and where SAC(λ)'s positives are the slots labelled DEMO or PROMOTED. SACBC also keeps
        # a fixed copy for its behaviour-cloning batches.
        n_demo = check_demonstrations(demonstrations) if demonstrations is not None else 0
        keep_copy = c.variant == "sacbc"
        self.buffer = ReplayBuffer(obs_dim, act_dim, c.buffer_size, demo_capacity=n_demo if keep_copy else 0,
                                   seed=seed)
        self.lap_time_threshold = c.lap_time_threshold
        if demonstrations is not None and c.variant != "sac":
            self.buffer.add_demonstrations(demonstrations, fixed=False, normalize_action=self.normalize_action)
            if keep_copy:
                self.buffer.add_demonstrations(demonstrations, fixed=True, normalize_action=self.normalize_action)
            laps = np.asarray(demonstrations.get("episode_lap_time", []), float)
            if self.lap_time_threshold is None and np.isfinite(laps).any():
                self.lap_time_threshold = float(np.nanmean(laps))

    # --- acting -------------------------------------------------------------------------------
    def normalize_action(self, action: np.ndarray) -> np.ndarray:
        """Env units -> [-1, 1] (clipped)."""
        return np.clip(2 * (action - self.act_low) / (self.act_high - self.act_low) - 1, -1, 1).astype(np.float32)

    def to_env_action(self, action: np.ndarray) -> np.ndarray:
        """[-1, 1] -> env units."""
        return (self.act_low + (action + 1) * 0.5 * (self.act_high - self.act_low)).reshape(self.action_space.shape)

    def act(self, obs, deterministic: bool = False) -> np.ndarray:
        """An action for one observation, in the env's units; deterministic uses tanh(μ)."""
        with torch.no_grad():
            a, _ = self.actor(torch.as_tensor(np.ravel(obs), dtype=torch.float32), deterministic)
        return self.to_env_action(a.numpy())

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    # --- losses -------------------------------------------------------------------------------
    def augmented_q(self, q: torch.Tensor, obs, action, logp) -> torch.Tensor:
        """Eq. (4) with this agent's discriminator and λ (`augmented_q_value`); plain Q for every
        variant but sac_lambda."""
        if self.disc is None:
            return q
        return augmented_q_value(q, self.disc(obs, action, logp), self.config.lam)

    def discriminator_loss(self, batch: dict, positives: dict) -> torch.Tensor:
        """−L_D of eq. (5): positives from the positive set, unlabeled from the agent's buffer;
        the log π input is computed with θ fixed."""
        with torch.no_grad():
            logp_pos = self.actor.log_prob(positives["obs"], positives["action"])
            logp_unl = self.actor.log_prob(batch["obs"], batch["action"])
        logit_pos = self.disc(positives["obs"], positives["action"], logp_pos)
        logit_unl = self.disc(batch["obs"], batch["action"], logp_unl)
        return -pu_objective(logit_pos, logit_unl, self.eta, self.config.pu_nonnegative)

    def critic_target(self, batch: dict) -> torch.Tensor:
        """ỹ(r, o', d) = r + γ(1 − d)·[min_i Q̃_φ̄i(o', â') − α·log π(â'|o')], â' ~ π_θ(·|o'), with the
        target critics φ̄ (Sec. IV-C step 2). For SAC, Q̃ = Q and this is SAC's soft target."""
        next_obs = batch["next_obs"]
        with torch.no_grad():
            next_action, next_logp = self.actor(next_obs)
            q1_next, q2_next = self.q1_target(next_obs, next_action), self.q2_target(next_obs, next_action)
            logit = self.disc(next_obs, next_action, next_logp) if self.disc is not None else None
            return augmented_critic_target(batch["reward"], batch["terminated"], q1_next, q2_next, logit, next_logp,
                                           self.config.gamma, self.alpha, self.config.lam)

    def critic_loss(self, batch: dict) -> tuple[torch.Tensor, float]:
        """L_Q = Σ_i E_B[(Q̃_φi(o, a) − ỹ)²] (Sec. IV-C step 2). With D fixed, Q̃_φi − Q_φi does not
        depend on φ_i: it shifts each regression target by a constant. Returns (L_Q, mean Q_φ1 on the batch)."""
        obs, action = batch["obs"], batch["action"]
        y = self.critic_target(batch)
        with torch.no_grad():
            shift = self.augmented_q(torch.zeros_like(y), obs, action, self.actor.log_prob(obs, action))
        q1 = self.q1(obs, action)
        return F.mse_loss(q1 + shift, y) + F.mse_loss(self.q2(obs, action) + shift, y), q1.detach().mean().item()

    def actor_loss(self, obs: torch.Tensor, demo: dict | None = None):
        """L_π = E_B[α·log π(â|o) − min_i Q̃_φi(o, â)] (Sec. IV-C step 3; eq. (4) without its last
        term, which the practical algorithm drops), plus for sacbc the behaviour-cloning term
        bc_weight·mean_D[(tanh(μ_θ(o)) − a)²]. Returns (loss, log π(â|o), bc term or None)."""
        action, logp = self.actor(obs)
        q = torch.min(self.q1(obs, action), self.q2(obs, action))
        loss = (self.alpha * logp - self.augmented_q(q, obs, action, logp)).mean()
        bc = None
        if self.config.variant == "sacbc":
            bc = F.mse_loss(self.actor(demo["obs"], deterministic=True)[0], demo["action"])
            loss = loss + self.config.bc_weight * bc
        return loss, logp, bc

    # --- one gradient step (Algorithm 1, inner loop) ------------------------------------------
    def sample_batches(self) -> tuple[dict, dict | None]:
        """(batch from the main ring, demonstration batch or None): the positives (demonstrations
        and promoted transitions) for sac_lambda, the fixed demonstration copy for sacbc."""
        batch = self.buffer.sample(self.config.batch_size, "main")
        source = {"sacbc": "demo", "sac_lambda": "positive"}.get(self.config.variant)
        return batch, self.buffer.sample(self.config.batch_size, source) if source else None

    def update(self, batch: dict, demo: dict | None = None) -> dict[str, float]:
        """One gradient step in Algorithm 1's order: discriminator (sac_lambda, every disc_every
        steps), critics, actor (with the critics and D frozen: L_π moves θ only), temperature α,
        target critics, class prior η. Returns the losses, α and the batch's mean Q_φ1."""
        c, info = self.config, {}
        if demo is None and c.variant in ("sacbc", "sac_lambda"):
            raise ValueError(f"variant {c.variant!r} needs a demonstration batch: update(batch, demo)")
        if self.disc is not None and self.n_updates % c.disc_every == 0:
            loss_d = self.discriminator_loss(batch, demo)
            self.disc_opt.zero_grad()
            loss_d.backward()
            self.disc_opt.step()
            info["loss_disc"] = loss_d.item()

        loss_q, info["q_mean"] = self.critic_loss(batch)
        self.critic_opt.zero_grad()
        loss_q.backward()
        self.critic_opt.step()

        with frozen(self.q1, self.q2, self.disc):
            loss_pi, logp, bc = self.actor_loss(batch["obs"], demo)
            self.actor_opt.zero_grad()
            loss_pi.backward()
        self.actor_opt.step()

        if self.alpha_opt is not None:  # J(α) = E[−α·(log π + target entropy)], minimised in log α
            loss_alpha = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
            self.alpha_opt.zero_grad()
            loss_alpha.backward()
            self.alpha_opt.step()
            info["loss_alpha"] = loss_alpha.item()

        with torch.no_grad():  # φ̄ ← ρ·φ̄ + (1 − ρ)·φ
            for net, target in ((self.q1, self.q1_target), (self.q2, self.q2_target)):
                for p, p_target in zip(net.parameters(), target.parameters()):
                    p_target.lerp_(p, 1 - c.polyak)
        self.update_prior()
        self.n_updates += 1
        info.update(loss_q=loss_q.item(), loss_pi=loss_pi.item(), alpha=self.alpha.item())
        if bc is not None:
            info["loss_bc"] = bc.item()
        return info

    # --- adaptive prior (Sec. IV-B) -------------------------------------------------------------
    def end_episode(self, episode: int, lap_time: float | None) -> int:
        """Promote the agent's transitions of ``episode`` to positives when its lap time beat the
        threshold (sac_lambda with adaptive_prior); returns how many were promoted."""
        if (self.disc is None or not self.config.adaptive_prior
                or not beats_threshold(lap_time, self.lap_time_threshold)):
            return 0
        return self.buffer.label_episode(episode, PROMOTED)

    def update_prior(self) -> None:
        """η ← the positives' share of the replay buffer the discriminator sees (`class_prior`)."""
        if self.disc is not None and self.config.adaptive_prior:
            b = self.buffer
            self.eta = class_prior(b.n_positive, b.n_demo + b.n_main)

    # --- checkpoints --------------------------------------------------------------------------
    MODULES = ("actor", "q1", "q2", "q1_target", "q2_target", "actor_opt", "critic_opt")
    NETWORKS = ("actor", "q1", "q2", "q1_target", "q2_target", "disc")

    def _modules(self) -> tuple[str, ...]:
        return self.MODULES + (("alpha_opt",) if self.alpha_opt else ()) + (("disc", "disc_opt") if self.disc else ())

    def save(self, path, metadata: dict | None = None) -> Path:
        """Save config, networks, optimisers, α, η and spaces (not the replay buffer)."""
        spaces = {name: {"low": s.low.tolist(), "high": s.high.tolist(), "dtype": str(s.dtype)}
                  for name, s in (("observation", self.observation_space), ("action", self.action_space))}
        return save_checkpoint(path, self.kind, asdict(self.config),
                               {n: getattr(self, n).state_dict() for n in self._modules()}, metadata, spaces=spaces,
                               log_alpha=self.log_alpha.detach(), eta=self.eta, n_updates=self.n_updates,
                               lap_time_threshold=self.lap_time_threshold)

    @classmethod
    def load(cls, path) -> "SAC":
        """Rebuild an agent saved by `save`. A checkpoint is data: its config and spaces are checked
        (types and bounds) before any network is built, and its weights must be finite; errors name
        the file and what is wrong."""
        ckpt = load_checkpoint(path, cls.kind, keys=("spaces", "log_alpha", "eta", "n_updates", "lap_time_threshold"),
                               state_dicts=cls.MODULES)
        config = config_from_checkpoint(path, ckpt["config"])
        if not isinstance(ckpt["spaces"], dict):
            raise ValueError(f"checkpoint {path}: 'spaces' is not a dict of the observation and action spaces")
        spaces = {k: box_from_checkpoint(path, k, ckpt["spaces"].get(k)) for k in ("observation", "action")}
        agent = cls(spaces["observation"], spaces["action"], config)
        unknown = set(ckpt["state_dicts"]) - set(agent._modules())
        if unknown:
            raise ValueError(f"checkpoint {path} holds state dicts {sorted(unknown)} that a {config.variant!r} agent "
                             f"does not have (it has {list(agent._modules())})")
        agent.load_training_state({**ckpt, "buffer": None}, path)
        agent.metadata = ckpt["metadata"]
        return agent

    def training_state(self) -> dict:
        """Everything `act` and `update` depend on, the replay buffer included (what resuming needs)."""
        return {"state_dicts": {n: getattr(self, n).state_dict() for n in self._modules()},
                "log_alpha": self.log_alpha.detach().clone(), "eta": self.eta, "n_updates": self.n_updates,
                "lap_time_threshold": self.lap_time_threshold, "buffer": self.buffer.state_dict()}

    def load_training_state(self, state: dict, path) -> None:
        """Restore `training_state` (``buffer`` None: keep this agent's buffer); ``path`` names the file
        in errors. Refuses non-finite weights, α or η."""
        for name, values in state["state_dicts"].items():
            try:
                getattr(self, name).load_state_dict(values)
            except (AttributeError, RuntimeError, ValueError, KeyError, TypeError) as err:
                raise ValueError(f"checkpoint {path}: state dict {name!r} does not fit the agent: {err}") from err
        for name in self.NETWORKS:
            for key, tensor in (getattr(self, name).state_dict().items() if getattr(self, name) is not None else ()):
                if tensor.is_floating_point() and not torch.isfinite(tensor).all():
                    raise ValueError(f"checkpoint {path}: {name}.{key} holds NaN or infinite weights (the run that "
                                     "wrote it diverged); use an earlier checkpoint")
        numbers = {"log_alpha": state["log_alpha"], "eta": state["eta"]}
        for name, value in numbers.items():
            if not (isinstance(value, (float, int, torch.Tensor)) and torch.isfinite(torch.as_tensor(value)).all()
                    and torch.as_tensor(value).numel() == 1):
                raise ValueError(f"checkpoint {path}: {name} must be one finite number, got {value!r}")
        with torch.no_grad():
            self.log_alpha.copy_(torch.as_tensor(state["log_alpha"]).reshape(()))
        self.eta, self.n_updates = float(state["eta"]), int(state["n_updates"])
        self.lap_time_threshold = state["lap_time_threshold"]
        if state["buffer"] is not None:
            self.buffer.load_state_dict(state["buffer"])


MAX_LAYERS = 8
MAX_SPACE_SIZE = 10**6  # entries of an observation or action vector


def _config_value_ok(f, value) -> bool:
    """`value` has the type of SACConfig field `f` and lies within its metadata "min"/"max" (the
    bounds the `train` options use too): a stranger's checkpoint cannot ask for a layer 10^9 wide."""
    default, low, high = f.default, f.metadata.get("min", -math.inf), f.metadata.get("max", math.inf)
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, str):
        return value in VARIANTS
    if isinstance(default, tuple):
        return (isinstance(value, (tuple, list)) and 1 <= len(value) <= MAX_LAYERS
                and all(isinstance(v, int) and not isinstance(v, bool) and low <= v <= high for v in value))
    if value is None:
        return default is None
    if isinstance(default, int):
        return number and int(value) == value and low <= value <= high
    return number and math.isfinite(value) and low <= value <= high


def config_from_checkpoint(path, values) -> SACConfig:
    """A SACConfig from a checkpoint's config dict, every field's type and bounds checked."""
    known = {f.name: f for f in fields(SACConfig)}
    if not isinstance(values, dict) or not set(values) <= set(known):
        raise ValueError(f"checkpoint {path} has unknown config keys "
                         f"{sorted(set(values) - set(known)) if isinstance(values, dict) else values!r}")
    for name, value in values.items():
        f = known[name]
        if not _config_value_ok(f, value):
            bounds = f" within [{f.metadata.get('min', '-inf')}, {f.metadata.get('max', 'inf')}]"
            raise ValueError(f"checkpoint {path}: config {name} = {value!r} is not a valid "
                             f"{type(f.default).__name__}{bounds if 'min' in f.metadata else ''}")
    return SACConfig(**{k: tuple(int(x) for x in v) if isinstance(known[k].default, tuple) else v
                        for k, v in values.items()})


def box_from_checkpoint(path, name: str, spec) -> gym.spaces.Box:
    """The Box space a checkpoint records as {low, high, dtype}, checked: float dtype, equal shapes,
    at most `MAX_SPACE_SIZE` entries, no NaN, low <= high."""
    try:
        low, high = np.asarray(spec["low"], np.float64), np.asarray(spec["high"], np.float64)
        dtype = {"float32": np.float32, "float64": np.float64}[spec["dtype"]]
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"checkpoint {path}: its {name} space is not a Box of float32 or float64 "
                         f"{{low, high, dtype}} ({type(err).__name__}: {err})") from err
    if low.shape != high.shape or low.ndim == 0 or low.size > MAX_SPACE_SIZE or np.isnan(low).any() \
            or np.isnan(high).any() or (low > high).any():
        raise ValueError(f"checkpoint {path}: its {name} space (low shape {low.shape}, high shape {high.shape}) needs "
                         f"equal shapes of 1 to {MAX_SPACE_SIZE} entries and low <= high without NaN")
    return gym.spaces.Box(low.astype(dtype), high.astype(dtype), dtype=dtype)


# ----------------------------------------------------------------------------------------------
# Training loop
# ----------------------------------------------------------------------------------------------
RESUME_FORMAT = "racelab-resume"


def _csv_line(columns, row: dict | None = None) -> str:
    text = io.StringIO()
    if row is None:
        csv.writer(text).writerow(columns)
    else:
        csv.DictWriter(text, columns).writerow(row)
    return text.getvalue()


class TrainingLogs:
    """``log.csv`` (`CSV_COLUMNS`) and ``losses.csv`` beside it (`LOSS_COLUMNS`), appended one whole
    line at a time; a resumed run cuts them back to the lengths its resume checkpoint recorded."""

    def __init__(self, log_csv):
        self.files = () if log_csv is None else ((Path(log_csv), CSV_COLUMNS),
                                                  (Path(log_csv).with_name("losses.csv"), LOSS_COLUMNS))

    def start(self) -> None:
        for path, columns in self.files:
            write_text(path, _csv_line(columns))

    def write(self, row: dict, loss_row: dict | None) -> None:
        for (path, columns), values in zip(self.files, (row, loss_row)):
            if values is not None:
                append_line(path, _csv_line(columns, values))

    def sizes(self) -> list[int]:
        return [path.stat().st_size for path, _ in self.files]

    def restore(self, sizes: list[int], resume_file) -> None:
        for (path, _), size in zip(self.files, sizes):
            if not path.exists() or path.stat().st_size < size:
                raise ValueError(f"{path} is shorter than resume checkpoint {resume_file} recorded ({size} bytes): "
                                 "the log was edited or replaced; start the run again")
            truncate(path, size)


def loss_row(step: int, episode: int, losses: dict[str, list[float]]) -> dict | None:
    """The episode's losses.csv row: each of `update`'s outputs averaged over its gradient steps."""
    if not losses:
        return None
    return {"env_step": step, "episode": episode, "updates": len(losses["loss_q"]),
            **{k: float(np.mean(losses[k])) if k in losses else "" for k in LOSS_COLUMNS[3:]}}


def save_resume(path, agent: SAC, rng: np.random.Generator, env: gym.Env, logs: TrainingLogs, loop: dict,
                extra: dict | None) -> None:
    """Write the whole training state at an episode boundary (see `train`), atomically."""
    state = {"format": RESUME_FORMAT, "loop": loop, "agent": agent.training_state(), "log_sizes": logs.sizes(),
             "extra": dict(extra or {}),
             "rng": {"torch": torch.get_rng_state(), "numpy": rng.bit_generator.state, "python": random.getstate(),
                     "env": env.unwrapped.np_random.bit_generator.state}}
    with atomic_write(path, "wb") as fh:
        torch.save(state, fh)


def load_resume(path, agent: SAC, rng: np.random.Generator, env: gym.Env, logs: TrainingLogs, seed: int,
                extra: dict | None) -> dict:
    """Restore what `save_resume` wrote into a freshly built agent, RNGs, env and logs; returns the loop state."""
    state = read_tagged(path, RESUME_FORMAT, "resume checkpoint")
    if state["loop"]["seed"] != seed:
        raise ValueError(f"resume checkpoint {path} is of seed {state['loop']['seed']}, not {seed}")
    agent.load_training_state(state["agent"], path)
    torch.set_rng_state(state["rng"]["torch"])
    rng.bit_generator.state = state["rng"]["numpy"]
    random.setstate(state["rng"]["python"])
    env.unwrapped.np_random = np.random.Generator(np.random.PCG64())
    env.unwrapped.np_random.bit_generator.state = state["rng"]["env"]
    logs.restore(state["log_sizes"], path)
    if extra is not None:
        extra.clear()
        extra.update(state["extra"])
    return state["loop"]


def train(env: gym.Env, config: SACConfig | None = None, total_steps: int = 10_000, seed: int = 0,
          demonstrations: dict | None = None, log_csv=None, progress: bool = True,
          callback: Callable | None = None, threads: int | None = 1, resume_file=None,
          resume_every: int | None = None, resume_extra: dict | None = None):
    """Train a SAC agent on ``env`` for ``total_steps`` env steps (Algorithm 1's outer loop).

    The first ``learning_starts`` steps use uniform random actions; afterwards, every
    ``update_every`` steps, ``gradient_steps`` calls of `SAC.update`. At each episode's end the
    episode is logged and handed to `SAC.end_episode` with its lap time (the first entry of
    ``info["lap_times"]`` when the env reports laps), which may promote it to the positives.

    ``log_csv``: path of a CSV log, one row per finished episode (`CSV_COLUMNS`); the lap columns
    are empty when the env does not report ``lap_times``. Beside it, ``losses.csv``: one row per
    episode with gradient steps, `update`'s losses, α and mean Q averaged over them (`LOSS_COLUMNS`).
    ``callback(agent, row)`` is called after each episode; returning True stops training.
    ``threads``: torch threads during training (restored afterwards); None leaves torch's setting alone.

    Resuming: with ``resume_file`` and ``resume_every``, at the end of the first episode after every
    ``resume_every`` env steps (only at episode boundaries, so no env state of an episode in progress
    needs saving), the whole training state goes to ``resume_file``: the agent (networks, optimisers,
    α, η, the replay buffer), the RNG states (torch's, the warm-up generator's, the buffer sampler's,
    Python's ``random``, the env's ``np_random``), the step, episode counter, history, wall time, the
    logs' lengths and ``resume_extra`` (a dict of the caller's own state, e.g. its callback's). When
    ``resume_file`` exists at the start, training continues from it (and ``resume_extra`` is refilled
    in place): the logs (but their wall_s) and the weights come out bit for bit as if never stopped.

    Deterministic given ``seed``: torch's generator, the numpy generator of the warm-up actions,
    the replay buffer's sampler and the first ``env.reset`` are all seeded from it.
    Returns (agent, history), history being the list of logged rows.
    """
    config = config or SACConfig()
    if config.variant != "sac" and demonstrations is None:
        raise ValueError(f"variant {config.variant!r} needs demonstrations")
    previous_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        rng = seed_everything(seed)
        agent = SAC(env.observation_space, env.action_space, config, demonstrations, seed=seed)
        logs = TrainingLogs(log_csv)
        if resume_file is not None and Path(resume_file).exists():
            loop = load_resume(resume_file, agent, rng, env, logs, seed, resume_extra)
            obs, _ = env.reset()  # the env's np_random is where it was at the saved episode's end
        else:
            loop = {"seed": seed, "step": 0, "episode": 0, "history": [], "wall_s": 0.0}
            logs.start()
            obs, _ = env.reset(seed=seed)
        history, episode, saved_at = loop["history"], loop["episode"], loop["step"]
        ep_return, ep_length, losses, start = 0.0, 0, {}, time.perf_counter() - loop["wall_s"]
        act_dim = flat_dim(env.action_space)
        bar = tqdm(range(loop["step"] + 1, total_steps + 1), disable=not progress, desc=f"{config.variant} seed {seed}",
                   initial=loop["step"], total=total_steps)
        for step in bar:
            if step <= config.learning_starts:
                action = agent.to_env_action(rng.uniform(-1, 1, act_dim).astype(np.float32))
            else:
                action = agent.act(obs)
            next_obs, reward, terminated, truncated, info = env.step(action)
            agent.buffer.add(obs, agent.normalize_action(np.ravel(action)), reward, next_obs, terminated, episode)
            obs, ep_return, ep_length = next_obs, ep_return + float(reward), ep_length + 1

            if step > config.learning_starts and step % config.update_every == 0:
                for _ in range(config.gradient_steps):
                    for key, value in agent.update(*agent.sample_batches()).items():
                        losses.setdefault(key, []).append(value)

            if terminated or truncated:
                lap_time = first_lap_time(info)
                reports_laps = "lap_times" in info
                row = {"env_step": step, "episode": episode, "return": ep_return, "length": ep_length,
                       "lap_completed": int(lap_time is not None) if reports_laps else "",
                       "lap_time_s": lap_time if lap_time is not None else "",
                       "wall_s": round(time.perf_counter() - start, 3)}
                agent.end_episode(episode, lap_time)
                history.append(row)
                logs.write(row, loss_row(step, episode, losses))
                bar.set_postfix(episode=episode, ret=f"{ep_return:.1f}")
                if callback is not None and callback(agent, row):
                    break
                episode, ep_return, ep_length, losses = episode + 1, 0.0, 0, {}
                if resume_file is not None and resume_every and step - saved_at >= resume_every and step < total_steps:
                    save_resume(resume_file, agent, rng, env, logs, {"seed": seed, "step": step, "episode": episode,
                                "history": history, "wall_s": time.perf_counter() - start}, resume_extra)
                    saved_at = step
                obs, _ = env.reset()
        return agent, history
    finally:
        torch.set_num_threads(previous_threads)
