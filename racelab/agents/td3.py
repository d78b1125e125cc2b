"""Twin Delayed DDPG (TD3, Fujimoto, van Hoof and Meger 2018): DDPG with three fixes for the
over-estimation that makes a deterministic actor-critic diverge.

DDPG learns a deterministic policy a = π_φ(s) and a critic Q_θ(s, a) by regressing Q onto
y = r + γ·Q_θ'(s', π_φ'(s')) and following the deterministic policy gradient
∇_φ J = E[∇_a Q_θ(s, a)|_{a=π_φ(s)} ∇_φ π_φ(s)]. The actor climbs every error of the critic that
points upwards, and the target feeds those errors back into Q. TD3 adds:

1. **Clipped double Q-learning** (TD3 paper, eq. 10): two critics, and the smaller of their targets,
   y = r + γ·(1 − d)·min_{i=1,2} Q_θ'_i(s', ã). An over-estimate must now fool both critics.
2. **Target policy smoothing** (eq. 14-15): ã = clip(π_φ'(s') + clip(ε, −c, c), −1, 1),
   ε ~ N(0, σ̃²): the target averages Q over a small neighbourhood of the action, so a narrow
   spike in Q cannot be exploited.
3. **Delayed policy updates** (Sec. 5.2): the actor and all target networks change once every
   ``policy_delay`` critic steps, so the actor follows a critic whose error has had time to shrink;
   the targets move by Polyak averaging θ' ← τ·θ + (1 − τ)·θ' (here ρ = 1 − τ = ``polyak``).

Exploration is Gaussian noise on the deterministic action, a = clip(π_φ(s) + N(0, σ²), −1, 1)
(the paper's σ = 0.1).

Beyond the paper, ``preactivation_penalty`` w adds w·E[max(|u_φ(s)| − f, 0)²] to the actor loss, u
the actor's output before its tanh and f = ``preactivation_free``. Without it the actor can drive u far into the tanh's flat tails, where
∂tanh/∂u ≈ 0: the action sticks at a corner of the box whatever the critic says (chapter 06
measures this; it is paper 001's [1, 1] collapse).

Where each equation lives:

- eq. 10, clipped double-Q target y .......... `clipped_double_q_target`
- eq. 14-15, target policy smoothing ã ....... `smoothed_target_action`
- the critic loss Σ_i E[(Q_θi(s, a) − y)²] ... `TD3.critic_loss`
- eq. 1 / Algorithm 1, actor loss −Q_θ1 ...... `TD3.actor_loss` (critics frozen; + the penalty)
- delayed update and θ' ← τθ + (1 − τ)θ' ..... `TD3.update`, `racelab.agents.common.polyak_update`
- exploration a = π(s) + ε ................... `racelab.agents.common.exploration_action`, `TD3.explore`
- Algorithm 1's outer loop ................... `train` (`racelab.agents.off_policy.train`)

Spaces: any Gymnasium env with a Box observation (flattened) and a bounded Box action. The actor
acts in [-1, 1]^|A| (a tanh output); `TD3.act` rescales to the env's bounds, and the replay buffer
stores the [-1, 1] action.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from racelab.agents import off_policy
from racelab.agents.common import QNet, ReplayBuffer, adam, exploration_action, frozen, mlp, polyak_update
from racelab.agents.off_policy import OffPolicyAgent

LOSS_COLUMNS = ("env_step", "episode", "updates", "loss_q", "loss_pi", "q_mean")


@dataclass
class TD3Config:
    """All hyper-parameters; the TD3 paper's values (its Table 3) unless a comment says otherwise.
    Stable-Baselines3's defaults, which paper 001 trained with, are given where they differ."""

    hidden: tuple[int, ...] = field(default=(256, 256), metadata={
        "help": "actor and critic hidden layer sizes; TD3 paper and SB3: [400, 300]", "min": 1, "max": 4096})
    gamma: float = field(default=0.99, metadata={"help": "discount γ", "min": 0.0, "max": 1.0})
    polyak: float = field(default=0.995, metadata={
        "help": "ρ = 1 − τ in target ← ρ·target + (1 − ρ)·online; the paper's τ = 0.005", "min": 0.0, "max": 1.0})
    lr_actor: float = field(default=3e-4, metadata={"help": "actor learning rate; paper and SB3: 1e-3", "min": 0.0})
    lr_critic: float = field(default=3e-4, metadata={"help": "critic learning rate; paper and SB3: 1e-3",
                                                     "min": 0.0})
    batch_size: int = field(default=256, metadata={"help": "transitions per gradient step; paper: 100", "min": 1,
                                                   "max": 65_536})
    buffer_size: int = field(default=1_000_000, metadata={"help": "replay buffer capacity", "min": 1, "max": 10**8})
    learning_starts: int = field(default=1000, metadata={
        "help": "env steps of uniform random actions before the first update; paper: 10000, SB3: 100",
        "min": 0, "max": 10**9})
    update_every: int = field(default=1, metadata={"help": "env steps between rounds of updates", "min": 1,
                                                   "max": 10**9})
    gradient_steps: int = field(default=1, metadata={"help": "gradient steps per round", "min": 1, "max": 10_000})
    exploration_noise: float = field(default=0.1, metadata={
        "help": "σ of the Gaussian exploration noise on the [-1, 1] action; SB3: none unless given", "min": 0.0,
        "max": 10.0})
    policy_noise: float = field(default=0.2, metadata={"help": "σ̃ of the target policy smoothing noise", "min": 0.0,
                                                       "max": 10.0})
    noise_clip: float = field(default=0.5, metadata={"help": "c: the smoothing noise is clipped to [-c, c]",
                                                     "min": 0.0, "max": 10.0})
    policy_delay: int = field(default=2, metadata={"help": "critic steps per actor and target step", "min": 1,
                                                   "max": 10_000})
    preactivation_penalty: float = field(default=0.0, metadata={
        "help": "w of w·mean(max(|u| − free, 0)²) added to the actor loss, u the actor's output before its tanh "
                "(not in the TD3 paper): keeps the tanh out of saturation, where its gradient vanishes",
        "min": 0.0, "max": 100.0})
    preactivation_free: float = field(default=0.0, metadata={
        "help": "free: |u| up to which the pre-activation penalty is zero (2 keeps tanh(u) within ±0.96 unpenalised)",
        "min": 0.0, "max": 100.0})


# ----------------------------------------------------------------------------------------------
# The three fixes and exploration, as functions
# ----------------------------------------------------------------------------------------------
def clipped_double_q_target(reward: torch.Tensor, terminated: torch.Tensor, q1_next: torch.Tensor,
                            q2_next: torch.Tensor, gamma: float) -> torch.Tensor:
    """Eq. 10: y = r + γ·(1 − d)·min(Q_θ'1(s', ã), Q_θ'2(s', ã)), d = ``terminated`` (a time-limit
    truncation is not terminal: the target still bootstraps from s')."""
    return reward + gamma * (1 - terminated) * torch.min(q1_next, q2_next)


def smoothed_target_action(target_action: torch.Tensor, noise: torch.Tensor, noise_clip: float) -> torch.Tensor:
    """Eq. 14-15: ã = clip(π_φ'(s') + clip(ε, −c, c), −1, 1) for ε = ``noise`` (drawn from N(0, σ̃²))."""
    return (target_action + noise.clamp(-noise_clip, noise_clip)).clamp(-1.0, 1.0)


class Actor(nn.Module):
    """π_φ(s) = tanh(u_φ(s)), u an MLP: a deterministic action in [-1, 1]^|A|."""

    def __init__(self, obs_dim: int, act_dim: int, hidden):
        super().__init__()
        self.net = mlp([obs_dim, *hidden, act_dim])

    def preactivation(self, obs):
        """u_φ(s), the action before its tanh."""
        return self.net(obs)

    def forward(self, obs):
        return torch.tanh(self.net(obs))


# ----------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------
class TD3(OffPolicyAgent):
    """TD3; see the module docstring. ``seed`` seeds the replay buffer's sampler."""

    kind = "td3"
    CONFIG = TD3Config
    LOSS_COLUMNS = LOSS_COLUMNS
    MODULES = ("actor", "actor_target", "q1", "q2", "q1_target", "q2_target", "actor_opt", "critic_opt")
    NETWORKS = ("actor", "actor_target", "q1", "q2", "q1_target", "q2_target")
    TARGETS = {"actor_target": "actor", "q1_target": "q1", "q2_target": "q2"}

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, config: TD3Config | None = None,
                 seed: int | None = None):
        super().__init__(observation_space, action_space, config or TD3Config())
        c, obs_dim, act_dim = self.config, self.obs_dim, self.act_dim
        self.actor = Actor(obs_dim, act_dim, c.hidden)
        self.q1, self.q2 = QNet(obs_dim, act_dim, c.hidden), QNet(obs_dim, act_dim, c.hidden)
        self.actor_target, self.q1_target, self.q2_target = (copy.deepcopy(n) for n in (self.actor, self.q1, self.q2))
        for net in (self.actor_target, self.q1_target, self.q2_target):
            net.requires_grad_(False)
        self.actor_opt = adam(self.actor.parameters(), c.lr_actor)
        self.critic_opt = adam([*self.q1.parameters(), *self.q2.parameters()], c.lr_critic)
        self.buffer = ReplayBuffer(obs_dim, act_dim, c.buffer_size, seed=seed)

    # --- acting -------------------------------------------------------------------------------
    def policy(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """π_φ(s); the policy is deterministic either way (exploration noise is `explore`'s)."""
        return self.actor(obs)

    def explore(self, obs, rng: np.random.Generator) -> np.ndarray:
        with torch.no_grad():
            a = self.actor(torch.as_tensor(np.ravel(obs), dtype=torch.float32)).numpy()
        return self.to_env_action(exploration_action(a, self.config.exploration_noise, rng))

    # --- losses -------------------------------------------------------------------------------
    def critic_target(self, batch: dict) -> torch.Tensor:
        """y of eq. 10 at the smoothed target action ã of eq. 14-15 (target networks θ', φ')."""
        c, next_obs = self.config, batch["next_obs"]
        with torch.no_grad():
            mu_next = self.actor_target(next_obs)
            next_action = smoothed_target_action(mu_next, torch.randn_like(mu_next) * c.policy_noise, c.noise_clip)
            return clipped_double_q_target(batch["reward"], batch["terminated"], self.q1_target(next_obs, next_action),
                                           self.q2_target(next_obs, next_action), c.gamma)

    def critic_loss(self, batch: dict) -> tuple[torch.Tensor, float]:
        """L(θ_1, θ_2) = Σ_i E_B[(Q_θi(s, a) − y)²]; returns (loss, mean Q_θ1 on the batch)."""
        y = self.critic_target(batch)
        q1 = self.q1(batch["obs"], batch["action"])
        return F.mse_loss(q1, y) + F.mse_loss(self.q2(batch["obs"], batch["action"]), y), q1.detach().mean().item()

    def actor_loss(self, obs: torch.Tensor) -> torch.Tensor:
        """−E_B[Q_θ1(s, π_φ(s))]: its gradient in φ is the deterministic policy gradient (eq. 1); plus
        w·E_B[max(|u_φ(s)| − f, 0)²] when w = ``preactivation_penalty`` is set (see `TD3Config`)."""
        c, u = self.config, self.actor.preactivation(obs)
        loss = -self.q1(obs, torch.tanh(u)).mean()
        if c.preactivation_penalty:
            loss = loss + c.preactivation_penalty * (u.abs() - c.preactivation_free).clamp(min=0).pow(2).mean()
        return loss

    # --- one gradient step (Algorithm 1, inner loop) ------------------------------------------
    def update(self, batch: dict, extra: dict | None = None) -> dict[str, float]:
        """A critic step; every ``policy_delay``-th call also an actor step (critics frozen) and the
        Polyak step of all three target networks. Returns loss_q and q_mean, and loss_pi when the
        actor moved."""
        c = self.config
        loss_q, q_mean = self.critic_loss(batch)
        self.critic_opt.zero_grad()
        loss_q.backward()
        self.critic_opt.step()
        self.n_updates += 1
        info = {"loss_q": loss_q.item(), "q_mean": q_mean}
        if self.n_updates % c.policy_delay == 0:
            with frozen(self.q1, self.q2):
                loss_pi = self.actor_loss(batch["obs"])
                self.actor_opt.zero_grad()
                loss_pi.backward()
            self.actor_opt.step()
            for net, target in ((self.actor, self.actor_target), (self.q1, self.q1_target), (self.q2, self.q2_target)):
                polyak_update(net, target, c.polyak)
            info["loss_pi"] = loss_pi.item()
        return info


def train(env: gym.Env, config: TD3Config | None = None, total_steps: int = 10_000, seed: int = 0, log_csv=None,
          progress: bool = True, callback: Callable | None = None, threads: int | None = 1, resume_file=None,
          resume_every: int | None = None, resume_extra: dict | None = None):
    """Train a TD3 agent on ``env`` for ``total_steps`` env steps: `racelab.agents.off_policy.train`
    (warm-up, updates, logs, resume checkpoints; see there) with this agent. Returns (agent, history)."""
    config = config or TD3Config()
    return off_policy.train(lambda: TD3(env.observation_space, env.action_space, config, seed=seed), env,
                            total_steps, seed, log_csv=log_csv, progress=progress, callback=callback, threads=threads,
                            resume_file=resume_file, resume_every=resume_every, resume_extra=resume_extra,
                            label="td3")
