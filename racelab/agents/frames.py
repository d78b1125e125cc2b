"""Image observations: stacked camera frames, their replay, and paper 003's CNN.

Shared by the agents that learn from pixels: DQN (its Q-network), PPO (the actor-critic's body on an
image Box) and SAC (the critics' encoder). An image observation is a uint8 Box of shape (H, W) or
(k, H, W), the last k frames stacked (`gymnasium.wrappers.FrameStackObservation`).

- `is_image`, `stack_shape` ........ which spaces are images, and their (k, H, W)
- `stack_frames` .................... an episode's frames as the stacked observations an agent sees
- `FrameReplayBuffer` ............... transitions of stacked frames, each frame stored once (uint8);
  a discrete action index (DQN) or a continuous action vector (SAC)
- `PaperCNN` ........................ paper 003 §V-A's network: conv 8@7x7/4, pool, conv 16@3x3, pool,
  FC 400, FC 256 (dropout), then an output layer, or none (an encoder for other heads)
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from racelab.agents.common import check_replay_bytes, fc_layers, load_replay_state, replay_state


# ----------------------------------------------------------------------------------------------
# Replay of image frames, each stored once
# ----------------------------------------------------------------------------------------------
def is_image(space: gym.Space) -> bool:
    """A uint8 Box of shape (H, W) or (k, H, W): camera frames, stacked or not."""
    return isinstance(space, gym.spaces.Box) and space.dtype == np.uint8 and len(space.shape) in (2, 3)


def stack_shape(shape) -> tuple[int, int, int]:
    """(k, H, W) of an image observation; a single frame (H, W) is k = 1."""
    return (1, *shape) if len(shape) == 2 else tuple(shape)


def stack_frames(frames: np.ndarray, k: int) -> np.ndarray:
    """The observations of an episode whose frames are ``frames`` (T+1, H, W), the reset's first:
    o_t = (f_{t−k+1}, ..., f_t), shape (T+1, k, H, W), oldest first, the first frame repeated where
    t − k + 1 < 0. That is what `gymnasium.wrappers.FrameStackObservation` (``padding_type="reset"``,
    its default) returns step by step, and what `FrameReplayBuffer` rebuilds from frames stored once."""
    frames = np.asarray(frames)
    index = np.clip(np.arange(len(frames))[:, None] + np.arange(1 - k, 1), 0, None)
    return frames[index]


class FrameReplayBuffer:
    """Replay of image observations o = the last k frames, (k, H, W) uint8, each frame stored once.

    One slot per env step holds one frame, the newest of o', with the step's a, r and d; o and o' of
    the transition in slot j are rebuilt from the slots before it (indices modulo the capacity):

        o = frames[j−k .. j−1],    o' = frames[j−k+1 .. j]

    An observation that does not continue the stored chain (an episode's first, found by comparing
    o with the chain's last k frames) first writes its own k frames into k slots that are not
    transitions. A truncated episode's last o' is its slot's frame, so bootstrapping from it is
    exact (SB3's ``optimize_memory_usage`` loses it). The oldest k slots of a full ring lost a
    frame of their o to the write head and are not sampled. 150,000 slots of 96x96 frames hold
    150,000 x 9,216 B = 1.38 GB (`nbytes`), against 4.1 GB for stacks of k = 3 stored once and
    8.3 GB for (o, o') pairs; an episode start costs k slots (1 % of a 333-step episode).

    Actions: ``act_dim=None`` stores a discrete action index (int64, DQN), an integer ``act_dim`` a
    continuous action vector of that length (float32, SAC: 8 x act_dim bytes a slot more, 2.4 MB at
    150,000 slots and two action dimensions).
    """

    ARRAYS = ("frames", "action", "reward", "terminated", "is_transition", "episode")

    def __init__(self, obs_shape, capacity: int, seed: int | None = None, act_dim: int | None = None):
        self.obs_shape = tuple(obs_shape)
        self.k, height, width = stack_shape(self.obs_shape)
        if capacity <= self.k:
            raise ValueError(f"a frame buffer of {self.k}-frame observations needs a capacity above {self.k}, "
                             f"got {capacity}")
        check_replay_bytes("frame replay", capacity, height * width + 8 * (act_dim or 1) + 18)
        self.frames = np.zeros((capacity, height, width), np.uint8)
        self.discrete = act_dim is None
        self.action = np.zeros(capacity, np.int64) if self.discrete else np.zeros((capacity, act_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.is_transition = np.zeros(capacity, bool)  # False: a frame of a chain's first observation
        self.episode = np.full(capacity, -1, np.int64)
        self.capacity, self.n_slots, self._next = capacity, 0, 0
        self.rng = np.random.default_rng(seed)

    @property
    def nbytes(self) -> int:
        """Bytes of all the buffer's arrays."""
        return sum(getattr(self, k).nbytes for k in self.ARRAYS)

    @property
    def n_main(self) -> int:
        """Transitions stored (the training loop's name for the ring's fill)."""
        return int(self.is_transition[:self.n_slots].sum())

    def _write(self, frame, transition: bool, action=0, reward=0.0, terminated=0.0, episode=-1) -> None:
        j = self._next
        self.frames[j], self.is_transition[j] = frame, transition
        self.action[j], self.reward[j], self.terminated[j], self.episode[j] = action, reward, terminated, episode
        self._next = (j + 1) % self.capacity
        self.n_slots = min(self.n_slots + 1, self.capacity)

    def _last_frames(self) -> np.ndarray:
        return self.frames[(self._next - self.k + np.arange(self.k)) % self.capacity]

    def add(self, obs, action, reward, next_obs, terminated, episode: int = -1) -> None:
        """Store the transition (o, a, r, o', d); ``action`` is the action index (any shape of one element),
        or for a continuous buffer the action vector (any shape of ``act_dim`` elements)."""
        o, o_next = (np.asarray(x, np.uint8).reshape(self.k, *self.frames.shape[1:]) for x in (obs, next_obs))
        if not np.array_equal(o_next[:-1], o[1:]):
            raise ValueError(f"o' does not continue o: the observations are not a stack of the last {self.k} frames "
                             "(gymnasium.wrappers.FrameStackObservation), which this buffer rebuilds them as")
        if self.n_slots < self.k or not np.array_equal(self._last_frames(), o):
            for frame in o:
                self._write(frame, transition=False)
        action = int(np.ravel(action)[0]) if self.discrete else np.ravel(action)
        self._write(o_next[-1], True, action, reward, terminated, episode)

    def _sampleable(self, slots: np.ndarray) -> np.ndarray:
        age = (self._next - 1 - slots) % self.capacity  # writes since the slot's
        return self.is_transition[slots] & (age < self.capacity - self.k)

    def sample(self, batch_size: int, source: str = "main") -> dict[str, torch.Tensor]:
        """A uniform batch (with replacement) of stored transitions: obs and next_obs (B, k, H, W) uint8,
        action (B,) int64 (or (B, act_dim) float32), reward and terminated (B,) float32."""
        if source != "main" or self.n_slots == 0:
            raise ValueError(f"a frame buffer samples its stored transitions ('main'; it holds {self.n_slots} slots), "
                             f"not {source!r}")
        slots = self.rng.integers(0, self.n_slots, batch_size)
        while not (ok := self._sampleable(slots)).all():  # redraw the frames that are no transition
            slots[~ok] = self.rng.integers(0, self.n_slots, int((~ok).sum()))
        window = (slots[:, None] + np.arange(-self.k, 1)) % self.capacity  # slots j-k .. j
        return {"obs": torch.from_numpy(self.frames[window[:, :-1]]), "action": torch.from_numpy(self.action[slots]),
                "reward": torch.from_numpy(self.reward[slots]), "next_obs": torch.from_numpy(self.frames[window[:, 1:]]),
                "terminated": torch.from_numpy(self.terminated[slots])}

    def state_dict(self) -> dict:
        """The filled slots, counters and sampler state (`racelab.agents.common.replay_state`)."""
        return replay_state(self, self.ARRAYS, self.n_slots, n_slots=self.n_slots, next=self._next)

    def load_state_dict(self, state: dict) -> None:
        """Restore `state_dict` into a buffer of the same capacity, frame shape and action kind."""
        load_replay_state(self, self.ARRAYS, state)
        self.n_slots, self._next = state["n_slots"], state["next"]


# ----------------------------------------------------------------------------------------------
# Paper 003's network
# ----------------------------------------------------------------------------------------------
class PaperCNN(nn.Module):
    """Paper 003 §V-A on k stacked frames (B, k, H, W) uint8, scaled to [0, 1] (any batch shape of
    k·H·W entries is read as such frames): conv 8@7x7 stride 4, ReLU, max pool 2 -> conv 16@3x3, ReLU,
    max pool 2 (``features``; 96x96: 16 x 4 x 4 = 256) -> ``head``, `fc_layers` of ``hidden`` (paper
    003: 400, 256) with ``dropout``, then a linear layer to ``n_out`` outputs (DQN's |A| Q-values); with
    ``n_out=None`` the head ends at the last hidden layer, an encoder of ``features_dim`` = hidden[-1]
    features for other heads (PPO's actor and critic, SAC's)."""

    def __init__(self, obs_shape, n_out: int | None, hidden, dropout: float = 0.0):
        super().__init__()
        self.obs_shape = stack_shape(obs_shape)
        self.features = nn.Sequential(nn.Conv2d(self.obs_shape[0], 8, 7, stride=4), nn.ReLU(), nn.MaxPool2d(2),
                                      nn.Conv2d(8, 16, 3), nn.ReLU(), nn.MaxPool2d(2), nn.Flatten())
        with torch.no_grad():
            n_features = self.features(torch.zeros(1, *self.obs_shape)).shape[1]
        output = [] if n_out is None else [nn.Linear(hidden[-1], n_out)]
        self.head = nn.Sequential(*fc_layers(n_features, hidden, dropout), *output)
        self.features_dim = hidden[-1] if n_out is None else n_out

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        frames = obs.reshape(-1, *self.obs_shape).to(torch.float32, copy=True).mul_(1 / 255)
        return self.head(self.features(frames))
