"""Soft Actor-Critic and its learning-from-demonstration variants SACfD, SACBC and SAC(λ).

One class per variant (``SACConfig.variant``; ``SAC(..., config)`` builds the variant's class), each
a subclass that overrides what it changes, so that each reads as one update path:

- ``"sac"``, `SAC`: SAC (Haarnoja et al. 2018) with twin Q critics, Polyak-averaged target critics, a
  reparameterised tanh-Gaussian actor and a fixed or learned temperature α (target entropy
  −|A|). Paper 000's "SAC-d" is this agent on a dense-reward env; it has no code of its own.
- ``"sacfd"``, `SACfD`: the replay buffer starts out holding the demonstrations, which are overwritten
  like any other transition once the buffer is full (paper 000, Table II note). SACBC and
  SAC(λ) start from the same buffer (the paper uses one set-up for every method).
- ``"sacbc"``, `SACBC` (a SACfD): the actor loss gains a behaviour-cloning term on a demonstration batch (from a
  fixed copy of the demonstrations),
  ``bc_weight · mean (tanh(μ_θ(o_D)) − a_D)²`` (the deterministic action against the demo's,
  averaged over the batch and the action dimensions).
- ``"sac_lambda"``, `SACLambda` (a SACfD): SAC(λ) of paper 000 (Lee et al.). A discriminator D_w(o, a, log π_θ(a|o))
  augments the critics, Q̃ = Q − λ·log(1 − D) (eq. 4), in both the critic target and the actor
  loss (Sec. IV-C); D is trained with the positive-unlabeled objective of eq. (5), demonstrations
  being the positives and the replay buffer the unlabeled data; the positive set and the
  class prior η adapt as the agent beats the demonstrations' lap time (Sec. IV-B).

Where each equation of paper 000 lives:

- eq. (4), augmented critic Q̃ ............ `augmented_q_value` (used by `SACLambda.augmented_q`)
- eq. (5), PU discriminator objective L_D .. `pu_objective` (used by `SACLambda.discriminator_loss`)
- Sec. IV-C step 2, critic loss L_Q, ỹ .... `augmented_critic_target`, `SAC.critic_loss`
- Sec. IV-C step 3, actor loss L_π ........ `SAC.actor_loss` (`SACBC.actor_loss` adds its term)
- Sec. IV-B, adaptive prior ............... `beats_threshold`, `class_prior`, `adaptive_prior`;
  `SACLambda.end_episode` (promotion), `SACLambda.update_prior` (η)
- Algorithm 1, one gradient step ......... `SAC.update` (`SACLambda.update`: D first); the outer loop is `train`

Spaces: any Gymnasium env with a Box observation (flattened) and a bounded Box action. The
actor acts in [-1, 1]^|A|; `SAC.act` rescales to the env's bounds, and the replay buffer stores
the [-1, 1] action.

Pixels (plain SAC only). On an image Box observation (uint8 frames, (H, W) or (k, H, W) stacked,
e.g. TileRace-v0's 3 x 96 x 96) every network reads the features h = E_ψ(o) of one encoder, paper
003's CNN up to its FC ``frame_hidden`` layers (`frames.PaperCNN` without its output layer, no
dropout: the network DQN and PPO use), with the design of SAC-AE and DrQ (Yarats et al. 2021):

- the critics share E_ψ, Q_φi(E_ψ(o), a), and E_ψ is trained by the critic loss L_Q alone (its
  parameters are in the critics' optimiser);
- the actor reads the same features with the gradient stopped, π_θ(·|sg(E_ψ(o))): the actor loss
  rewards features on which the critics are high, not features that predict the return, and
  Yarats et al. found that letting it move the encoder destabilises learning from pixels. One
  encoder for all (not one per network) keeps the CNN's cost to one training pass per batch;
- the target critics have their own copy E_ψ̄, Polyak-averaged with them: ỹ uses
  Q_φ̄i(E_ψ̄(o'), â'), â' ~ π_θ(·|E_ψ(o')).

Its replay is `frames.FrameReplayBuffer` with continuous actions: each 96x96 frame stored once, so
``buffer_size`` 150,000 (paper 003's DQN replay; give it, the default of a million would be 9.2 GB)
holds 150,000 x (9,216 B + 2 x 4 B of action + 18 B) = 1.39 GB.

Demonstrations: a dict of numpy arrays, one row per transition (see `racelab.agents.common`)::

    obs (N, *obs_shape), action (N, |A|) in env units, reward (N,), next_obs (N, *obs_shape),
    terminated (N,) bool, truncated (N,) bool, episode_id (N,) int,
    and optionally episode_lap_time (E,) float, indexed by episode id, NaN if no lap was completed.

`racelab.agents.common.collect_demonstrations(policy, env, episodes)` writes this format.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from racelab.agents import off_policy
from racelab.agents.common import PROMOTED, QNet, adam, ReplayBuffer, check_demonstrations, frozen, mlp, polyak_update
from racelab.agents.frames import FrameReplayBuffer, PaperCNN, is_image
from racelab.agents.off_policy import OffPolicyAgent, finite_number

VARIANTS = ("sac", "sacfd", "sacbc", "sac_lambda")
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
ATANH_EPS = 1e-3  # |a| <= 1 - eps before atanh, so log π of a saturated action stays finite
# losses.csv, beside the log: one row per episode that had gradient steps, each loss averaged over them.
LOSS_COLUMNS = ("env_step", "episode", "updates", "loss_q", "loss_pi", "alpha", "loss_alpha", "loss_disc", "loss_bc",
                "q_mean")


@dataclass
class SACConfig:
    """All hyper-parameters. Defaults are scaled for a 2-core CPU; paper 000's values (Table II
    and Appendix A) are given in the comments where they differ."""

    variant: str = field(default="sac", metadata={"help": "one of VARIANTS", "choices": VARIANTS})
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
    frame_hidden: tuple[int, ...] = field(default=(400, 256), metadata={
        "help": "image observations: fully connected layers of paper 003's CNN encoder (its DQN: 400 256)",
        "min": 1, "max": 4096})
    pu_nonnegative: bool = field(default=False, metadata={
        "help": "Kiryo et al.'s clamp of the negative-class risk; NOT in eq. (5)"})
    disc_normalize: bool = field(default=False, metadata={
        "help": "sac_lambda: the discriminator reads observations standardised by the demonstrations' mean and "
                "std; NOT in the paper"})
    disc_logp: str = field(default="raw", metadata={
        "help": "sac_lambda: the discriminator's log π input, raw (eq. (5)) or bounded, "
                "LOGP_BOUND·tanh(log π / LOGP_BOUND) (NOT in the paper)", "choices": ("raw", "bounded")})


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


LOGP_BOUND = 10.0  # disc_logp="bounded": log π squashed into (-10, 10); a 2-D tanh-Gaussian's is mostly within [-8, 4]


class Discriminator(nn.Module):
    """The logit U_w(o, a, log π(a|o)); D_w = sigmoid(U_w) (paper 000, eq. (3) and (5)).

    Two options outside the paper, for chapter 08's ablations: ``normalize`` reads (o − m)/s, m and s
    the demonstrations' per-feature mean and std (`set_normalization`; saved with the weights), and
    ``logp="bounded"`` reads LOGP_BOUND·tanh(log π / LOGP_BOUND): log π of a saturated action with a
    narrow policy reaches −1e6 and would swamp every other input."""

    def __init__(self, obs_dim: int, act_dim: int, hidden, normalize: bool = False, logp: str = "raw"):
        super().__init__()
        self.net = mlp([obs_dim + act_dim + 1, *hidden, 1])
        self.logp = logp
        if normalize:
            self.register_buffer("obs_mean", torch.zeros(obs_dim))
            self.register_buffer("obs_std", torch.ones(obs_dim))

    def set_normalization(self, obs: np.ndarray) -> None:
        """m and s from the observations ``obs`` (N, obs_dim); s at least 1e-3 (a constant feature)."""
        with torch.no_grad():
            self.obs_mean.copy_(torch.as_tensor(obs.mean(0), dtype=torch.float32))
            self.obs_std.copy_(torch.as_tensor(obs.std(0), dtype=torch.float32).clamp(min=1e-3))

    def forward(self, obs, action, logp):
        if hasattr(self, "obs_mean"):
            obs = (obs - self.obs_mean) / self.obs_std
        if self.logp == "bounded":
            logp = LOGP_BOUND * torch.tanh(logp / LOGP_BOUND)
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
class SAC(OffPolicyAgent):
    """SAC: twin critics, their Polyak targets, the tanh-Gaussian actor and the temperature α; see
    the module docstring. Its demonstration variants (`SACfD`, `SACBC`, `SACLambda`) each override
    what they change. ``SAC(..., config)`` builds the class of ``config.variant`` (`VARIANT_CLASSES`),
    so that a config, a checkpoint or the command line choose the variant.

    ``demonstrations`` (module docstring format) are needed for every variant but "sac" when
    training; an agent built without them (e.g. by `SAC.load`) can still act.
    """

    kind = "sac"
    CONFIG = SACConfig
    LOSS_COLUMNS = LOSS_COLUMNS
    SCALARS = ("log_alpha", "eta", "n_updates", "lap_time_threshold")
    DEMONSTRATIONS = False  # whether training needs demonstrations (they start out in the replay buffer)
    DEMO_BATCH: str | None = None  # the buffer part each update samples a second batch from, if any

    def __new__(cls, *args, **kwargs):
        if cls is SAC:  # SAC(..., config) is the variant's class (an unknown variant is refused in __init__)
            config = kwargs.get("config", args[2] if len(args) > 2 else None) or SACConfig()
            cls = VARIANT_CLASSES.get(config.variant, SAC)
        return super().__new__(cls)

    variant = "sac"

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, config: SACConfig | None = None,
                 demonstrations: dict | None = None, seed: int | None = None):
        super().__init__(observation_space, action_space, config or SACConfig())
        c = self.config
        if VARIANT_CLASSES.get(c.variant) is not type(self):
            raise ValueError(f"unknown variant {c.variant!r}; choose one of {VARIANTS}" if c.variant not in VARIANTS
                             else f"{type(self).__name__} is the variant {self.variant!r}, not {c.variant!r}: build "
                             "SAC(observation_space, action_space, config)")
        obs_dim, act_dim = self.obs_dim, self.act_dim
        self.encoder = self.encoder_target = None  # E_ψ and E_ψ̄ of image observations (module docstring)
        if is_image(observation_space):
            if self.DEMONSTRATIONS:
                raise ValueError(f"variant {c.variant!r} needs flat observations (its demonstrations and "
                                 f"discriminator are vectors); on the image observation {observation_space} use "
                                 "variant 'sac'")
            self.encoder = PaperCNN(observation_space.shape, None, c.frame_hidden)
            self.encoder_target = copy.deepcopy(self.encoder).requires_grad_(False)
            obs_dim = self.encoder.features_dim
        self.actor = Actor(obs_dim, act_dim, c.hidden)
        self.q1, self.q2 = QNet(obs_dim, act_dim, c.hidden), QNet(obs_dim, act_dim, c.hidden)
        self.q1_target, self.q2_target = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        for p in (*self.q1_target.parameters(), *self.q2_target.parameters()):
            p.requires_grad_(False)
        self.actor_opt = adam(self.actor.parameters(), c.lr_actor)
        encoder = [*self.encoder.parameters()] if self.encoder is not None else []
        self.critic_opt = adam([*self.q1.parameters(), *self.q2.parameters(), *encoder], c.lr_critic)
        self.log_alpha = torch.tensor(math.log(c.alpha), requires_grad=c.autotune)
        self.alpha_opt = adam([self.log_alpha], c.lr_alpha) if c.autotune else None
        self.target_entropy = -float(act_dim)
        self.eta = c.eta
        if self.encoder is not None:
            self.buffer = FrameReplayBuffer(observation_space.shape, c.buffer_size, seed=seed, act_dim=act_dim)
        else:
            self.buffer = self.replay_buffer(obs_dim, demonstrations, seed)
        self.lap_time_threshold = c.lap_time_threshold
        if demonstrations is not None:
            self.add_demonstrations(demonstrations)

    def replay_buffer(self, obs_dim: int, demonstrations: dict | None, seed: int | None) -> ReplayBuffer:
        return ReplayBuffer(obs_dim, self.act_dim, self.config.buffer_size, seed=seed)

    def add_demonstrations(self, demonstrations: dict) -> None:
        """Plain SAC learns from its own experience alone."""

    # --- acting -------------------------------------------------------------------------------
    def encode(self, obs: torch.Tensor, target: bool = False) -> torch.Tensor:
        """The networks' input h: E_ψ(o) (E_ψ̄(o) when ``target``) of image observations, o itself otherwise."""
        encoder = self.encoder_target if target else self.encoder
        return obs if encoder is None else encoder(obs)

    def policy(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """â ~ π_θ(·|o), or tanh(μ_θ(o)) when deterministic."""
        return self.actor(self.encode(obs), deterministic)[0]

    def explore(self, obs, rng: np.random.Generator) -> np.ndarray:
        """SAC explores with its own stochastic policy (the noise comes from torch's generator)."""
        return self.act(obs)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    # --- losses -------------------------------------------------------------------------------
    def augmented_q(self, q: torch.Tensor, obs, action, logp) -> torch.Tensor:
        """The critic the actor and the targets read: Q itself (SAC(λ) augments it, eq. 4)."""
        return q

    def next_logit(self, next_obs, next_action, next_logp) -> torch.Tensor | None:
        """The discriminator's logit in the critic target: none (SAC(λ) has one)."""
        return None

    def critic_target(self, batch: dict) -> torch.Tensor:
        """ỹ(r, o', d) = r + γ(1 − d)·[min_i Q̃_φ̄i(o', â') − α·log π(â'|o')], â' ~ π_θ(·|o'), with the
        target critics φ̄ (Sec. IV-C step 2). For SAC, Q̃ = Q and this is SAC's soft target."""
        next_obs = batch["next_obs"]
        with torch.no_grad():
            next_action, next_logp = self.actor(self.encode(next_obs))
            h_target = self.encode(next_obs, target=True)
            q1_next, q2_next = self.q1_target(h_target, next_action), self.q2_target(h_target, next_action)
            logit = self.next_logit(next_obs, next_action, next_logp)
            return augmented_critic_target(batch["reward"], batch["terminated"], q1_next, q2_next, logit, next_logp,
                                           self.config.gamma, self.alpha, self.config.lam)

    def critic_loss(self, batch: dict) -> tuple[torch.Tensor, float]:
        """L_Q = Σ_i E_B[(Q̃_φi(o, a) − ỹ)²] (Sec. IV-C step 2). With D fixed, Q̃_φi − Q_φi does not
        depend on φ_i: it shifts each regression target by a constant. Returns (L_Q, mean Q_φ1 on the batch).
        On images the critics read h = E_ψ(o), and L_Q trains E_ψ too."""
        obs, action = batch["obs"], batch["action"]
        y = self.critic_target(batch)
        h = self.encode(obs)
        with torch.no_grad():
            shift = self.augmented_q(torch.zeros_like(y), obs, action, self.actor.log_prob(h, action))
        q1 = self.q1(h, action)
        return F.mse_loss(q1 + shift, y) + F.mse_loss(self.q2(h, action) + shift, y), q1.detach().mean().item()

    def actor_loss(self, obs: torch.Tensor, demo: dict | None = None):
        """L_π = E_B[α·log π(â|o) − min_i Q̃_φi(o, â)] (Sec. IV-C step 3; eq. (4) without its last
        term, which the practical algorithm drops). Returns (loss, log π(â|o), the behaviour-cloning
        term: None, but SACBC's). On images actor and critics read h = E_ψ(o) with the gradient
        stopped: L_π does not move the encoder."""
        with torch.no_grad():
            h = self.encode(obs)
        action, logp = self.actor(h)
        q = torch.min(self.q1(h, action), self.q2(h, action))
        return (self.alpha * logp - self.augmented_q(q, obs, action, logp)).mean(), logp, None

    # --- one gradient step (Algorithm 1, inner loop) ------------------------------------------
    def sample_batches(self) -> tuple[dict, dict | None]:
        """(batch from the main ring, a batch of `DEMO_BATCH` or None)."""
        batch = self.buffer.sample(self.config.batch_size, "main")
        return batch, self.buffer.sample(self.config.batch_size, self.DEMO_BATCH) if self.DEMO_BATCH else None

    def frozen_in_actor_step(self) -> tuple:
        """What L_π must not move: the critics (SAC(λ): and D)."""
        return self.q1, self.q2

    def update(self, batch: dict, demo: dict | None = None) -> dict[str, float]:
        """One gradient step in Algorithm 1's order: critics, actor (with the critics frozen: L_π moves θ
        only), temperature α, target critics. Returns the losses, α and the batch's mean Q_φ1."""
        c, info = self.config, {}
        if demo is None and self.DEMO_BATCH:
            raise ValueError(f"variant {c.variant!r} needs a demonstration batch: update(batch, demo)")
        loss_q, info["q_mean"] = self.critic_loss(batch)
        self.critic_opt.zero_grad()
        loss_q.backward()
        self.critic_opt.step()

        with frozen(*self.frozen_in_actor_step()):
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

        polyak_update(self.q1, self.q1_target, c.polyak)
        polyak_update(self.q2, self.q2_target, c.polyak)
        if self.encoder is not None:
            polyak_update(self.encoder, self.encoder_target, c.polyak)
        self.n_updates += 1
        info.update(loss_q=loss_q.item(), loss_pi=loss_pi.item(), alpha=self.alpha.item())
        if bc is not None:
            info["loss_bc"] = bc.item()
        return info

    # --- checkpoints --------------------------------------------------------------------------
    MODULES = ("actor", "q1", "q2", "q1_target", "q2_target", "actor_opt", "critic_opt")
    NETWORKS = ("actor", "q1", "q2", "q1_target", "q2_target", "encoder", "encoder_target")
    TARGETS = {"q1_target": "q1", "q2_target": "q2", "encoder_target": "encoder"}

    def _modules(self) -> tuple[str, ...]:
        return (self.MODULES + (("alpha_opt",) if self.alpha_opt else ())
                + (("encoder", "encoder_target") if self.encoder is not None else ()))

    def scalars(self) -> dict:
        return {"log_alpha": self.log_alpha.detach().clone(), "eta": self.eta, "n_updates": self.n_updates,
                "lap_time_threshold": self.lap_time_threshold}

    def load_scalars(self, state: dict, path) -> None:
        """α and η must be finite numbers."""
        for name in ("log_alpha", "eta"):
            if not finite_number(state[name]):
                raise ValueError(f"checkpoint {path}: {name} must be one finite number, got {state[name]!r}")
        super().load_scalars(state, path)
        with torch.no_grad():
            self.log_alpha.copy_(torch.as_tensor(state["log_alpha"]).reshape(()))
        self.eta = float(state["eta"])
        self.lap_time_threshold = state["lap_time_threshold"]


class SACfD(SAC):
    """SACfD: the replay buffer starts out holding the demonstrations, overwritten like any other
    transition once it is full (paper 000, Table II note); SACBC and SAC(λ) start from the same
    buffer. The demonstrations' mean lap time is the threshold the agent's laps are measured by."""

    variant = "sacfd"
    DEMONSTRATIONS = True

    def add_demonstrations(self, demonstrations: dict) -> None:
        self.buffer.add_demonstrations(demonstrations, fixed=False, normalize_action=self.normalize_action)
        laps = np.asarray(demonstrations.get("episode_lap_time", []), float)
        if self.lap_time_threshold is None and np.isfinite(laps).any():
            self.lap_time_threshold = float(np.nanmean(laps))


class SACBC(SACfD):
    """SACBC: SACfD with a behaviour-cloning term in the actor loss, on batches from a fixed copy of
    the demonstrations."""

    variant = "sacbc"
    DEMO_BATCH = "demo"

    def replay_buffer(self, obs_dim: int, demonstrations: dict | None, seed: int | None) -> ReplayBuffer:
        """The main ring and a fixed part that keeps a copy of the demonstrations."""
        n_demo = check_demonstrations(demonstrations) if demonstrations is not None else 0
        return ReplayBuffer(obs_dim, self.act_dim, self.config.buffer_size, demo_capacity=n_demo, seed=seed)

    def add_demonstrations(self, demonstrations: dict) -> None:
        super().add_demonstrations(demonstrations)
        self.buffer.add_demonstrations(demonstrations, fixed=True, normalize_action=self.normalize_action)

    def actor_loss(self, obs: torch.Tensor, demo: dict | None = None):
        """SAC's L_π plus bc_weight·mean_D[(tanh(μ_θ(o)) − a)²], the deterministic action against the
        demonstration's, averaged over the batch and the action dimensions."""
        loss, logp, _ = super().actor_loss(obs)
        bc = F.mse_loss(self.actor(demo["obs"], deterministic=True)[0], demo["action"])
        return loss + self.config.bc_weight * bc, logp, bc


class SACLambda(SACfD):
    """SAC(λ) of paper 000: a discriminator D_w(o, a, log π_θ(a|o)) augments the critics,
    Q̃ = Q − λ·log(1 − D) (eq. 4), in the critic target and the actor loss; D learns the
    positive-unlabeled objective of eq. (5) on the positives (the demonstrations, and the agent's laps
    that beat their lap time) against the replay buffer, with the class prior η (Sec. IV-B)."""

    variant = "sac_lambda"
    DEMO_BATCH = "positive"
    NETWORKS = (*SAC.NETWORKS, "disc")

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, config: SACConfig | None = None,
                 demonstrations: dict | None = None, seed: int | None = None):
        super().__init__(observation_space, action_space, config, demonstrations, seed)
        c = self.config
        self.disc = Discriminator(self.obs_dim, self.act_dim, c.disc_hidden, c.disc_normalize, c.disc_logp)
        self.disc_opt = adam(self.disc.parameters(), c.lr_disc)
        if c.disc_normalize and demonstrations is not None:
            obs = np.asarray(demonstrations["obs"], np.float32)
            self.disc.set_normalization(obs.reshape(len(obs), -1))

    def augmented_q(self, q: torch.Tensor, obs, action, logp) -> torch.Tensor:
        """Eq. (4) with this agent's discriminator and λ (`augmented_q_value`)."""
        return augmented_q_value(q, self.disc(obs, action, logp), self.config.lam)

    def next_logit(self, next_obs, next_action, next_logp) -> torch.Tensor:
        return self.disc(next_obs, next_action, next_logp)

    def discriminator_loss(self, batch: dict, positives: dict) -> torch.Tensor:
        """−L_D of eq. (5): positives from the positive set, unlabeled from the agent's buffer;
        the log π input is computed with θ fixed."""
        with torch.no_grad():
            logp_pos = self.actor.log_prob(positives["obs"], positives["action"])
            logp_unl = self.actor.log_prob(batch["obs"], batch["action"])
        logit_pos = self.disc(positives["obs"], positives["action"], logp_pos)
        logit_unl = self.disc(batch["obs"], batch["action"], logp_unl)
        return -pu_objective(logit_pos, logit_unl, self.eta, self.config.pu_nonnegative)

    def frozen_in_actor_step(self) -> tuple:
        return self.q1, self.q2, self.disc

    def update(self, batch: dict, demo: dict | None = None) -> dict[str, float]:
        """Algorithm 1's step: the discriminator first (every disc_every steps), then SAC's step on the
        augmented critics, then the class prior η."""
        if demo is None:
            raise ValueError(f"variant {self.variant!r} needs a demonstration batch: update(batch, demo)")
        info = {}
        if self.n_updates % self.config.disc_every == 0:
            loss_d = self.discriminator_loss(batch, demo)
            self.disc_opt.zero_grad()
            loss_d.backward()
            self.disc_opt.step()
            info["loss_disc"] = loss_d.item()
        info.update(super().update(batch, demo))
        self.update_prior()
        return info

    # --- adaptive prior (Sec. IV-B) -------------------------------------------------------------
    def end_episode(self, episode: int, lap_time: float | None) -> int:
        """Promote the agent's transitions of ``episode`` to positives when its lap time beat the
        threshold (with adaptive_prior); returns how many were promoted."""
        if not self.config.adaptive_prior or not beats_threshold(lap_time, self.lap_time_threshold):
            return 0
        return self.buffer.label_episode(episode, PROMOTED)

    def update_prior(self) -> None:
        """η ← the positives' share of the replay buffer the discriminator sees (`class_prior`)."""
        if self.config.adaptive_prior:
            b = self.buffer
            self.eta = class_prior(b.n_positive, b.n_demo + b.n_main)

    def _modules(self) -> tuple[str, ...]:
        return super()._modules() + ("disc", "disc_opt")


VARIANT_CLASSES = {cls.variant: cls for cls in (SAC, SACfD, SACBC, SACLambda)}


# ----------------------------------------------------------------------------------------------
# Training loop
# ----------------------------------------------------------------------------------------------
def train(env: gym.Env, config: SACConfig | None = None, total_steps: int = 10_000, seed: int = 0,
          demonstrations: dict | None = None, log_csv=None, progress: bool = True,
          callback: Callable | None = None, threads: int | None = 1, resume_file=None,
          resume_every: int | None = None, resume_extra: dict | None = None):
    """Train a SAC agent on ``env`` for ``total_steps`` env steps (Algorithm 1's outer loop):
    `racelab.agents.off_policy.train` (warm-up, updates, logs, resume checkpoints) with this agent.
    At each episode's end `SAC.end_episode` gets its lap time, which may promote it to the positives.
    Returns (agent, history), history being the list of logged rows.
    """
    config = config or SACConfig()
    if config.variant in VARIANT_CLASSES and VARIANT_CLASSES[config.variant].DEMONSTRATIONS and demonstrations is None:
        raise ValueError(f"variant {config.variant!r} needs demonstrations")
    return off_policy.train(lambda: SAC(env.observation_space, env.action_space, config, demonstrations, seed=seed),
                            env, total_steps, seed, log_csv=log_csv, progress=progress, callback=callback,
                            threads=threads, resume_file=resume_file, resume_every=resume_every,
                            resume_extra=resume_extra, label=config.variant)
