"""Proximal Policy Optimization (PPO, Schulman, Wolski, Dhariwal, Radford and Klimov 2017) with the
clipped surrogate objective and generalized advantage estimation (GAE, Schulman et al. 2016): paper
002's agent.

PPO is on-policy: it collects a rollout of ``rollout_steps`` env steps with the current policy
π_θold, then takes ``epochs`` passes of minibatch gradient steps on that rollout alone, and throws it
away. The steps are kept small by clipping the probability ratio r_t(θ) = π_θ(a_t|s_t) / π_θold(a_t|s_t):

    L^CLIP(θ) = E_t[min(r_t(θ)·Â_t, clip(r_t(θ), 1 − ε, 1 + ε)·Â_t)]          (PPO paper, eq. 7)

Once r_t has moved more than ε away from 1 in the direction Â_t favours, the term stops growing and
its gradient is zero: a minibatch cannot push the policy far from the one that collected the data.
Actor and critic are trained together on (PPO paper, eq. 9, signs for minimisation)

    L(θ) = −L^CLIP(θ) + c_1·E_t[(V_θ(s_t) − R̂_t)²] − c_2·E_t[H[π_θ(·|s_t)]]

with c_1 = ``vf_coef``, c_2 = ``ent_coef``. The advantages come from GAE (GAE paper, eq. 16):

    δ_t = r_t + γ·(1 − term_t)·V(s'_t) − V(s_t),        Â_t = δ_t + γλ·(1 − done_t)·Â_{t+1},

s'_t the state after step t, done_t = term_t or trunc_t, and the value targets are R̂_t = Â_t + V(s_t).
The r_t here are the env's rewards times ``reward_scale`` (1 by default): a smaller scale makes the value
loss smaller against the policy loss on a shared network (chapter 05); the logs keep the env's rewards.

Where each equation lives:

- GAE Â_t and the targets R̂_t ................. `gae_advantages`
- advantage normalisation per minibatch ......... `normalize_advantages`
- −L^CLIP, eq. 7 ............................... `clipped_surrogate_loss`
- the value loss E[(V − R̂)²] .................. `value_loss` (no ½, as Stable-Baselines3: paper 002's
  value coefficient 0.5 is SB3's)
- the entropy bonus E[H] ........................ `entropy_bonus`
- eq. 9, the loss of one minibatch step ......... `ppo_loss`, `PPO.update`
- Algorithm 1 (rollouts, then K epochs) ......... `train`

Episode ends (Gymnasium 1.x vector envs). An episode that *terminates* (a crash, a lap) has no
future: δ_t = r_t − V(s_t). One that is *truncated* by a time limit would have gone on, so δ_t still
bootstraps from V of the final state s'_t. The vector env here runs with ``AutoresetMode.DISABLED``:
``step`` returns the final observation itself for an env whose episode ended, and `train` resets
that env with ``reset(seed=..., options={"reset_mask": ...})``. (Gymnasium's default, NEXT_STEP,
returns the final observation and spends the env's next step on the reset; SAME_STEP puts it in
``info["final_obs"]``.) Resetting explicitly lets every episode start from a seed drawn by the
training loop, so a resume checkpoint can rebuild the episodes in progress by replaying their
seeds and actions (`EpisodeRecorder`): a run resumed at a rollout boundary continues bit for bit.

Networks. A flat Box observation goes through two MLPs (actor and critic, ``hidden``, tanh: the
Stable-Baselines3 and CleanRL default). An image Box observation (uint8 frames, (H, W) or (k, H, W)
stacked, e.g. TileRace-v0's) goes through paper 003's CNN, the network DQN uses (`frames.PaperCNN`:
conv 8@7x7/4, pool, conv 16@3x3, pool, FC ``frame_hidden`` = 400, 256, ReLU), ending at its last
hidden layer and shared by both heads, as in CleanRL's Atari PPO; without the paper's dropout,
which would make π_θ(a|s) a random function, so that the ratio r_t differs from 1 at θ = θold and
the clip acts on noise (paper 003 gives PPO's network nowhere). A Dict observation goes through paper 002's multimodal
encoder (its Table 2, `MultimodalEncoder`), shared by both heads: a CNN per image (uint8 scaled to
[0, 1] inside the network), an MLP on the vectors (the lidar), joined into ``fusion_dim`` units with
a LayerNorm. Heads: a categorical distribution over a Discrete action space; for a Box action space
a Gaussian with a state-independent log standard deviation, whose samples are clipped to the box for
the env only (the log-probabilities are of the unclipped sample). Orthogonal initialisation, gains
√2 in the bodies, 0.01 for the actor head, 1 for the critic head (as CleanRL and SB3).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv
from torch import nn
from torch.distributions import Categorical, Normal
from tqdm.auto import tqdm

from racelab.agents.base import Agent
from racelab.agents.common import Interruption, TrainingLogs, adam, episode_row, flat_dim, read_tagged, seed_everything
from racelab.agents.frames import PaperCNN, is_image
from racelab.atomic import atomic_write

LOSS_COLUMNS = ("env_step", "update", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")
RESUME_FORMAT = "racelab-ppo-resume"
VECTOR = {"sync": SyncVectorEnv, "async": AsyncVectorEnv}


@dataclass
class PPOConfig:
    """All hyper-parameters. Paper 002's Table 3 gives ``clip_coef``, ``gamma``, ``gae_lambda``, ``lr``,
    ``minibatch_size`` (its "batch size"), ``rollout_steps`` (its n_steps), ``epochs``, ``vf_coef`` and
    ``ent_coef``; its Table 2 ``cnn_channels``, ``vector_hidden`` and ``fusion_dim``. The rest are
    Stable-Baselines3's PPO defaults (``max_grad_norm``, ``normalize_advantage``, ``hidden``, ``target_kl``,
    ``log_std_init``) or choices of this implementation (``reward_scale``, ``num_envs``, ``vector``)."""

    rollout_steps: int = field(default=512, metadata={
        "help": "env steps per rollout, all envs together (each env runs rollout_steps / num_envs); paper 002: 512",
        "min": 1, "max": 10**7})
    epochs: int = field(default=5, metadata={"help": "passes over each rollout; paper 002: 5", "min": 1, "max": 1000})
    minibatch_size: int = field(default=64, metadata={"help": "transitions per gradient step; paper 002: 64", "min": 1,
                                                      "max": 10**7})
    lr: float = field(default=8e-4, metadata={"help": "Adam learning rate; paper 002: 8e-4", "min": 0.0, "max": 1.0})
    gamma: float = field(default=0.99, metadata={"help": "discount γ", "min": 0.0, "max": 1.0})
    gae_lambda: float = field(default=0.95, metadata={"help": "GAE λ; paper 002: 0.95", "min": 0.0, "max": 1.0})
    clip_coef: float = field(default=0.2, metadata={"help": "ε: the ratio is clipped to [1 − ε, 1 + ε]; paper 002: 0.2",
                                                    "min": 0.0, "max": 10.0})
    vf_coef: float = field(default=0.5, metadata={"help": "c_1, weight of the value loss; paper 002: 0.5", "min": 0.0,
                                                  "max": 100.0})
    ent_coef: float = field(default=0.01, metadata={"help": "c_2, weight of the entropy bonus; paper 002: 0.01",
                                                    "min": 0.0, "max": 100.0})
    reward_scale: float = field(default=1.0, metadata={
        "help": "rewards are multiplied by this before the advantages and value targets (the logs keep the env's "
                "own); below 1 it shrinks the value loss's gradient on a shared encoder (not in paper 002; chapter "
                "05: 0.02)",
        "min": 1e-6, "max": 1e6})
    target_kl: float | None = field(default=None, metadata={
        "help": "an update stops at the first minibatch whose approximate KL from the rollout's policy exceeds 1.5 "
                "times this (SB3's target_kl; not in paper 002); none: every epoch runs",
        "min": 1e-6, "max": 100.0})
    max_grad_norm: float = field(default=0.5, metadata={
        "help": "gradients are rescaled to at most this global norm (SB3's default; not in paper 002)", "min": 0.0,
        "max": 10**6})
    normalize_advantage: bool = field(default=True, metadata={
        "help": "normalise the advantages of each minibatch to mean 0, std 1 (SB3's default)"})
    hidden: tuple[int, ...] = field(default=(64, 64), metadata={
        "help": "hidden layers of the actor and critic MLPs for a flat observation (SB3's default)", "min": 1,
        "max": 4096})
    cnn_channels: tuple[int, ...] = field(default=(32, 64, 64), metadata={
        "help": "channels of the three conv layers (8x8/4, 4x4/2, 3x3/1) on each camera image; paper 002: 32 64 64",
        "min": 1, "max": 1024})
    vector_hidden: tuple[int, ...] = field(default=(128, 128), metadata={
        "help": "MLP on a Dict observation's vectors (the lidar); paper 002: 128 128", "min": 1, "max": 4096})
    frame_hidden: tuple[int, ...] = field(default=(400, 256), metadata={
        "help": "fully connected layers after paper 003's CNN on an image Box observation (frames); paper 003's "
                "DQN: 400 256", "min": 1, "max": 4096})
    fusion_dim: int = field(default=512, metadata={
        "help": "units of the layer joining camera and lidar features (ReLU, LayerNorm); paper 002: 512", "min": 1,
        "max": 65_536})
    log_std_init: float = field(default=0.0, metadata={
        "help": "initial log σ of the Gaussian head (Box actions)", "min": -20.0, "max": 2.0})
    num_envs: int = field(default=1, metadata={"help": "envs stepped together in a Gymnasium vector env", "min": 1,
                                               "max": 256})
    vector: str = field(default="sync", metadata={
        "help": "sync (SyncVectorEnv, one process) or async (AsyncVectorEnv, one process per env)",
        "choices": ("sync", "async")})


# ----------------------------------------------------------------------------------------------
# The losses and advantages, as functions
# ----------------------------------------------------------------------------------------------
def gae_advantages(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, terminated: np.ndarray,
                   truncated: np.ndarray, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE over a rollout of arrays shaped (T, num_envs):

        δ_t = r_t + γ·(1 − term_t)·V(s'_t) − V(s_t)
        Â_t = δ_t + γλ·(1 − term_t)·(1 − trunc_t)·Â_{t+1},   Â_T = 0
        R̂_t = Â_t + V(s_t)

    ``next_values[t]`` = V(s'_t), s'_t the state step t led to: the next state of the same episode, or
    the final state of an episode that ended at t (unused when it terminated; a truncated episode
    bootstraps from it). The sum stops at every episode end, so no advantage leaks across a reset.
    Returns (Â, R̂) as float32."""
    rewards, values, next_values = (np.asarray(x, np.float32) for x in (rewards, values, next_values))
    alive = 1.0 - np.asarray(terminated, np.float32)
    going_on = alive * (1.0 - np.asarray(truncated, np.float32))
    advantages = np.zeros_like(rewards)
    last = np.zeros_like(rewards[0])
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * alive[t] * next_values[t] - values[t]
        last = delta + gamma * lam * going_on[t] * last
        advantages[t] = last
    return advantages, advantages + values


def normalize_advantages(advantages: torch.Tensor) -> torch.Tensor:
    """(Â − mean Â) / (std Â + 10⁻⁸) over a minibatch (unchanged when it holds one transition)."""
    if len(advantages) < 2:
        return advantages
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8)


def clipped_surrogate_loss(ratio: torch.Tensor, advantages: torch.Tensor, clip: float) -> torch.Tensor:
    """−L^CLIP = −E[min(r·Â, clip(r, 1 − ε, 1 + ε)·Â)], r = π_θ(a|s) / π_θold(a|s), ε = ``clip``."""
    return -torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean()


def value_loss(values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """L^VF = E[(V_θ(s_t) − R̂_t)²]."""
    return (values - returns).pow(2).mean()


def entropy_bonus(entropy: torch.Tensor) -> torch.Tensor:
    """E[H[π_θ(·|s_t)]], the mean entropy of the policy over the minibatch's states."""
    return entropy.mean()


def ppo_loss(policy_loss: torch.Tensor, loss_v: torch.Tensor, entropy: torch.Tensor, vf_coef: float,
             ent_coef: float) -> torch.Tensor:
    """L = −L^CLIP + c_1·L^VF − c_2·E[H] (PPO paper, eq. 9, to minimise; ``policy_loss`` is −L^CLIP)."""
    return policy_loss + vf_coef * loss_v - ent_coef * entropy


# ----------------------------------------------------------------------------------------------
# Networks
# ----------------------------------------------------------------------------------------------
def layer_init(layer: nn.Module, gain: float = math.sqrt(2)) -> nn.Module:
    """Orthogonal weights with ``gain``, zero bias."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def init_body(module: nn.Module) -> nn.Module:
    """`layer_init` (gain √2) on every linear and conv layer of ``module``."""
    for layer in module.modules():
        if isinstance(layer, (nn.Linear, nn.Conv2d)):
            layer_init(layer)
    return module


def mlp_body(in_dim: int, hidden, activation=nn.Tanh) -> nn.Sequential:
    """Linear → activation for each of ``hidden``'s layers."""
    layers, sizes = [], [in_dim, *hidden]
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), activation()]
    return init_body(nn.Sequential(*layers))


class MultimodalEncoder(nn.Module):
    """Paper 002's Table 2 on a Dict observation: each image (a Box of shape (H, W) or (C, H, W)) through
    its own CNN (conv 8x8 stride 4, 4x4 stride 2, 3x3 stride 1, ReLU each, flattened; uint8 images
    scaled to [0, 1] here), the 1-D Boxes (the lidar) concatenated through an MLP with ReLU, both joined
    by Linear → ReLU → LayerNorm into ``fusion_dim`` features. Takes the observation space, as
    Stable-Baselines3's features extractors do, and says its output size in ``features_dim``."""

    def __init__(self, observation_space: gym.spaces.Dict, cnn_channels=(32, 64, 64), vector_hidden=(128, 128),
                 fusion_dim: int = 512):
        super().__init__()
        if len(cnn_channels) != 3:
            raise ValueError(f"cnn_channels needs three values (one per conv layer), got {tuple(cnn_channels)}")
        spaces = dict(observation_space.items())
        self.image_keys = [k for k, s in spaces.items() if len(s.shape) in (2, 3)]
        self.vector_keys = [k for k, s in spaces.items() if len(s.shape) == 1]
        other = sorted(set(spaces) - set(self.image_keys) - set(self.vector_keys))
        if other:
            raise ValueError(f"observation keys {other} are neither images ((H, W) or (C, H, W)) nor vectors")
        self.scale = {k: 255.0 if spaces[k].dtype == np.uint8 else 1.0 for k in self.image_keys}
        self.cnns = nn.ModuleDict({k: self._cnn(spaces[k].shape, cnn_channels) for k in self.image_keys})
        self.vector_dim = sum(flat_dim(spaces[k]) for k in self.vector_keys)
        self.vector_mlp = mlp_body(self.vector_dim, vector_hidden, nn.ReLU) if self.vector_keys else None
        width = sum(self._flat_size(self.cnns[k], spaces[k].shape) for k in self.image_keys)
        width += vector_hidden[-1] if self.vector_keys else 0
        self.combiner = nn.Sequential(init_body(nn.Linear(width, fusion_dim)), nn.ReLU(), nn.LayerNorm(fusion_dim))
        self.features_dim = fusion_dim

    @staticmethod
    def _cnn(shape, channels) -> nn.Sequential:
        c1, c2, c3 = channels
        return init_body(nn.Sequential(nn.Conv2d(1 if len(shape) == 2 else shape[0], c1, 8, stride=4), nn.ReLU(),
                                       nn.Conv2d(c1, c2, 4, stride=2), nn.ReLU(), nn.Conv2d(c2, c3, 3, stride=1),
                                       nn.ReLU(), nn.Flatten()))

    @staticmethod
    def _flat_size(cnn: nn.Module, shape) -> int:
        with torch.no_grad():
            return cnn(torch.zeros(1, *((1, *shape) if len(shape) == 2 else shape))).shape[1]

    def forward(self, obs: dict) -> torch.Tensor:
        parts = []
        for k in self.image_keys:
            image = obs[k].float() / self.scale[k]
            parts.append(self.cnns[k](image.unsqueeze(1) if image.dim() == 3 else image))
        if self.vector_keys:
            vectors = torch.cat([obs[k].float().flatten(1) for k in self.vector_keys], 1)
            parts.append(self.vector_mlp(vectors))
        return self.combiner(torch.cat(parts, 1))


class ActorCritic(nn.Module):
    """π_θ(·|s) and V_θ(s): separate tanh MLPs for a flat Box observation, one shared paper-003 CNN
    (`frames.PaperCNN` without its output layer) for an image Box, one shared `MultimodalEncoder` for a
    Dict; a categorical (Discrete) or Gaussian (Box) actor head and a
    linear critic head."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, config: PPOConfig):
        super().__init__()
        c = config
        if isinstance(observation_space, gym.spaces.Dict):
            self.body = MultimodalEncoder(observation_space, c.cnn_channels, c.vector_hidden, c.fusion_dim)
            self.critic_body, width = None, c.fusion_dim
        elif is_image(observation_space):
            self.body = init_body(PaperCNN(observation_space.shape, None, c.frame_hidden))
            self.critic_body, width = None, self.body.features_dim
        else:
            obs_dim = flat_dim(observation_space)
            self.body, self.critic_body = mlp_body(obs_dim, c.hidden), mlp_body(obs_dim, c.hidden)
            width = c.hidden[-1]
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        outputs = int(action_space.n) if self.discrete else flat_dim(action_space)
        self.actor_head = layer_init(nn.Linear(width, outputs), 0.01)
        self.critic_head = layer_init(nn.Linear(width, 1), 1.0)
        if not self.discrete:
            self.log_std = nn.Parameter(torch.full((outputs,), float(c.log_std_init)))

    def forward(self, obs) -> tuple[torch.distributions.Distribution, torch.Tensor]:
        """(π_θ(·|s), V_θ(s)) for a batch of observations."""
        if self.critic_body is None:
            features = critic_features = self.body(obs)
        else:
            flat = obs.float().flatten(1)
            features, critic_features = self.body(flat), self.critic_body(flat)
        out = self.actor_head(features)
        # validate_args=False: the checks cost more than the small networks' forward pass
        dist = (Categorical(logits=out, validate_args=False) if self.discrete
                else Normal(out, self.log_std.exp().expand_as(out), validate_args=False))
        return dist, self.critic_head(critic_features).squeeze(-1)

    def log_prob(self, dist, actions: torch.Tensor) -> torch.Tensor:
        """log π(a|s) per state (summed over the action's dimensions for a Gaussian)."""
        return dist.log_prob(actions) if self.discrete else dist.log_prob(actions).sum(-1)

    def entropy(self, dist) -> torch.Tensor:
        """H[π(·|s)] per state (summed over the action's dimensions for a Gaussian)."""
        return dist.entropy() if self.discrete else dist.entropy().sum(-1)

    def mode(self, dist) -> torch.Tensor:
        """The deterministic action: the most probable one (argmax) or the Gaussian's mean."""
        return dist.probs.argmax(-1) if self.discrete else dist.mean


def as_tensor(obs):
    """A (batched) observation from numpy to torch: a dict of tensors for a Dict space."""
    if isinstance(obs, dict):
        return {k: torch.as_tensor(v) for k, v in obs.items()}
    return torch.as_tensor(obs)


def index(obs, idx):
    """Rows ``idx`` of a batched observation (a tensor or a dict of tensors)."""
    return {k: v[idx] for k, v in obs.items()} if isinstance(obs, dict) else obs[idx]


# ----------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------
class PPO(Agent):
    """The actor-critic, its optimiser and PPO's update; checkpoints and training state are
    `racelab.agents.base.Agent`'s, as the off-policy agents' are."""

    kind = "ppo"
    CONFIG = PPOConfig
    MODULES = ("net", "optimizer")
    NETWORKS = ("net",)
    LOSS_COLUMNS = LOSS_COLUMNS

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, config: PPOConfig | None = None):
        check_spaces(observation_space, action_space)
        self.config = config or PPOConfig()
        self.observation_space, self.action_space = observation_space, action_space
        self.net = ActorCritic(observation_space, action_space, self.config)
        self.optimizer = adam(self.net.parameters(), self.config.lr)
        self.n_updates = 0
        self.metadata: dict = {}  # what `save` was given, restored by `load`

    # --- acting -------------------------------------------------------------------------------
    def to_env_action(self, actions: torch.Tensor) -> np.ndarray:
        """Network actions to the env's: indices, or a Gaussian sample clipped to the box."""
        if self.net.discrete:
            return actions.numpy()
        return np.clip(actions.numpy(), self.action_space.low, self.action_space.high).astype(self.action_space.dtype)

    def step(self, obs) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample actions for a batch of observations (numpy): (a, log π(a|s), V(s))."""
        with torch.no_grad():
            dist, value = self.net(as_tensor(obs))
            actions = dist.sample()
            return actions, self.net.log_prob(dist, actions), value

    def value(self, obs) -> torch.Tensor:
        with torch.no_grad():
            return self.net(as_tensor(obs))[1]

    def act(self, obs, deterministic: bool = False):
        """An action for one observation, in the env's units (deterministic: argmax or the mean)."""
        batch = {k: np.asarray(v)[None] for k, v in obs.items()} if isinstance(obs, dict) else np.asarray(obs)[None]
        with torch.no_grad():
            dist, _ = self.net(as_tensor(batch))
            action = self.to_env_action(self.net.mode(dist) if deterministic else dist.sample())[0]
        return int(action) if self.net.discrete else action

    # --- learning -----------------------------------------------------------------------------
    def update(self, batch: dict, rng: np.random.Generator) -> dict[str, float]:
        """``epochs`` passes over the rollout ``batch`` (obs, actions, logprobs, advantages, returns; one
        row per transition) in random minibatches drawn with ``rng``, one gradient step of `ppo_loss`
        each; with ``target_kl``, the update stops before the first minibatch whose approximate KL
        exceeds 1.5 ``target_kl``. Returns the policy and value losses, entropy, approximate KL
        (E[(r − 1) − log r]) and the share of clipped ratios, averaged over the steps taken."""
        c, n = self.config, len(batch["advantages"])
        stats = {k: [] for k in LOSS_COLUMNS[2:]}
        for _ in range(c.epochs):
            for idx in torch.from_numpy(rng.permutation(n)).split(c.minibatch_size):
                dist, values = self.net(index(batch["obs"], idx))
                log_ratio = self.net.log_prob(dist, batch["actions"][idx]) - batch["logprobs"][idx]
                ratio = log_ratio.exp()
                approx_kl = ((ratio - 1) - log_ratio).mean()
                if c.target_kl is not None and approx_kl.item() > 1.5 * c.target_kl:
                    return self._finish_update(stats)  # the policy has moved far enough from π_θold
                advantages = batch["advantages"][idx]
                if c.normalize_advantage:
                    advantages = normalize_advantages(advantages)
                loss_pi = clipped_surrogate_loss(ratio, advantages, c.clip_coef)
                loss_v = value_loss(values, batch["returns"][idx])
                entropy = entropy_bonus(self.net.entropy(dist))
                self.optimizer.zero_grad()
                ppo_loss(loss_pi, loss_v, entropy, c.vf_coef, c.ent_coef).backward()
                nn.utils.clip_grad_norm_(self.net.parameters(), c.max_grad_norm)
                self.optimizer.step()
                with torch.no_grad():
                    for key, value in (("policy_loss", loss_pi), ("value_loss", loss_v), ("entropy", entropy),
                                       ("approx_kl", approx_kl),
                                       ("clip_fraction", ((ratio - 1).abs() > c.clip_coef).float().mean())):
                        stats[key].append(value.item())
        return self._finish_update(stats)

    def _finish_update(self, stats: dict[str, list[float]]) -> dict[str, float]:
        """Count the update; its statistics averaged over the gradient steps it took (at least one: the
        first minibatch's ratio is 1, its KL 0)."""
        self.n_updates += 1
        return {k: float(np.mean(v)) for k, v in stats.items()}

def check_spaces(observation_space: gym.Space, action_space: gym.Space) -> None:
    """PPO here takes a flat Box, an image Box (uint8 frames) or a Dict of Boxes observation, and a Discrete
    or bounded 1-D Box action."""
    flat = (isinstance(observation_space, gym.spaces.Box) and len(observation_space.shape) == 1
            or is_image(observation_space))
    multimodal = isinstance(observation_space, gym.spaces.Dict) and all(
        isinstance(s, gym.spaces.Box) for s in observation_space.values())
    if not (flat or multimodal):
        raise ValueError(f"PPO needs a 1-D Box, a uint8 image Box ((H, W) or (k, H, W)) or a Dict of Boxes "
                         f"observation space, got {observation_space} (gymnasium.wrappers.FlattenObservation "
                         "flattens other Boxes)")
    box = (isinstance(action_space, gym.spaces.Box) and len(action_space.shape) == 1
           and np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high)))
    if not (box or (isinstance(action_space, gym.spaces.Discrete) and action_space.start == 0)):
        raise ValueError(f"PPO needs a Discrete(n) or a bounded 1-D Box action space, got {action_space}")


# ----------------------------------------------------------------------------------------------
# Vector envs and the episodes in progress
# ----------------------------------------------------------------------------------------------
class EpisodeRecorder(gym.Wrapper):
    """Keeps the reset seed and the actions of the episode in progress (``record``); `replay` plays
    ``replay_record`` (a record of an earlier run) again, rebuilding that episode's state."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.record = {"seed": None, "actions": []}
        self.replay_record = None

    def reset(self, *, seed=None, options=None):
        self.record = {"seed": seed, "actions": []}
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self.record["actions"].append(np.array(action))
        return self.env.step(action)

    def replay(self):
        """Reset with the recorded seed and take the recorded actions; returns the last observation."""
        record, self.replay_record = self.replay_record, None
        obs, _ = self.reset(seed=record["seed"])
        for action in record["actions"]:
            obs, _, terminated, truncated, _ = self.step(action)
            if terminated or truncated:
                raise ValueError("replaying an episode in progress ended it: the env is not deterministic given "
                                 "its reset seed and actions, so this run cannot be resumed; start it again")
        return obs


def make_vector_env(make_env: Callable[[], gym.Env], config: PPOConfig) -> gym.vector.VectorEnv:
    """``num_envs`` copies of ``make_env()`` (each in an `EpisodeRecorder`) in a Sync or Async vector
    env without autoreset (`train` resets each env when its episode ends)."""
    return VECTOR[config.vector]([lambda: EpisodeRecorder(make_env()) for _ in range(config.num_envs)],
                                 autoreset_mode=AutoresetMode.DISABLED)


def episode_seeds(rng: np.random.Generator, mask: np.ndarray) -> list[int | None]:
    """A reset seed from ``rng`` for each env whose ``mask`` is set (None for the others)."""
    return [int(rng.integers(2**31 - 1)) if m else None for m in mask]


def env_info(infos: dict, i: int) -> dict:
    """Env ``i``'s own info from a vector env's batched ``infos`` (keys it did not report left out;
    nested dicts are batched key by key)."""
    return {k: env_info(v, i) if isinstance(v, dict) else v[i] for k, v in infos.items()
            if not k.startswith("_") and infos.get("_" + k, np.ones(i + 1))[i]}


def obs_equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    return np.array_equal(a, b)


def obs_row(obs, i: int):
    return {k: v[i] for k, v in obs.items()} if isinstance(obs, dict) else obs[i]


def stack_obs(rows: list):
    """A list of batched observations (numpy) into one tensor (or dict of tensors) with the rows joined."""
    if isinstance(rows[0], dict):
        return {k: torch.from_numpy(np.concatenate([r[k] for r in rows])) for k in rows[0]}
    return torch.from_numpy(np.concatenate(rows))


def rollout_batch(rows: dict, last_values: np.ndarray, config: PPOConfig) -> dict:
    """`PPO.update`'s batch from a rollout's per-step lists ``rows`` (each entry one vector step) and
    V of the observations after it (``last_values``): `gae_advantages` with V(s'_t) = V(s_{t+1}) unless
    the episode ended at t (then the final state's value, ``rows["next_values"]``), the time and env
    axes flattened into one (t-major)."""
    values = torch.stack(rows["values"]).numpy()
    terminated, truncated = np.stack(rows["terminated"]), np.stack(rows["truncated"])
    following = np.concatenate([values[1:], last_values[None]])
    next_values = np.where(terminated | truncated, torch.stack(rows["next_values"]).numpy(), following)
    advantages, returns = gae_advantages(config.reward_scale * np.stack(rows["rewards"]), values, next_values,
                                         terminated, truncated, config.gamma, config.gae_lambda)
    return {"obs": stack_obs(rows["obs"]), "actions": torch.cat(rows["actions"]), "logprobs": torch.cat(rows["logprobs"]),
            "advantages": torch.from_numpy(advantages.reshape(-1)), "returns": torch.from_numpy(returns.reshape(-1))}


# ----------------------------------------------------------------------------------------------
# Resume checkpoints (at rollout boundaries)
# ----------------------------------------------------------------------------------------------
def save_resume(path, agent: PPO, rng: np.random.Generator, envs, obs, logs: TrainingLogs, loop: dict,
                extra: dict | None) -> None:
    """The whole training state between two rollouts, atomically: the agent, the RNGs, the loop's
    counters and episode sums, each env's episode in progress (its seed and actions), the current
    observations and the logs' lengths."""
    episodes = [{"seed": r["seed"], "actions": torch.as_tensor(np.array(r["actions"]))} for r in envs.get_attr("record")]
    state = {"format": RESUME_FORMAT, "loop": loop, "agent": agent.training_state(), "episodes": episodes,
             "obs": as_tensor(obs), "log_sizes": logs.sizes(), "extra": dict(extra or {}),
             "rng": {"torch": torch.get_rng_state(), "numpy": rng.bit_generator.state}}
    with atomic_write(path, "wb") as fh:
        torch.save(state, fh)


def load_resume(path, agent: PPO, rng: np.random.Generator, envs, logs: TrainingLogs, seed: int,
                extra: dict | None):
    """Restore what `save_resume` wrote; the envs replay their episodes in progress, and each must come
    back to the observation saved. Returns (loop state, current observations)."""
    state = read_tagged(path, RESUME_FORMAT, "PPO resume checkpoint")
    if state["loop"]["seed"] != seed:
        raise ValueError(f"resume checkpoint {path} is of seed {state['loop']['seed']}, not {seed}")
    if len(state["episodes"]) != envs.num_envs:
        raise ValueError(f"resume checkpoint {path} has {len(state['episodes'])} envs, this run {envs.num_envs}")
    agent.load_training_state(state["agent"], path)
    torch.set_rng_state(state["rng"]["torch"])
    rng.bit_generator.state = state["rng"]["numpy"]
    envs.reset(seed=[e["seed"] for e in state["episodes"]])
    envs.set_attr("replay_record", [{"seed": e["seed"], "actions": list(e["actions"].numpy())}
                                    for e in state["episodes"]])
    replayed = envs.call("replay")
    obs = {k: v.numpy() for k, v in state["obs"].items()} if isinstance(state["obs"], dict) else state["obs"].numpy()
    for i, row in enumerate(replayed):
        if not obs_equal(row, obs_row(obs, i)):
            raise ValueError(f"resume checkpoint {path}: env {i} replayed its episode to another observation than "
                             "the one saved (the env changed, or is not deterministic); start the run again")
    logs.restore(state["log_sizes"], path)
    if extra is not None:
        extra.clear()
        extra.update(state["extra"])
    return state["loop"], obs


# ----------------------------------------------------------------------------------------------
# The training loop (PPO paper, Algorithm 1)
# ----------------------------------------------------------------------------------------------
def train(make_env: Callable[[], gym.Env], config: PPOConfig | None = None, total_steps: int = 10_000, seed: int = 0,
          log_csv=None, progress: bool = True, callback: Callable | None = None, threads: int | None = 1,
          resume_file=None, resume_every: int | None = None, resume_extra: dict | None = None,
          agent: PPO | None = None):
    """Train PPO for ``total_steps`` env steps (all envs together; the last rollout is shortened to fit,
    so the count is rounded up to a multiple of ``num_envs``) on ``num_envs`` copies of ``make_env()``.

    Each iteration collects ``rollout_steps`` transitions, computes `gae_advantages`, and runs
    `PPO.update`. ``log_csv``: one row per finished episode (`CSV_COLUMNS`, ``env_step`` the total env
    steps when it ended); beside it ``losses.csv``, one row per update (`LOSS_COLUMNS`).
    ``callback(agent, row)`` after each episode; returning True stops training. ``threads``: torch
    threads during training (restored afterwards; None leaves them). ``agent``: go on training this
    agent (e.g. the one a curriculum's previous stage trained; its config is used, so ``config`` must be
    None) instead of a new one.

    Resuming: with ``resume_file`` and ``resume_every``, after the first update past every
    ``resume_every`` env steps the whole state goes to ``resume_file`` (`save_resume`); a run
    started when that file exists continues from it, bit for bit, ``resume_extra`` (the caller's own
    dict) refilled in place. Deterministic given ``seed``: torch's generator (actions), the numpy
    generator (episode reset seeds, minibatch order) and so every env's episodes. Returns (agent,
    history), history the list of logged rows.
    """
    if agent is not None and config is not None:
        raise ValueError("give either an agent to train further (its config is used) or a config, not both")
    config = agent.config if agent is not None else config or PPOConfig()
    if config.rollout_steps % config.num_envs:
        raise ValueError(f"rollout_steps {config.rollout_steps} is not a multiple of num_envs {config.num_envs}; "
                         "give a rollout_steps that num_envs divides")
    previous_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    envs = make_vector_env(make_env, config)
    logs = None
    with Interruption() as interruption:
        try:
            rng = seed_everything(seed)
            spaces = (envs.single_observation_space, envs.single_action_space)
            if agent is None:
                agent = PPO(*spaces, config)
            elif (agent.observation_space, agent.action_space) != spaces:
                raise ValueError(f"the agent's spaces {agent.observation_space}, {agent.action_space} are not the env's "
                                 f"{spaces[0]}, {spaces[1]}")
            logs = TrainingLogs(log_csv, LOSS_COLUMNS)
            n = config.num_envs
            if resume_file is not None and Path(resume_file).exists():
                loop, obs = load_resume(resume_file, agent, rng, envs, logs, seed, resume_extra)
            else:
                logs.start()
                obs, _ = envs.reset(seed=episode_seeds(rng, np.ones(n, bool)))
                loop = {"seed": seed, "step": 0, "episode": 0, "history": [], "wall_s": 0.0,
                        "returns": [0.0] * n, "lengths": [0] * n}
            step, saved_at, history = loop["step"], loop["step"], loop["history"]
            start = time.perf_counter() - loop["wall_s"]
            bar = tqdm(total=total_steps, initial=step, disable=not progress, desc=f"ppo seed {seed}")
            while step < total_steps:
                horizon = min(config.rollout_steps // n, math.ceil((total_steps - step) / n))
                # --- collect a rollout with π_θold -----------------------------------------------------
                rows = {k: [] for k in ("obs", "actions", "logprobs", "values", "rewards", "next_values", "terminated",
                                        "truncated")}
                for _ in range(horizon):
                    interruption.check(step)
                    actions, logprobs, values = agent.step(obs)
                    next_obs, rewards, terminated, truncated, infos = envs.step(agent.to_env_action(actions))
                    done = terminated | truncated
                    # V(s'_t) of an episode that was truncated here: its final observation is next_obs.
                    final_values = agent.value(next_obs) if truncated.any() else torch.zeros(n)
                    for key, value in (("obs", obs), ("actions", actions), ("logprobs", logprobs), ("values", values),
                                       ("rewards", rewards), ("next_values", final_values),
                                       ("terminated", terminated), ("truncated", truncated)):
                        rows[key].append(value)
                    step += n
                    bar.update(n)
                    for i in range(n):
                        loop["returns"][i] += float(rewards[i])
                        loop["lengths"][i] += 1
                    stop = False
                    for i in np.flatnonzero(done):
                        row = episode_row(step, loop["episode"], loop["returns"][i], loop["lengths"][i],
                                          env_info(infos, i), time.perf_counter() - start)
                        history.append(row)
                        logs.write(row, None)
                        bar.set_postfix(episode=loop["episode"], ret=f"{loop['returns'][i]:.1f}")
                        loop["episode"] += 1
                        loop["returns"][i], loop["lengths"][i] = 0.0, 0
                        stop = stop or (callback is not None and bool(callback(agent, row)))
                    if stop:
                        return agent, history
                    if done.any():
                        next_obs, _ = envs.reset(seed=episode_seeds(rng, done), options={"reset_mask": done})
                    obs = next_obs
                # --- advantages, then K epochs of minibatch steps on the flattened rollout -------------
                losses = agent.update(rollout_batch(rows, agent.value(obs).numpy(), config), rng)
                logs.write(None, {"env_step": step, "update": agent.n_updates, **losses})
                if resume_file is not None and resume_every and step - saved_at >= resume_every and step < total_steps:
                    loop.update(step=step, wall_s=time.perf_counter() - start)
                    save_resume(resume_file, agent, rng, envs, obs, logs, loop, resume_extra)
                    saved_at = step
            bar.close()
            return agent, history
        finally:
            envs.close()
            if logs is not None:
                logs.close()
            torch.set_num_threads(previous_threads)
