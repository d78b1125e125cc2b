"""Dreamer (Hafner, Lillicrap, Ba and Norouzi 2020): learn a world model from replayed experience,
then learn behaviour inside it, from imagined trajectories: paper 001's model-based agent.

Three loops run together (Dreamer paper, Algorithm 1; `train` is the shared off-policy loop):

1. **Collect.** The agent filters its latent state s_t = (h_t, z_t) with the posterior (the
   world model of `racelab.agents.rssm`) and acts a_t ~ π(a | s_t) plus Gaussian noise
   (`Dreamer.explore`); the first ``learning_starts`` env steps follow a prefill policy instead
   (`Dreamer.warmup_action`: the caller's, e.g. Follow the Gap as racing_dreamer; else uniform).
   Every step goes into a sequence replay of episodes (`SequenceReplay`).
2. **Model learning.** Every ``update_every`` env steps, ``gradient_steps`` updates, each on
   ``batch_size`` sequences of ``batch_length`` steps: the world model's loss (the negative ELBO with
   KL balancing and free nats, `racelab.agents.rssm.WorldModel.loss`).
3. **Behaviour learning.** From every posterior state of the batch (or ``imagine_starts`` of them),
   imagine ``horizon`` steps with the prior and the actor (`Dreamer.imagine`): s_{t+1} ~ p(s_{t+1} |
   s_t, a_t), a_t ~ π_θ(a | s_t), predicted rewards r_t = E[r | s_{t+1}] and continue probabilities
   c_{t+1} = p(c = 1 | s_{t+1}).
   The λ-return (Dreamer paper, eq. 6; `lambda_returns`), with d_t = γ·c_{t+1}:

       V_λ(s_t) = r_t + d_t·((1 − λ)·v_ψ'(s_{t+1}) + λ·V_λ(s_{t+1})),      V_λ(s_H) = v_ψ'(s_H)

   weighted by w_t = c_0·Π_{k<t} c_{k+1}, the probability that s_t is still in the episode
   (`discount_weights`; c_0 from the data), trains (`Dreamer.behaviour_losses`)

       actor   L(θ) = −E[w_t·V_λ(s_t) / S] − η·E[w_t·H[π_θ(· | s_t)]]    (eq. 7; gradients through the
                                                                         model's dynamics, model frozen)
       critic  L(ψ) = E[w_t·½(v_ψ(s_t) − sg(V_λ(s_t)))²]                 (eq. 8)

   v_ψ' is a slow copy of the critic, ψ' ← ρ·ψ' + (1 − ρ)·ψ after every update (DreamerV2/V3's
   target critic). Beyond Dreamer V1, each named: the **return normalisation** S = max(1, EMA of
   P95 − P5 of V_λ) (DreamerV3, `ReturnNorm`), so η and the learning rate need no retuning when
   the reward scale changes; the **entropy bonus** η (DreamerV2/V3; of the Gaussian before the
   tanh, an estimate: the tanh's own term has no closed form); and the world model's symlog, KL
   balancing, free bits, LayerNorm and unimix (see `racelab.agents.rssm`).

Where each equation lives:

- the RSSM step, prior and posterior .......... `racelab.agents.rssm.RSSM`
- the ELBO, KL balancing, free nats ........... `racelab.agents.rssm.WorldModel.loss`, `rssm.kl_loss`
- imagination over the horizon ................ `Dreamer.imagine`
- eq. 6, the λ-return ......................... `lambda_returns`
- the weights w_t ............................. `discount_weights`
- eq. 7 and 8, actor and critic losses ........ `Dreamer.behaviour_losses`
- one update (model, actor, critic, ψ') ....... `Dreamer.update`
- Algorithm 1's outer loop .................... `train` (`racelab.agents.off_policy.train`)

Acting keeps a latent state across the steps of an episode: `reset` starts an episode (the
training loop calls it at every episode's end, `racelab.experiments.training` before every
evaluation episode); `policy` / `act` filter one observation and answer with the actor's mode
(deterministic) or a sample. A resume checkpoint is written at an episode boundary, where that
state is the zero state, so a resumed run continues bit for bit.

Spaces: a flat Box observation (the lidar) and a bounded Box action, rescaled to [-1, 1] (a tanh
actor); the replay stores the [-1, 1] action.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from racelab.agents import off_policy
from racelab.agents.common import (adam, check_replay_bytes, exploration_action, frozen, load_replay_state, polyak_update,
                                   replay_state)
from racelab.agents.off_policy import OffPolicyAgent
from racelab.agents.rssm import WorldModel, mlp_head

LOSS_COLUMNS = ("env_step", "episode", "updates", "loss_model", "loss_obs", "loss_reward", "loss_cont", "kl",
                "loss_actor", "loss_critic", "entropy", "imagined_return", "return_scale")


@dataclass
class DreamerConfig:
    """All hyper-parameters. The defaults are the compact CPU configuration: racing_dreamer's
    (CPS-TUWien, paper 001's code) sizes and learning rates, but 200 hidden units for its 400 and
    batches of 16 sequences of 32 steps for its 50 x 50. racing_dreamer's ``train_every`` and
    ``train_steps`` are ``update_every`` and ``gradient_steps`` here (the names the other agents' loop uses),
    its ``prefill`` is ``learning_starts``."""

    deter: int = field(default=200, metadata={"help": "units of the deterministic state h (a GRU); racing_dreamer: 200",
                                              "min": 1, "max": 4096})
    stoch: int = field(default=30, metadata={"help": "stochastic variables of z; racing_dreamer: 30", "min": 1,
                                             "max": 1024})
    classes: int = field(default=0, metadata={
        "help": "0: Gaussian z (Dreamer V1); K > 0: each variable categorical of K classes (DreamerV2/V3: 32)",
        "min": 0, "max": 256})
    units: int = field(default=200, metadata={
        "help": "hidden units of every MLP and of the GRU's input layer; racing_dreamer: 400", "min": 1, "max": 4096})
    batch_size: int = field(default=16, metadata={"help": "sequences per gradient step; racing_dreamer: 50", "min": 1,
                                                  "max": 65_536})
    batch_length: int = field(default=32, metadata={"help": "steps per sequence; racing_dreamer: 50", "min": 1,
                                                    "max": 10_000})
    horizon: int = field(default=15, metadata={"help": "imagination horizon H; racing_dreamer: 15", "min": 1,
                                               "max": 1000})
    imagine_starts: int = field(default=0, metadata={
        "help": "posterior states imagination starts from: 0 all batch_size x batch_length (Dreamer), N a random N "
                "of them (imagination is most of an update's cost on a CPU)", "min": 0, "max": 10**7})
    gamma: float = field(default=0.99, metadata={"help": "discount γ", "min": 0.0, "max": 1.0})
    return_lambda: float = field(default=0.95, metadata={"help": "λ of the λ-return; racing_dreamer: 0.95", "min": 0.0,
                                                         "max": 1.0})
    lr_model: float = field(default=6e-4, metadata={"help": "world model learning rate; racing_dreamer: 6e-4",
                                                    "min": 0.0, "max": 1.0})
    lr_actor: float = field(default=8e-5, metadata={"help": "actor learning rate; racing_dreamer: 8e-5", "min": 0.0})
    lr_critic: float = field(default=8e-5, metadata={"help": "critic learning rate; racing_dreamer: 8e-5",
                                                     "min": 0.0})
    max_grad_norm: float = field(default=100.0, metadata={
        "help": "each optimiser's gradients are rescaled to at most this global norm; racing_dreamer: 100",
        "min": 0.0, "max": 10**6})
    free_nats: float = field(default=3.0, metadata={
        "help": "F: each step's KL term gives no gradient below F nats; racing_dreamer: 3", "min": 0.0, "max": 1000.0})
    kl_balance: float = field(default=0.8, metadata={
        "help": "α of KL balancing (DreamerV2): weight of the prior's term; 0.5 is Dreamer V1's plain KL", "min": 0.0,
        "max": 1.0})
    kl_scale: float = field(default=1.0, metadata={"help": "β, weight of the KL term", "min": 0.0, "max": 1000.0})
    actor_entropy: float = field(default=3e-4, metadata={
        "help": "η, weight of the actor's entropy bonus (DreamerV3: 3e-4; Dreamer V1: none)", "min": 0.0, "max": 10.0})
    return_norm: bool = field(default=True, metadata={
        "help": "divide the actor's returns by max(1, EMA of their P95 − P5) (DreamerV3)"})
    polyak: float = field(default=0.98, metadata={
        "help": "ρ in slow critic ← ρ·slow + (1 − ρ)·critic after every update (DreamerV3: 0.98)", "min": 0.0,
        "max": 1.0})
    exploration_noise: float = field(default=0.3, metadata={
        "help": "σ of the Gaussian noise added to the actor's [-1, 1] sample while training; Dreamer V1: 0.3",
        "min": 0.0, "max": 10.0})
    buffer_size: int = field(default=1_000_000, metadata={"help": "replay capacity in steps", "min": 1,
                                                          "max": 10**8})
    learning_starts: int = field(default=5000, metadata={
        "help": "prefill: env steps of the prefill policy (Follow the Gap on racelab, else uniform) before the "
                "first update; racing_dreamer: 5000", "min": 0, "max": 10**9})
    update_every: int = field(default=1000, metadata={"help": "env steps between rounds of updates; "
                                                              "racing_dreamer's train_every: 1000", "min": 1,
                                                      "max": 10**9})
    gradient_steps: int = field(default=100, metadata={"help": "updates per round; racing_dreamer's train_steps: 100",
                                                       "min": 1, "max": 10_000})


# ----------------------------------------------------------------------------------------------
# Returns and weights, as functions
# ----------------------------------------------------------------------------------------------
def lambda_returns(reward: torch.Tensor, next_value: torch.Tensor, discount: torch.Tensor, lam: float) -> torch.Tensor:
    """Eq. 6 over arrays shaped (H, …): ``reward[t]`` = r_t, ``next_value[t]`` = v(s_{t+1}),
    ``discount[t]`` = d_t = γ·c_{t+1}:

        R_t = r_t + d_t·((1 − λ)·v(s_{t+1}) + λ·R_{t+1}),   R_H = v(s_H)

    λ = 0 gives the one-step target r_t + d_t·v(s_{t+1}); λ = 1 the discounted rewards plus the
    discounted v(s_H)."""
    returns, last = [], next_value[-1]
    for t in reversed(range(len(reward))):
        last = reward[t] + discount[t] * ((1 - lam) * next_value[t] + lam * last)
        returns.append(last)
    return torch.stack(returns[::-1])


def discount_weights(start_continue: torch.Tensor, continues: torch.Tensor) -> torch.Tensor:
    """w_t = c_0·Π_{k<t} c_{k+1} for t = 0 … H − 1, shape (H, N): ``start_continue`` (N,) is c_0 (1 −
    terminal of the start state), ``continues[t]`` (H, N) is c_{t+1} = p(c = 1 | s_{t+1})."""
    ones = torch.ones_like(continues[:1])
    return start_continue * torch.cumprod(torch.cat([ones, continues[:-1]]), 0)


class ReturnNorm(nn.Module):
    """S = max(1, high − low), low and high exponential moving averages (rate 0.01) of the 5th and 95th
    percentiles of the λ-returns (DreamerV3): a buffer, so it is saved with the checkpoint."""

    RATE = 0.01

    def __init__(self):
        super().__init__()
        self.register_buffer("low", torch.zeros(()))
        self.register_buffer("high", torch.zeros(()))

    def update(self, returns: torch.Tensor) -> torch.Tensor:
        """Move the averages towards this batch's percentiles; returns the new S."""
        low, high = torch.quantile(returns.detach().flatten(), torch.tensor([0.05, 0.95]))
        self.low.lerp_(low, self.RATE)
        self.high.lerp_(high, self.RATE)
        return (self.high - self.low).clamp(min=1.0)


# ----------------------------------------------------------------------------------------------
# Actor, critic and the sequence replay
# ----------------------------------------------------------------------------------------------
class Actor(nn.Module):
    """π_θ(a | s): a = tanh(u), u ~ N(μ_θ(s), σ_θ(s)²), σ = 0.9·sigmoid(x + 2) + 0.1 (DreamerV3's
    bounds: the initial σ is about 0.9, no saturated start)."""

    def __init__(self, feat_size: int, act_dim: int, units: int):
        super().__init__()
        self.net = mlp_head(feat_size, units, 2, 2 * act_dim)

    def _normal(self, feat: torch.Tensor) -> torch.distributions.Normal:
        mean, raw_std = self.net(feat).chunk(2, -1)
        return torch.distributions.Normal(mean, 0.9 * torch.sigmoid(raw_std + 2.0) + 0.1, validate_args=False)

    def sample(self, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action in [-1, 1]^|A| and the entropy of u (summed over dimensions)."""
        dist = self._normal(feat)
        return torch.tanh(dist.rsample()), dist.entropy().sum(-1)

    def mode(self, feat: torch.Tensor) -> torch.Tensor:
        """The deterministic action tanh(μ_θ(s))."""
        return torch.tanh(self._normal(feat).mean)


class SequenceReplay:
    """A ring of env steps in the order they happened; `sample` draws windows of consecutive steps.

    Step i holds ``obs`` o_i, ``prev_action`` a_{i−1} (zeros when o_i began an episode), ``reward``
    r_i received on arriving at o_i (0 at an episode's first step), ``first`` and ``terminal``. A
    window may span an episode's end: ``first`` tells the RSSM to reset there, so episodes shorter
    than a window are used too. `add` takes the off-policy loop's transitions (o, a, r, o', d,
    episode) and writes the episode's first observation before its first transition.
    """

    KEYS = ("obs", "prev_action", "reward", "first", "terminal")

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, seed: int | None = None):
        if capacity < 2:
            raise ValueError(f"capacity must be >= 2 steps, got {capacity}")
        check_replay_bytes("sequence replay", capacity, 4 * (obs_dim + act_dim + 3))
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.prev_action = np.zeros((capacity, act_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.first = np.zeros(capacity, np.float32)
        self.terminal = np.zeros(capacity, np.float32)
        self.capacity, self.n, self._next, self.episode = capacity, 0, 0, None
        self.rng = np.random.default_rng(seed)

    def _push(self, obs, prev_action, reward, first, terminal) -> None:
        i = self._next
        self.obs[i], self.prev_action[i] = np.ravel(obs), np.ravel(prev_action)
        self.reward[i], self.first[i], self.terminal[i] = reward, first, terminal
        self._next = (i + 1) % self.capacity
        self.n = min(self.n + 1, self.capacity)

    def add(self, obs, action, reward, next_obs, terminated, episode: int = -1) -> None:
        """Store the transition (o, a, r, o', d) of ``episode``; o itself first if the episode is new."""
        if episode != self.episode or self.n == 0:
            self._push(obs, np.zeros_like(self.prev_action[0]), 0.0, 1.0, 0.0)
            self.episode = episode
        self._push(next_obs, action, reward, 0.0, float(terminated))

    def sample(self, batch_size: int, length: int) -> dict[str, torch.Tensor]:
        """``batch_size`` windows of ``length`` consecutive steps (uniform start, with replacement),
        each key shaped (batch_size, length, ·)."""
        if self.n < length:
            raise ValueError(f"the replay holds {self.n} steps, fewer than a sequence of {length}: "
                             "give learning_starts >= batch_length")
        oldest = (self._next - self.n) % self.capacity
        starts = self.rng.integers(0, self.n - length + 1, batch_size)
        rows = (oldest + starts[:, None] + np.arange(length)) % self.capacity
        return {k: torch.from_numpy(getattr(self, k)[rows]) for k in self.KEYS}

    def state_dict(self) -> dict:
        """The stored steps, counters and sampler state (`racelab.agents.common.replay_state`)."""
        return replay_state(self, self.KEYS, self.n, n=self.n, next=self._next, episode=self.episode)

    def load_state_dict(self, state: dict) -> None:
        """Restore `state_dict` into a replay of the same capacity and dimensions."""
        load_replay_state(self, self.KEYS, state)
        self.n, self._next, self.episode = state["n"], state["next"], state["episode"]


# ----------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------
class Dreamer(OffPolicyAgent):
    """Dreamer; see the module docstring. ``seed`` seeds the replay's sampler; ``prefill_policy``
    ``(obs, info) -> action`` (env units) drives the first ``learning_starts`` steps (None: uniform)."""

    kind = "dreamer"
    CONFIG = DreamerConfig
    LOSS_COLUMNS = LOSS_COLUMNS
    MODULES = ("world_model", "actor", "critic", "critic_slow", "return_norm", "model_opt", "actor_opt", "critic_opt")
    NETWORKS = ("world_model", "actor", "critic", "critic_slow", "return_norm")
    TARGETS = {"critic_slow": "critic"}

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, config: DreamerConfig | None = None,
                 seed: int | None = None, prefill_policy: Callable | None = None):
        super().__init__(observation_space, action_space, config or DreamerConfig())
        c, obs_dim, act_dim = self.config, self.obs_dim, self.act_dim
        self.world_model = WorldModel(obs_dim, act_dim, c.deter, c.stoch, c.classes, c.units)
        feat = self.world_model.rssm.feat_size
        self.actor = Actor(feat, act_dim, c.units)
        self.critic = mlp_head(feat, c.units, 2, 1)
        self.critic_slow = mlp_head(feat, c.units, 2, 1)
        self.critic_slow.load_state_dict(self.critic.state_dict())
        self.critic_slow.requires_grad_(False)
        self.return_norm = ReturnNorm()
        self.model_opt = adam(self.world_model.parameters(), c.lr_model)
        self.actor_opt = adam(self.actor.parameters(), c.lr_actor)
        self.critic_opt = adam(self.critic.parameters(), c.lr_critic)
        self.buffer = SequenceReplay(obs_dim, act_dim, c.buffer_size, seed=seed)
        self.prefill_policy = prefill_policy
        self.reset()

    # --- acting -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Start an episode: the zero latent state and a zero previous action."""
        self._h, self._z = self.world_model.rssm.initial(1)
        self._prev_action = torch.zeros(1, self.act_dim)

    def policy(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """Filter one observation into the latent state (its posterior mode when ``deterministic``, a
        sample otherwise), then the actor's mode or a sample: the action in [-1, 1]^|A|."""
        with torch.no_grad():
            embed = self.world_model.embed(obs.reshape(1, -1))
            self._h, self._z, _, _ = self.world_model.rssm.obs_step(self._h, self._z, self._prev_action, embed,
                                                                     sample=not deterministic)
            feat = torch.cat([self._h, self._z], -1)
            action = self.actor.mode(feat) if deterministic else self.actor.sample(feat)[0]
        self._prev_action = action
        return action[0]

    def explore(self, obs, rng: np.random.Generator) -> np.ndarray:
        """A sample of the actor plus N(0, σ²) noise (σ = ``exploration_noise``), clipped to [-1, 1]."""
        action = self.policy(torch.as_tensor(np.ravel(obs), dtype=torch.float32), deterministic=False).numpy()
        action = exploration_action(action, self.config.exploration_noise, rng)
        self._prev_action = torch.as_tensor(action, dtype=torch.float32).reshape(1, -1)  # what the env was given
        return self.to_env_action(action)

    def warmup_action(self, obs, info: dict, rng: np.random.Generator) -> np.ndarray:
        """The prefill policy's action (env units), or a uniform one without a prefill policy. The latent
        state is not filtered meanwhile: an episode that outlasts the prefill goes on from the zero state."""
        if self.prefill_policy is None:
            return self.random_action(rng)
        return np.asarray(self.prefill_policy(obs, info), np.float32)

    def end_episode(self, episode: int, lap_time: float | None) -> int:
        self.reset()
        return 0

    # --- imagination and the behaviour losses -------------------------------------------------
    def imagine(self, h: torch.Tensor, z: torch.Tensor, horizon: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Roll the prior and the actor ``horizon`` steps from the states (h, z), (N, ·). Returns the
        features cat(h_t, z_t) for t = 0 … H, (H + 1, N, F), the actions (H, N, |A|) and the actor's
        entropies (H, N). The actor sees sg(s_t); gradients reach it through the dynamics."""
        feats, actions, entropies = [torch.cat([h, z], -1)], [], []
        for _ in range(horizon):
            action, entropy = self.actor.sample(feats[-1].detach())
            h, z = self.world_model.rssm.imagine_step(h, z, action)
            feats.append(torch.cat([h, z], -1))
            actions.append(action)
            entropies.append(entropy)
        return torch.stack(feats), torch.stack(actions), torch.stack(entropies)

    def behaviour_losses(self, h: torch.Tensor, z: torch.Tensor, start_continue: torch.Tensor) -> tuple[
            torch.Tensor, torch.Tensor, dict]:
        """Eq. 7 and 8 from the start states (h, z) and their c_0: (actor loss, critic loss, floats)."""
        c = self.config
        feats, _, entropy = self.imagine(h, z, c.horizon)
        reward = self.world_model.predicted_reward(feats[1:])
        continues = self.world_model.continue_prob(feats[1:])
        returns = lambda_returns(reward, self.critic_slow(feats[1:]).squeeze(-1), c.gamma * continues,
                                 c.return_lambda)
        weights = discount_weights(start_continue, continues).detach()
        scale = self.return_norm.update(returns) if c.return_norm else torch.ones(())
        loss_actor = -(weights * returns).mean() / scale - c.actor_entropy * (weights * entropy).mean()
        value = self.critic(feats[:-1].detach()).squeeze(-1)
        loss_critic = (weights * 0.5 * (value - returns.detach()).pow(2)).mean()
        info = {"entropy": entropy.mean().item(), "imagined_return": returns.mean().item(),
                "return_scale": float(scale)}
        return loss_actor, loss_critic, info

    # --- one gradient step --------------------------------------------------------------------
    def sample_batches(self) -> tuple[dict, None]:
        return self.buffer.sample(self.config.batch_size, self.config.batch_length), None

    def _step(self, optimizer, loss: torch.Tensor, module: nn.Module) -> None:
        optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(module.parameters(), self.config.max_grad_norm)
        optimizer.step()

    def start_states(self, states: dict, terminal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Imagination's start states (h, z) and their c_0 = 1 − terminal: every posterior state of the
        batch, flattened to (B·T, ·), or a random ``imagine_starts`` of them (torch's generator)."""
        h, z, c0 = states["h"].detach().flatten(0, 1), states["z"].detach().flatten(0, 1), 1.0 - terminal.flatten()
        n = self.config.imagine_starts
        if 0 < n < len(h):
            pick = torch.randperm(len(h))[:n]
            h, z, c0 = h[pick], z[pick], c0[pick]
        return h, z, c0

    def update(self, batch: dict, extra: dict | None = None) -> dict[str, float]:
        """One world-model step on the batch of sequences, then one actor and one critic step on the
        imagination started from every posterior state of it, then ψ' ← ρ·ψ' + (1 − ρ)·ψ."""
        c = self.config
        loss_model, info, states = self.world_model.loss(batch, c.kl_balance, c.free_nats, c.kl_scale)
        self._step(self.model_opt, loss_model, self.world_model)
        with frozen(self.world_model):  # the actor's gradient flows through the model but does not train it
            loss_actor, loss_critic, behaviour = self.behaviour_losses(*self.start_states(states, batch["terminal"]))
            self._step(self.actor_opt, loss_actor, self.actor)
        self._step(self.critic_opt, loss_critic, self.critic)
        polyak_update(self.critic, self.critic_slow, c.polyak)
        self.n_updates += 1
        return {**info, "loss_actor": loss_actor.item(), "loss_critic": loss_critic.item(), **behaviour}


def train(env: gym.Env, config: DreamerConfig | None = None, total_steps: int = 10_000, seed: int = 0, log_csv=None,
          progress: bool = True, callback: Callable | None = None, threads: int | None = 1, resume_file=None,
          resume_every: int | None = None, resume_extra: dict | None = None, prefill_policy: Callable | None = None):
    """Train a Dreamer agent on ``env`` for ``total_steps`` env steps: `racelab.agents.off_policy.train`
    (prefill, updates, logs, resume checkpoints; see there) with this agent; ``prefill_policy(obs, info)``
    drives the first ``learning_starts`` steps (None: uniform actions). Returns (agent, history)."""
    config = config or DreamerConfig()
    if config.learning_starts < config.batch_length:
        raise ValueError(f"learning_starts {config.learning_starts} is shorter than one sequence (batch_length "
                         f"{config.batch_length}): the first update would find no sequence to replay")
    return off_policy.train(lambda: Dreamer(env.observation_space, env.action_space, config, seed=seed,
                                            prefill_policy=prefill_policy), env,
                            total_steps, seed, log_csv=log_csv, progress=progress, callback=callback, threads=threads,
                            resume_file=resume_file, resume_every=resume_every, resume_extra=resume_extra,
                            label="dreamer")
