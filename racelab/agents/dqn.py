"""Deep Q-Network (DQN, Mnih et al. 2015) from pixels, with paper 003's network and hyper-parameters.

DQN learns the action values Q_θ(s, a) of a discrete action space and acts greedily on them,
a = argmax_a Q_θ(s, a). It regresses Q_θ(s, a) onto the one-step Bellman target of a *target
network* θ⁻, a copy of θ refreshed every C steps, on minibatches drawn uniformly from a *replay
buffer* of past transitions (which breaks the correlation of consecutive frames):

    y = r + γ (1 − d) max_a' Q_θ⁻(s', a'),        L(θ) = E_B[ℓ(Q_θ(s, a) − y)],

d = 1 only when s' is terminal: a time-limit truncation bootstraps from s' like any other step.
ℓ is the Huber loss (Mnih et al.'s error clipping); paper 003's eq. 3 writes the square (``loss="mse"``).
Double DQN (van Hasselt et al. 2016, ``double_dqn``) picks a' with the online network and values it
with the target one, y = r + γ (1 − d) Q_θ⁻(s', argmax_a' Q_θ(s', a')), against max's over-estimate.
Exploration is ε-greedy: a uniform random action with probability ε, else the greedy one.

Paper 003's choices (Tables I-II, §III-V) and where the paper contradicts itself:

- **network** (§V-A): 96x96 grayscale frames (3 stacked) -> conv 8@7x7 stride 4, ReLU, 2x2 max
  pool -> conv 16@3x3, ReLU, 2x2 max pool -> FC 400 -> FC 256 -> 5 Q-values, dropout 0.5 after
  each FC layer (`PaperCNN`). Dropout is a training-time noise: the online network is in eval
  mode everywhere but inside the loss's forward pass of Q_θ(s, a); acting, evaluation, the target
  network (always in eval mode) and Double DQN's argmax see no dropout.
- **γ = 0.95**, Table I's, not Table II's 0.99: Table I lists the Q-learning hyper-parameters,
  Table II the Adam optimiser's (whose update has no γ). At 50 frames/s and frame skip 3 it looks
  about 1 / (1 − γ) = 20 decisions (1.2 s) ahead.
- **learning rate** α_t = 5·10⁻⁴ · 0.8^(t / 200,000), t the gradient step: eq. 11 with Tables I and II's
  α0 = 5·10⁻⁴ and Table II's rate 0.8; eq. 11's own α0 = 0.001 is in no table, and §V-C's "reduced
  by 70 % every 200,000 steps" (a factor 0.3) is the odd one out. Adam with β = (0.9, 0.999), ε = 1e-8.
- **ε schedule**: ε_n = max(0.05, 1.0 · 0.995^n), Algorithm 1's ε ← max(ε·ε_decay, ε_min) applied n
  times. Algorithm 1 applies it at every time step (and eq. 5, ε = ε_min + (ε_max − ε_min) e^{−kt}
  with "k = 0.995", is a third formula). Per step, ε would reach 0.05 after ln 0.05 / ln 0.995 = 598
  steps, under two of the paper's ~4,000 episodes of 333 decisions: no exploration phase at all,
  against its own "early training stages focus on exploration". So n counts finished **episodes** by
  default, the warm-up's included (ε reaches 0.05 after 598 episodes, 15 % of 4,000);
  ``epsilon_decay_per="step"`` gives the literal rule, n counting gradient steps.
- batch 64, replay 150,000, target copy every 1,000 gradient steps, one gradient step per decision.
- frame skip 3 (rewards summed) and the early termination on a run of negative rewards are the
  env's: ``racelab/TileRace-v0`` with ``frame_skip=3, max_negative_steps=N`` (`racelab.envs.wrappers`).
- not done: weight decay (the paper gives no value), the bias of random actions towards the
  accelerator, and the "reward rescaling" R + 0.2 × frames (it changes the score the paper reports).

Where each piece lives:

- y = r + γ (1 − d) max_a' Q_θ⁻(s', a') ...... `td_target`
- Double DQN's y ............................. `double_dqn_target`
- ℓ, the Huber loss .......................... `huber_loss`
- ε_n and α_t ................................ `epsilon_at`, `decayed_lr`
- the replay of frames stored once ........... `frames.FrameReplayBuffer` (vector observations: `common.ReplayBuffer`)
- Q_θ ........................................ `frames.PaperCNN` (images; PPO and SAC share it), `MLPQNet`
                                               (vectors, e.g. CartPole-v1)
- one gradient step and θ⁻ ← θ ............... `DQN.update`
- the outer loop ............................. `train` (`racelab.agents.off_policy.train`: warm-up, logs, resume)

Spaces: a Discrete action space (start 0); a Box observation, either an image (uint8, (H, W) or
(k, H, W) frames stacked) for the CNN or anything else, flattened, for the MLP.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from racelab.agents import off_policy
from racelab.agents.common import ReplayBuffer, adam, fc_layers
from racelab.agents.frames import FrameReplayBuffer, PaperCNN, is_image, stack_shape
from racelab.agents.off_policy import OffPolicyAgent

LOSS_COLUMNS = ("env_step", "episode", "updates", "loss_q", "q_mean", "epsilon", "lr")


@dataclass
class DQNConfig:
    """All hyper-parameters; paper 003's values (Tables I-II, §V) unless the help says otherwise
    (the module docstring says how its contradictions were resolved)."""

    hidden: tuple[int, ...] = field(default=(400, 256), metadata={
        "help": "fully connected layers after the CNN (paper 003: 400, 256), or the MLP's hidden layers for a "
                "vector observation", "min": 1, "max": 4096})
    dropout: float = field(default=0.5, metadata={
        "help": "dropout probability after each fully connected layer (training only)", "min": 0.0, "max": 0.9})
    gamma: float = field(default=0.95, metadata={"help": "discount γ (Table I; Table II says 0.99)", "min": 0.0,
                                                 "max": 1.0})
    lr: float = field(default=5e-4, metadata={"help": "Adam learning rate α0", "min": 0.0})
    lr_decay: float = field(default=0.8, metadata={
        "help": "α_t = lr · lr_decay^(t / lr_decay_steps), t the gradient step (eq. 11); 1 = constant",
        "min": 0.0, "max": 1.0})
    lr_decay_steps: int = field(default=200_000, metadata={"help": "gradient steps per factor lr_decay", "min": 1,
                                                           "max": 10**9})
    batch_size: int = field(default=64, metadata={"help": "transitions per gradient step", "min": 1, "max": 65_536})
    buffer_size: int = field(default=150_000, metadata={"help": "replay buffer capacity (frames for images)",
                                                        "min": 1, "max": 10**8})
    learning_starts: int = field(default=1000, metadata={
        "help": "env steps of uniform random actions before the first update (not in paper 003)",
        "min": 0, "max": 10**9})
    update_every: int = field(default=1, metadata={"help": "env steps between rounds of updates", "min": 1,
                                                   "max": 10**9})
    gradient_steps: int = field(default=1, metadata={"help": "gradient steps per round", "min": 1, "max": 10_000})
    target_update_every: int = field(default=1000, metadata={
        "help": "gradient steps between copies θ⁻ ← θ of the online network into the target one; 1 = no target "
                "network", "min": 1, "max": 10**9})
    epsilon_start: float = field(default=1.0, metadata={"help": "ε before any decay", "min": 0.0, "max": 1.0})
    epsilon_end: float = field(default=0.05, metadata={"help": "ε's floor", "min": 0.0, "max": 1.0})
    epsilon_decay: float = field(default=0.995, metadata={"help": "ε_n = max(end, start · decay^n)", "min": 0.0,
                                                          "max": 1.0})
    epsilon_decay_per: str = field(default="episode", metadata={
        "help": "what n counts: finished episodes, or gradient steps (paper 003's Algorithm 1, literally)",
        "choices": ("episode", "step")})
    double_dqn: bool = field(default=False, metadata={"help": "Double DQN's target (not in paper 003)"})
    loss: str = field(default="huber", metadata={
        "help": "huber (Mnih et al. 2015) or mse (paper 003's eq. 3)", "choices": ("huber", "mse")})


# ----------------------------------------------------------------------------------------------
# The pieces, as functions
# ----------------------------------------------------------------------------------------------
def td_target(reward: torch.Tensor, terminated: torch.Tensor, next_q_target: torch.Tensor,
              gamma: float) -> torch.Tensor:
    """y = r + γ (1 − d) max_a' Q_θ⁻(s', a'); ``next_q_target`` is Q_θ⁻(s', ·), shape (B, |A|), and
    d = ``terminated`` (a truncated episode is not terminal: its y still bootstraps from s')."""
    return reward + gamma * (1 - terminated) * next_q_target.max(-1).values


def double_dqn_target(reward: torch.Tensor, terminated: torch.Tensor, next_q_online: torch.Tensor,
                      next_q_target: torch.Tensor, gamma: float) -> torch.Tensor:
    """y = r + γ (1 − d) Q_θ⁻(s', argmax_a' Q_θ(s', a')): the online network chooses a', the target
    network values it (van Hasselt, Guez and Silver 2016)."""
    best = next_q_online.argmax(-1, keepdim=True)
    return reward + gamma * (1 - terminated) * next_q_target.gather(-1, best).squeeze(-1)


def huber_loss(td_error: torch.Tensor, delta: float = 1.0) -> torch.Tensor:
    """Mean of ℓ(x) = x²/2 for |x| <= δ, δ (|x| − δ/2) beyond: quadratic near 0, linear in the tails,
    so one large TD error cannot dominate the gradient (Mnih et al. 2015 clip the error's gradient to [−1, 1])."""
    size = td_error.abs()
    return torch.where(size <= delta, 0.5 * td_error ** 2, delta * (size - 0.5 * delta)).mean()


def epsilon_at(n: int, start: float, end: float, decay: float) -> float:
    """ε_n = max(ε_end, ε_start · decay^n): ε ← max(ε · decay, ε_end) applied n times."""
    return max(end, start * decay ** n)


def decayed_lr(lr: float, decay: float, decay_steps: int, step: int) -> float:
    """α_t = α0 · decay^(t / decay_steps) (paper 003's eq. 11, smooth: no staircase)."""
    return lr * decay ** (step / decay_steps)


# ----------------------------------------------------------------------------------------------
# Q networks
# ----------------------------------------------------------------------------------------------
def q_head(n_in: int, hidden, n_actions: int, dropout: float) -> nn.Sequential:
    """`fc_layers` of ``hidden`` (with dropout), then a linear layer to the |A| Q-values."""
    return nn.Sequential(*fc_layers(n_in, hidden, dropout), nn.Linear(hidden[-1], n_actions))


class MLPQNet(nn.Module):
    """Q_θ(s, ·) of a flat vector observation: `q_head` on it."""

    def __init__(self, obs_dim: int, n_actions: int, hidden, dropout: float):
        super().__init__()
        self.head = q_head(obs_dim, hidden, n_actions, dropout)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(obs.float())


# ----------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------
class DQN(OffPolicyAgent):
    """DQN; see the module docstring. ``seed`` seeds the replay buffer's sampler."""

    kind = "dqn"
    CONFIG = DQNConfig
    LOSS_COLUMNS = LOSS_COLUMNS
    ACTION_SPACE = gym.spaces.Discrete
    MODULES = ("q", "q_target", "optimizer")
    NETWORKS = ("q", "q_target")
    TARGETS = {"q_target": "q"}
    SCALARS = ("n_updates", "n_episodes")

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, config: DQNConfig | None = None,
                 seed: int | None = None):
        super().__init__(observation_space, action_space, config or DQNConfig())
        if action_space.start != 0:
            raise ValueError(f"DQN needs a Discrete action space starting at 0, got {action_space}")
        c, self.n_actions, self.n_episodes = self.config, int(action_space.n), 0
        if is_image(observation_space):
            self.obs_shape = stack_shape(observation_space.shape)
            self.q = PaperCNN(self.obs_shape, self.n_actions, c.hidden, c.dropout)
            self.buffer = FrameReplayBuffer(observation_space.shape, c.buffer_size, seed=seed)
        else:
            self.obs_shape = (self.obs_dim,)
            self.q = MLPQNet(self.obs_dim, self.n_actions, c.hidden, c.dropout)
            self.buffer = ReplayBuffer(self.obs_dim, 1, c.buffer_size, seed=seed)
        self.q.eval()  # dropout only inside `q_loss`
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.optimizer = adam(self.q.parameters(), c.lr)

    # --- acting -------------------------------------------------------------------------------
    @property
    def epsilon(self) -> float:
        """ε now: n counts finished episodes or gradient steps (``epsilon_decay_per``)."""
        c = self.config
        n = self.n_episodes if c.epsilon_decay_per == "episode" else self.n_updates
        return epsilon_at(n, c.epsilon_start, c.epsilon_end, c.epsilon_decay)

    def greedy(self, obs) -> int:
        """argmax_a Q_θ(s, a) for one observation (dropout off)."""
        with torch.no_grad():
            return int(self.q(torch.as_tensor(np.asarray(obs)).reshape(1, *self.obs_shape)).argmax())

    def act(self, obs, deterministic: bool = True) -> int:
        """The greedy action; DQN's policy is greedy either way (ε-greedy exploration is `explore`'s)."""
        return self.greedy(obs)

    def explore(self, obs, rng: np.random.Generator) -> int:
        """ε-greedy: a uniform random action with probability ε, else the greedy one."""
        return self.random_action(rng) if rng.random() < self.epsilon else self.greedy(obs)

    def random_action(self, rng: np.random.Generator) -> int:
        return int(rng.integers(self.n_actions))

    def normalize_action(self, action) -> np.ndarray:
        """The action index as the replay buffer stores it."""
        return np.asarray(action, np.float32).reshape(1)

    def end_episode(self, episode: int, lap_time: float | None) -> int:
        self.n_episodes += 1
        return 0

    # --- one gradient step --------------------------------------------------------------------
    def q_loss(self, batch: dict) -> tuple[torch.Tensor, float]:
        """L(θ) = E_B[ℓ(Q_θ(s, a) − y)] with y of `td_target` (or `double_dqn_target`); returns
        (loss, mean Q_θ(s, a) on the batch). Only this forward pass of Q_θ runs with dropout."""
        c = self.config
        reward, terminated = batch["reward"], batch["terminated"]
        with torch.no_grad():
            next_q_target = self.q_target(batch["next_obs"])
            if c.double_dqn:
                y = double_dqn_target(reward, terminated, self.q(batch["next_obs"]), next_q_target, c.gamma)
            else:
                y = td_target(reward, terminated, next_q_target, c.gamma)
        if c.dropout:  # (a mode switch walks every module: none without dropout)
            self.q.train()
        q = self.q(batch["obs"]).gather(1, batch["action"].long().view(-1, 1)).squeeze(1)
        if c.dropout:
            self.q.eval()
        error = q - y
        loss = huber_loss(error) if c.loss == "huber" else error.pow(2).mean()
        return loss, q.detach().mean().item()

    def update(self, batch: dict, extra: dict | None = None) -> dict[str, float]:
        """One Adam step on `q_loss` at the decayed learning rate α_t; every ``target_update_every``-th
        step also θ⁻ ← θ. Returns loss_q, q_mean, epsilon and lr."""
        c = self.config
        lr = decayed_lr(c.lr, c.lr_decay, c.lr_decay_steps, self.n_updates)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        loss, q_mean = self.q_loss(batch)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        self.n_updates += 1
        if self.n_updates % c.target_update_every == 0:
            self.q_target.load_state_dict(self.q.state_dict())
        return {"loss_q": loss.item(), "q_mean": q_mean, "epsilon": self.epsilon, "lr": lr}

    # --- checkpoints --------------------------------------------------------------------------
    def scalars(self) -> dict:
        return {**super().scalars(), "n_episodes": self.n_episodes}

    def load_scalars(self, state: dict, path) -> None:
        super().load_scalars(state, path)
        n = state["n_episodes"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"checkpoint {path}: n_episodes must be a count, got {n!r}")
        self.n_episodes = n


def train(env: gym.Env, config: DQNConfig | None = None, total_steps: int = 10_000, seed: int = 0, log_csv=None,
          progress: bool = True, callback: Callable | None = None, threads: int | None = 1, resume_file=None,
          resume_every: int | None = None, resume_extra: dict | None = None):
    """Train a DQN agent on ``env`` for ``total_steps`` env steps: `racelab.agents.off_policy.train`
    (uniform random warm-up, updates, logs, resume checkpoints; see there) with this agent.
    Returns (agent, history)."""
    config = config or DQNConfig()
    return off_policy.train(lambda: DQN(env.observation_space, env.action_space, config, seed=seed), env,
                            total_steps, seed, log_csv=log_csv, progress=progress, callback=callback, threads=threads,
                            resume_file=resume_file, resume_every=resume_every, resume_extra=resume_extra,
                            label="dqn")
