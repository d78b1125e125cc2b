"""Small pieces shared by the agents: replay buffer, MLP and Q network builders, frozen parameters,
Polyak averaging, evaluation, seeding, checkpoints (their config and space fields checked), the
training logs (log.csv, losses.csv), and a collector that turns any Gymnasium policy into a demonstration set.

Demonstration set (the format every agent here accepts): a dict of numpy arrays, one row per
transition ``(o, a, r, o', d)``::

    obs         (N, *obs_shape) float   observation o
    action      (N, act_dim)    float   action a, in the env's own units (as passed to env.step)
    reward      (N,)            float   reward r
    next_obs    (N, *obs_shape) float   next observation o'
    terminated  (N,)            bool    d: o' is terminal (no bootstrapping from it)
    truncated   (N,)            bool    the episode was cut by a time limit after this step
    episode_id  (N,)            int     episode index, 0 .. E-1
    episode_lap_time (E,)       float   optional: the episode's lap time in seconds, indexed by
                                        episode id; NaN where no lap was completed
"""
from __future__ import annotations

import csv
import errno
import hashlib
import io
import json
import math
import pickle
import signal
import threading
from contextlib import contextmanager
from dataclasses import fields
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
import torch.utils.tensorboard  # noqa: F401  (TrainingLogs' writer: loaded with the agents, a run's start-up, not at its first row)
from torch import nn

from racelab.atomic import append_line, atomic_write, truncate, write_text
from racelab.events import EVENTS_DIR, Events
from racelab.rollout import TRANSITION_KEYS, record_transitions, rollout

DEMO_KEYS = (*TRANSITION_KEYS, "episode_id")
BATCH_KEYS = ("obs", "action", "reward", "next_obs", "terminated")  # what `ReplayBuffer.sample` returns

# Transition labels stored in ReplayBuffer.label.
AGENT, DEMO, PROMOTED = 0, 1, 2


# ----------------------------------------------------------------------------------------------
# Replay buffer
# ----------------------------------------------------------------------------------------------
# np.zeros reserves a replay's address space and the pages fill as the replay does, so the bound is what no machine
# of this kit holds, not what one training touches: chapter 06's rawbeams ablation reserves 16.1 GiB (1,000,000
# slots of two stacked 1,080-beam scans) and fills about 1 GiB in its 60,000 steps; buffer_size 1e8 of a 60-entry
# observation would be 47 GiB.
MAX_REPLAY_BYTES = 32 * 2**30


def check_replay_bytes(kind: str, capacity: int, bytes_per_slot: int) -> None:
    """ValueError, before anything is allocated, for a replay larger than `MAX_REPLAY_BYTES`."""
    size = capacity * bytes_per_slot
    if size > MAX_REPLAY_BYTES:
        raise ValueError(f"a {kind} of {capacity:,} slots needs {size / 2**30:.1f} GiB, more than "
                         f"{MAX_REPLAY_BYTES / 2**30:.0f} GiB: give a smaller buffer_size")


MAX_LAYER_WEIGHTS = 50_000_000  # 200 MB of float32 in one layer: a network beyond is no checkpoint of this kit's


def check_network_size(path, observation_space: gym.Space, config) -> None:
    """ValueError naming ``path``, before any network is built, when the first fully connected layer (the
    observation's vector entries, images aside, times the widest hidden layer) would exceed
    `MAX_LAYER_WEIGHTS`."""
    spaces = observation_space.spaces.values() if isinstance(observation_space, gym.spaces.Dict) else [observation_space]
    entries = sum(int(np.prod(s.shape)) for s in spaces if not (s.dtype == np.uint8 and len(s.shape) == 3))
    width = max(getattr(config, "hidden", None) or (0,))
    if entries * width > MAX_LAYER_WEIGHTS:
        raise ValueError(f"checkpoint {path}: a first layer of {entries:,} inputs x {width:,} units is "
                         f"{entries * width:,} weights, more than {MAX_LAYER_WEIGHTS:,}: not a checkpoint this kit writes")


def build_checked(path, build: Callable, state_dicts: dict):
    """``build()`` (an agent from a checkpoint's config and spaces) once its networks' shapes are known to
    be those of the file's tensors: a first build on torch's "meta" device allocates no weights, and every
    tensor of ``state_dicts`` must have the shape it gives; only then is the agent built for real. So a
    small file cannot make `load` allocate networks its own tensors do not fill. ValueError names the file
    and the tensor."""
    try:
        with torch.device("meta"):
            probe = build()
    except (NotImplementedError, RuntimeError, TypeError):  # a construction step meta tensors cannot take
        probe = None
    if probe is not None:
        for name, saved in state_dicts.items():
            module = getattr(probe, name, None)
            if not isinstance(module, nn.Module) or not isinstance(saved, dict):
                continue
            for key, wanted in module.state_dict().items():
                tensor = saved.get(key)
                if torch.is_tensor(tensor) and tuple(tensor.shape) != tuple(wanted.shape):
                    raise ValueError(f"checkpoint {path}: {name}.{key} has shape {tuple(tensor.shape)}, but its config "
                                     f"and spaces make it {tuple(wanted.shape)}: the file is damaged or not racelab's")
    return build()


class ReplayBuffer:
    """Preallocated numpy store of transitions ``(o, a, r, o', d)`` with an episode id and a label.

    Two partitions share the arrays:
    - the *demonstration partition*, slots ``[0, demo_capacity)``: written once by
      `add_demonstrations(..., fixed=True)` and never overwritten;
    - the *main partition*, the ``capacity`` slots after it: a ring filled by `add` (and by
      `add_demonstrations(..., fixed=False)`) that overwrites its oldest transition when full.

    Labels: ``AGENT`` (the agent's own experience), ``DEMO`` (a demonstration), ``PROMOTED``
    (agent experience relabelled as a positive, see `label_episode`). The *positive* set is the
    demonstration partition plus every main slot whose label is not ``AGENT``.
    """

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, demo_capacity: int = 0, seed: int | None = None):
        if capacity < 1 or demo_capacity < 0:
            raise ValueError(f"capacity must be >= 1 and demo_capacity >= 0, got {capacity}, {demo_capacity}")
        n = demo_capacity + capacity
        check_replay_bytes("replay buffer", n, 4 * (2 * obs_dim + act_dim + 2) + 9)
        self.obs = np.zeros((n, obs_dim), np.float32)
        self.action = np.zeros((n, act_dim), np.float32)
        self.reward = np.zeros(n, np.float32)
        self.next_obs = np.zeros((n, obs_dim), np.float32)
        self.terminated = np.zeros(n, np.float32)
        self.episode = np.full(n, -1, np.int64)
        self.label = np.zeros(n, np.int8)
        self.capacity, self.demo_capacity = capacity, demo_capacity
        self.n_demo = 0  # filled slots of the demonstration partition
        self.n_main = 0  # filled slots of the main partition
        self._next = 0  # next main slot to write, relative to demo_capacity
        self._positives: np.ndarray | None = None  # cached `positive_slots()`
        self.rng = np.random.default_rng(seed)

    def add(self, obs, action, reward, next_obs, terminated, episode: int = -1, label: int = AGENT) -> int:
        """Store one transition in the main partition; returns its slot index."""
        i = self.demo_capacity + self._next
        if self.label[i] != AGENT or label != AGENT:
            self._positives = None
        self.obs[i] = np.ravel(obs)
        self.action[i] = np.ravel(action)
        self.reward[i] = reward
        self.next_obs[i] = np.ravel(next_obs)
        self.terminated[i] = terminated
        self.episode[i] = episode
        self.label[i] = label
        self._next = (self._next + 1) % self.capacity
        self.n_main = min(self.n_main + 1, self.capacity)
        return i

    def add_demonstrations(self, demos: dict, fixed: bool, normalize_action: Callable = lambda a: a) -> None:
        """Store a demonstration set (module docstring format) with label ``DEMO``.

        ``fixed=True`` writes it to the demonstration partition (it must fit); ``fixed=False``
        adds it to the main ring like ordinary experience, to be overwritten when the ring is full.
        ``normalize_action`` maps the env's action units to the agent's.
        """
        action = normalize_action(np.asarray(demos["action"], np.float32).reshape(len(demos["action"]), -1))
        n = len(action)
        if fixed:
            if n > self.demo_capacity - self.n_demo:
                raise ValueError(f"{n} demonstrations do not fit the demonstration partition "
                                 f"({self.demo_capacity - self.n_demo} free slots)")
            rows = np.arange(self.n_demo, self.n_demo + n)
            self.n_demo += n
            self._positives = None
        else:
            keep = min(n, self.capacity)  # a ring smaller than the set keeps its last `capacity` rows
            rows = self.demo_capacity + (self._next + np.arange(keep)) % self.capacity
            action, demos = action[n - keep:], {k: np.asarray(demos[k])[n - keep:] for k in DEMO_KEYS}
            self._next = (self._next + keep) % self.capacity
            self.n_main = min(self.n_main + keep, self.capacity)
            self._positives = None
        m = len(rows)
        self.obs[rows] = np.asarray(demos["obs"], np.float32).reshape(m, -1)
        self.action[rows] = action
        self.reward[rows] = np.asarray(demos["reward"], np.float32)
        self.next_obs[rows] = np.asarray(demos["next_obs"], np.float32).reshape(m, -1)
        self.terminated[rows] = np.asarray(demos["terminated"], np.float32)
        self.episode[rows] = np.asarray(demos["episode_id"], np.int64)
        self.label[rows] = DEMO

    def label_episode(self, episode: int, label: int = PROMOTED) -> int:
        """Relabel the main partition's agent transitions of ``episode``; returns how many."""
        main = slice(self.demo_capacity, self.demo_capacity + self.n_main)
        hit = (self.episode[main] == episode) & (self.label[main] == AGENT)
        self.label[main][hit] = label
        self._positives = None
        return int(hit.sum())

    def positive_slots(self) -> np.ndarray:
        """Slot indices of the positive set: the demonstration partition plus every main slot
        whose label is not ``AGENT`` (cached until a label changes)."""
        if self._positives is None:
            main = self.label[self.demo_capacity:self.demo_capacity + self.n_main]
            self._positives = np.concatenate([np.arange(self.n_demo),
                                              self.demo_capacity + np.flatnonzero(main != AGENT)])
        return self._positives

    @property
    def n_positive(self) -> int:
        return len(self.positive_slots())

    def sample(self, batch_size: int, source: str = "main") -> dict[str, torch.Tensor]:
        """A uniform batch (with replacement) from ``source``: "main", "demo" or "positive"."""
        if source == "main":
            n, offset = self.n_main, self.demo_capacity
        elif source == "demo":
            n, offset = self.n_demo, 0
        elif source == "positive":
            n = self.n_positive
        else:
            raise ValueError(f"unknown source {source!r}: use 'main', 'demo' or 'positive'")
        if n == 0:
            raise ValueError(f"cannot sample from the empty {source!r} part of the replay buffer")
        pick = self.rng.integers(0, n, batch_size)
        rows = self.positive_slots()[pick] if source == "positive" else offset + pick
        return {k: torch.from_numpy(getattr(self, k)[rows]) for k in BATCH_KEYS}

    ARRAYS = ("obs", "action", "reward", "next_obs", "terminated", "episode", "label")

    def state_dict(self) -> dict:
        """The filled slots, counters and sampler state (`replay_state`)."""
        return replay_state(self, self.ARRAYS, self.demo_capacity + self.n_main, n_demo=self.n_demo,
                            n_main=self.n_main, next=self._next)

    def load_state_dict(self, state: dict) -> None:
        """Restore `state_dict` into a buffer of the same capacities and dimensions."""
        load_replay_state(self, self.ARRAYS, state)
        self.n_demo, self.n_main, self._next = state["n_demo"], state["n_main"], state["next"]
        self._positives = None


def replay_state(replay, arrays, used: int, **counters) -> dict:
    """A replay's state as tensors and plain values (what ``torch.load(weights_only=True)`` reads back):
    the first ``used`` rows of each of its numpy ``arrays`` (views, not copies: a 150k-frame replay
    is 1.4 GB; ``torch.save`` writes only the rows in view), its sampler's state and ``counters``."""
    return {"arrays": {k: torch.from_numpy(getattr(replay, k)[:used]) for k in arrays},
            "rng": replay.rng.bit_generator.state, **counters}


def load_replay_state(replay, arrays, state: dict) -> None:
    """Write `replay_state`'s rows and sampler state back into a replay of the same capacity and shapes
    (its counters are the caller's to restore)."""
    for k in arrays:
        values = state["arrays"][k].numpy()
        getattr(replay, k)[:len(values)] = values
    replay.rng.bit_generator.state = state["rng"]


# ----------------------------------------------------------------------------------------------
# Networks, seeding, evaluation
# ----------------------------------------------------------------------------------------------
def mlp(sizes, activation=nn.ReLU, output_activation=nn.Identity) -> nn.Sequential:
    """Linear layers ``sizes[0] -> sizes[1] -> ... -> sizes[-1]``, ``activation`` between them."""
    layers = []
    for j in range(len(sizes) - 1):
        layers += [nn.Linear(sizes[j], sizes[j + 1]), activation() if j < len(sizes) - 2 else output_activation()]
    return nn.Sequential(*layers)


def fc_layers(n_in: int, hidden, dropout: float = 0.0) -> list[nn.Module]:
    """Linear -> ReLU -> Dropout (none at 0) for each of ``hidden``'s sizes (paper 003's FC layers)."""
    layers = []
    for size in hidden:
        layers += [nn.Linear(n_in, size), nn.ReLU(), *([nn.Dropout(dropout)] if dropout else [])]
        n_in = size
    return layers


class QNet(nn.Module):
    """Q_φ(o, a): an MLP on the observation and action joined."""

    def __init__(self, obs_dim: int, act_dim: int, hidden):
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden, 1])

    def forward(self, obs, action):
        return self.net(torch.cat([obs, action], -1)).squeeze(-1)


@contextmanager
def frozen(*modules):
    """No gradients into ``modules``' parameters inside the block (None entries are skipped): an actor
    step differentiates through the critics (and a discriminator) without writing their ``.grad``."""
    params = [p for m in modules if m is not None for p in m.parameters()]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def adam(parameters, lr: float) -> torch.optim.Adam:
    """Adam with its fused CPU kernel: the same update rule, about 4x faster a step than the default
    per-tensor loop on the small networks here (last-bit differences only)."""
    return torch.optim.Adam(parameters, lr=lr, fused=True)


def polyak_update(net: nn.Module, target: nn.Module, polyak: float) -> None:
    """φ̄ ← ρ·φ̄ + (1 − ρ)·φ for every parameter (ρ = ``polyak``): the slowly moving target network."""
    with torch.no_grad():
        for p, p_target in zip(net.parameters(), target.parameters()):
            p_target.lerp_(p, 1 - polyak)


def exploration_action(action: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """a = clip(π_φ(s) + ε, −1, 1), ε ~ N(0, σ²) per action dimension (σ = 0: no exploration)."""
    if sigma == 0:
        return action
    return np.clip(action + rng.normal(0.0, sigma, action.shape), -1.0, 1.0).astype(np.float32)


def flat_dim(space: gym.Space) -> int:
    """Length of a Box space's flattened vector."""
    return int(math.prod(space.shape))


def seed_everything(seed: int) -> np.random.Generator:
    """Seed torch's global generator and return a numpy Generator for everything else."""
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def evaluate(policy: Callable, env: gym.Env, episodes: int = 10, seed: int = 0) -> list[float]:
    """Undiscounted return of each of ``episodes`` episodes of ``policy(obs) -> action``.

    Episode ``i`` starts from ``env.reset(seed=seed + i)``, so results do not depend on how many
    episodes were run before.
    """
    return [rollout(env, lambda obs, info: policy(obs), seed=seed + i).total_reward for i in range(episodes)]


def first_lap_time(info: dict) -> float | None:
    """The first completed lap time in ``info["lap_times"]`` (racelab envs), else None."""
    laps = info.get("lap_times")
    return float(laps[0]) if laps else None


def episode_row(step: int, episode: int, ep_return: float, ep_length: int, info: dict, wall_s: float) -> dict:
    """A finished episode's log.csv row (`CSV_COLUMNS`) from its last step's ``info``; the lap columns
    are empty when the env does not report ``lap_times``."""
    lap_time = first_lap_time(info)
    reports_laps = "lap_times" in info
    return {"env_step": step, "episode": episode, "return": ep_return, "length": ep_length,
            "lap_completed": int(lap_time is not None) if reports_laps else "",
            "lap_time_s": lap_time if lap_time is not None else "", "wall_s": round(wall_s, 3)}


def collect_demonstrations(policy: Callable, env: gym.Env, episodes: int, seed: int = 0) -> dict:
    """Run ``policy(obs) -> action`` for ``episodes`` episodes into a demonstration set; episode
    ``e`` starts from ``env.reset(seed=seed + e)``."""
    return record_transitions(env, lambda obs, info: np.asarray(policy(obs), np.float32), episodes, seed)


def check_demonstrations(demos: dict) -> int:
    """Raise ValueError unless ``demos`` follows the module's format; returns the row count."""
    missing = [k for k in DEMO_KEYS if k not in demos]
    if missing:
        raise ValueError(f"demonstrations lack the key(s) {missing}; expected {list(DEMO_KEYS)}")
    n = len(demos["obs"])
    bad = [k for k in DEMO_KEYS if len(demos[k]) != n]
    if bad or n == 0:
        raise ValueError(f"demonstration arrays must be non-empty and all of length {n}; {bad} differ")
    return n


# ----------------------------------------------------------------------------------------------
# Checkpoints
# ----------------------------------------------------------------------------------------------
FORMAT = "racelab-checkpoint"


FP16_MAX = 65504.0


def save_checkpoint(path, kind: str, config: dict, state_dicts: dict, metadata: dict | None = None,
                    evaluation_only: bool = False, half: bool = False, **extra) -> Path:
    """``torch.save`` a dict {format, kind, config, state_dicts, metadata, evaluation_only, half, **extra}
    to ``path``.

    ``metadata`` must be JSON-like (str, numbers, bools, None, lists, dicts); it is checked here,
    so a checkpoint never fails to load because of it. ``evaluation_only`` leaves out the optimisers'
    states (half or more of the file; evaluating never reads them, resuming reads ``resume.pt``);
    ``half`` also stores the networks' weights as float16 (loading casts them back: for shipping large
    networks; a policy's actions can differ, so evaluate the half-precision file itself). The write
    goes through a temporary file, so an interrupted save leaves any previous checkpoint intact.
    """
    path = Path(path)
    metadata = json.loads(json.dumps(metadata or {}, allow_nan=True))
    if evaluation_only or half:
        state_dicts = {name: sd for name, sd in state_dicts.items() if not is_optimizer_state(sd)}
    if half:
        state_dicts = {name: half_precision(sd, f"{path}: {name}") for name, sd in state_dicts.items()}
    content = {"format": FORMAT, "kind": kind, "config": config, "state_dicts": state_dicts, "metadata": metadata,
               "evaluation_only": evaluation_only or half, "half": half, **extra}
    try:
        with atomic_write(path, "wb") as fh:
            torch.save({**content, "checksum": content_digest(content)}, fh)
    except (OSError, RuntimeError) as err:
        if not _disk_full(err):
            raise
        raise OSError(errno.ENOSPC, f"no space left on the device writing {path} (the previous file, if any, is "
                      "intact): free some space and run again") from None
    return path


def content_digest(value) -> str:
    """sha256 of a checkpoint's content: every tensor's dtype, shape and bytes and every plain value, in
    a fixed order (dict keys sorted). `save_checkpoint` records it as ``checksum``; `load_checkpoint`
    recomputes it, so a flipped byte anywhere in the weights is refused (torch's zip reader does not
    check its records' CRCs)."""
    digest = hashlib.sha256()

    def feed(item):
        if torch.is_tensor(item):
            flat = item.detach().cpu().contiguous().reshape(-1)
            digest.update(f"tensor {item.dtype} {tuple(item.shape)};".encode())
            digest.update(flat.view(torch.uint8).numpy().tobytes() if flat.numel() else b"")
        elif isinstance(item, dict):
            digest.update(f"dict {len(item)};".encode())
            for key in sorted(item, key=repr):
                feed(key)
                feed(item[key])
        elif isinstance(item, (list, tuple)):
            digest.update(f"{type(item).__name__} {len(item)};".encode())
            for element in item:
                feed(element)
        else:
            digest.update(f"{type(item).__name__} {item!r};".encode())
    feed(value)
    return digest.hexdigest()


def _disk_full(err: BaseException) -> bool:
    """Whether a write failed for want of space: an ENOSPC, or torch's zip writer's own words for it
    ("file write failed"), which name no file."""
    return ((isinstance(err, OSError) and err.errno == errno.ENOSPC) or "No space left" in str(err)
            or "file write failed" in str(err))


def is_optimizer_state(state) -> bool:
    """Whether a state dict is a ``torch.optim.Optimizer``'s (its two entries, 'state' and 'param_groups')."""
    return isinstance(state, dict) and set(state) == {"state", "param_groups"}


def half_precision(state_dict: dict, what: str) -> dict:
    """A module's state dict with its floating-point tensors as float16; ValueError naming ``what`` for a
    weight beyond float16's range (it would load as infinite)."""
    too_big = [key for key, tensor in state_dict.items()
               if tensor.is_floating_point() and tensor.numel() and tensor.abs().max().item() > FP16_MAX]
    if too_big:
        raise ValueError(f"{what}.{too_big[0]} holds values beyond float16's range ({FP16_MAX:g}); save it without half")
    return {key: tensor.half() if tensor.is_floating_point() else tensor for key, tensor in state_dict.items()}


MAX_WEIGHT = 1e6  # every shipped network's weights are below 11 in size; beyond 1e6 the run that wrote them diverged


def check_weights(path, name: str, saved: dict, loaded: dict) -> None:
    """A module's weights as its checkpoint stores them (``saved``) and as loaded into it (``loaded``):
    floating point where the module's are (loading would cast int64 silently), finite, and within
    ±`MAX_WEIGHT`; ValueError naming the file and the tensor."""
    for key, tensor in loaded.items():
        if not tensor.is_floating_point():
            continue
        stored = saved.get(key)
        if torch.is_tensor(stored) and not stored.is_floating_point():
            raise ValueError(f"checkpoint {path}: {name}.{key} is stored as {stored.dtype}, not floating point: "
                             "the file is damaged or not racelab's")
        if not torch.isfinite(tensor).all():
            raise ValueError(f"checkpoint {path}: {name}.{key} holds NaN or infinite weights (the run that wrote it "
                             "diverged); use an earlier checkpoint")
        if tensor.numel() and tensor.abs().max().item() > MAX_WEIGHT:
            raise ValueError(f"checkpoint {path}: {name}.{key} holds weights of size {tensor.abs().max().item():.3g}, "
                             f"beyond {MAX_WEIGHT:g} (the run that wrote it diverged, or the file is damaged)")


def read_tagged(path, tag: str, what: str) -> dict:
    """`torch.load` (tensors and plain data only, never code) of a dict whose 'format' entry is
    ``tag``; ValueError naming the file for a damaged file or another format."""
    with open(path, "rb") as fh:
        if fh.read(4) != b"PK\x03\x04":  # torch.save writes a zip archive
            raise ValueError(f"{what} {path} cannot be read: it is not a file torch.save wrote (no zip archive "
                             "header: a text file, or another format?)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:  # torch's own message advises weights_only=False: never, for a stranger's file
        raise ValueError(f"{what} {path} holds Python objects beyond tensors and plain data, which racelab never "
                         "writes: refused, and nothing in it was run") from None
    except Exception as err:  # torch raises several types for a damaged file
        raise ValueError(f"{what} {path} cannot be read (truncated or corrupt?): {type(err).__name__}: "
                         f"{str(err).splitlines()[0] if str(err) else ''}") from None
    if not isinstance(data, dict) or data.get("format") != tag:
        raise ValueError(f"{path} is not a racelab {what} (no 'format': {tag!r} entry)")
    return data


def load_checkpoint(path, kind: str | None, keys=(), state_dicts=(), data: dict | None = None) -> dict:
    """Load a checkpoint written by `save_checkpoint` and check it before anyone uses it (``data``:
    what an earlier call returned for ``path``, checked again without reading the file twice).

    Raises FileNotFoundError for a missing file, and ValueError naming the file for an unreadable
    (truncated, corrupt) file, one whose content no longer matches its recorded checksum, a file that
    is not a racelab checkpoint, a checkpoint of another
    ``kind`` (None: any kind), or one that lacks a top-level key in ``keys`` or a state dict named in ``state_dicts``.
    """
    path = Path(path)
    if data is None and not path.is_file():
        if path.exists():
            raise ValueError(f"checkpoint {path} is not a file ({'a directory' if path.is_dir() else 'a device or pipe'}): "
                             "give the path of a .pt file")
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    ckpt = read_tagged(path, FORMAT, "checkpoint") if data is None else data
    if "checksum" in ckpt:  # files written before 2026-12-24 have none
        content = {k: v for k, v in ckpt.items() if k != "checksum"}
        if content_digest(content) != ckpt["checksum"]:
            raise ValueError(f"checkpoint {path} does not match the checksum it was saved with: the file was changed "
                             "or damaged after racelab wrote it (a flipped byte?)")
    if kind is not None and ckpt.get("kind") != kind:
        raise ValueError(f"{path} holds a {ckpt.get('kind')!r} checkpoint, expected {kind!r}")
    for key in ("config", "state_dicts", "metadata", *keys):
        if key not in ckpt:
            raise ValueError(f"checkpoint {path} is missing the key {key!r}")
    for name in state_dicts:
        if name not in ckpt["state_dicts"]:
            raise ValueError(f"checkpoint {path} is missing the key 'state_dicts.{name}'")
    return ckpt


CSV_COLUMNS = ("env_step", "episode", "return", "length", "lap_completed", "lap_time_s", "wall_s")
MAX_LAYERS = 8
MAX_SPACE_SIZE = 10**6  # entries of an observation or action vector


# ----------------------------------------------------------------------------------------------
# Checkpoint fields, checked
# ----------------------------------------------------------------------------------------------
def _config_value_ok(f, value) -> bool:
    """`value` has the type of config field `f` and lies within its metadata "min"/"max" (or among
    its "choices"), the bounds the `train` options use too: a stranger's checkpoint cannot ask for
    a layer 10^9 wide."""
    default, low, high = f.default, f.metadata.get("min", -math.inf), f.metadata.get("max", math.inf)
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, str):
        return value in f.metadata.get("choices", (default,))
    if isinstance(default, tuple):
        return (isinstance(value, (tuple, list)) and 1 <= len(value) <= MAX_LAYERS
                and all(isinstance(v, int) and not isinstance(v, bool) and low <= v <= high for v in value))
    if value is None:
        return default is None
    if isinstance(default, int):
        return number and int(value) == value and low <= value <= high
    return number and math.isfinite(value) and low <= value <= high


def config_from_checkpoint(path, values, config_class):
    """A ``config_class`` (a dataclass of hyper-parameters) from a checkpoint's config dict, every
    field's type and bounds checked."""
    known = {f.name: f for f in fields(config_class)}
    if not isinstance(values, dict) or not set(values) <= set(known):
        raise ValueError(f"checkpoint {path} has unknown config keys "
                         f"{sorted(set(values) - set(known)) if isinstance(values, dict) else values!r}")
    for name, value in values.items():
        f = known[name]
        if not _config_value_ok(f, value):
            bounds = f" within [{f.metadata.get('min', '-inf')}, {f.metadata.get('max', 'inf')}]"
            raise ValueError(f"checkpoint {path}: config {name} = {value!r} is not a valid "
                             f"{type(f.default).__name__}{bounds if 'min' in f.metadata else ''}")
    return config_class(**{k: tuple(int(x) for x in v) if isinstance(known[k].default, tuple) else v
                           for k, v in values.items()})


def box_from_checkpoint(path, name: str, spec) -> gym.spaces.Box:
    """The Box space a checkpoint records as {low, high, dtype}, checked: float or uint8 dtype, equal shapes,
    at most `MAX_SPACE_SIZE` entries, no NaN, low <= high."""
    try:
        low, high = np.asarray(spec["low"], np.float64), np.asarray(spec["high"], np.float64)
        dtype = {"float32": np.float32, "float64": np.float64, "uint8": np.uint8}[spec["dtype"]]
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"checkpoint {path}: its {name} space is not a Box of float32, float64 or uint8 "
                         f"{{low, high, dtype}} ({type(err).__name__}: {err})") from err
    if low.shape != high.shape or low.ndim == 0 or low.size > MAX_SPACE_SIZE or np.isnan(low).any() \
            or np.isnan(high).any() or (low > high).any() or (dtype is np.uint8 and (low.min() < 0 or high.max() > 255)):
        raise ValueError(f"checkpoint {path}: its {name} space (low shape {low.shape}, high shape {high.shape}) needs "
                         f"equal shapes of 1 to {MAX_SPACE_SIZE} entries and low <= high without NaN (uint8: 0 to 255)")
    return gym.spaces.Box(low.astype(dtype), high.astype(dtype), dtype=dtype)


MAX_DISCRETE = 10**6  # actions of a Discrete space a checkpoint may record
MAX_DICT_KEYS = 32


def space_spec(space: gym.Space) -> dict:
    """A Box, Discrete or Dict (of Boxes) space as plain data for a checkpoint: {low, high, dtype},
    {discrete: n} or {dict: {key: spec}}; `space_from_checkpoint` reads it back."""
    if isinstance(space, gym.spaces.Box):
        return {"low": space.low.tolist(), "high": space.high.tolist(), "dtype": str(space.dtype)}
    if isinstance(space, gym.spaces.Discrete) and space.start == 0:
        return {"discrete": int(space.n)}
    if isinstance(space, gym.spaces.Dict) and all(isinstance(s, gym.spaces.Box) for s in space.values()):
        return {"dict": {key: space_spec(s) for key, s in space.items()}}
    raise ValueError(f"cannot record the space {space} in a checkpoint: use a Box, a Discrete(n) or a Dict of Boxes")


def space_from_checkpoint(path, name: str, spec) -> gym.Space:
    """The space `space_spec` recorded, checked like `box_from_checkpoint`: at most `MAX_DISCRETE`
    actions, at most `MAX_DICT_KEYS` string keys of Boxes."""
    if isinstance(spec, dict) and set(spec) == {"discrete"}:
        n = spec["discrete"]
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_DISCRETE:
            raise ValueError(f"checkpoint {path}: its {name} space Discrete({n!r}) needs 1 to {MAX_DISCRETE} actions")
        return gym.spaces.Discrete(n)
    if isinstance(spec, dict) and set(spec) == {"dict"}:
        parts = spec["dict"]
        if not (isinstance(parts, dict) and 1 <= len(parts) <= MAX_DICT_KEYS and all(isinstance(k, str) for k in parts)):
            raise ValueError(f"checkpoint {path}: its {name} space is not a Dict of 1 to {MAX_DICT_KEYS} named Boxes")
        return gym.spaces.Dict({key: box_from_checkpoint(path, f"{name}[{key!r}]", part) for key, part in parts.items()})
    return box_from_checkpoint(path, name, spec)


# ----------------------------------------------------------------------------------------------
# Training logs
# ----------------------------------------------------------------------------------------------
def _csv_line(columns, row: dict | None = None) -> str:
    text = io.StringIO()
    if row is None:
        csv.writer(text).writerow(columns)
    else:
        csv.DictWriter(text, columns).writerow(row)
    return text.getvalue()


class TrainingLogs:
    """``log.csv`` (`CSV_COLUMNS`) and ``losses.csv`` beside it (the agent's ``LOSS_COLUMNS``), appended
    one whole line at a time; a resumed run cuts them back to the lengths its resume checkpoint recorded.
    The same rows go to TensorBoard (`Events`) in ``tensorboard/`` beside them; a resumed run drops the
    events after its checkpoint's last rows, as it cuts the CSVs."""

    def __init__(self, log_csv, loss_columns):
        self.files = () if log_csv is None else ((Path(log_csv), CSV_COLUMNS),
                                                  (Path(log_csv).with_name("losses.csv"), tuple(loss_columns)))
        self.events_dir = None if log_csv is None else Path(log_csv).with_name(EVENTS_DIR)
        self.events = None

    def start(self) -> None:
        if self.events_dir is not None:  # first: the writer's import is start-up, before the run writes anything
            self.events = Events(self.events_dir, fresh=True)
        for path, columns in self.files:
            write_text(path, _csv_line(columns))

    def write(self, row: dict, loss_row: dict | None) -> None:
        for (path, columns), values in zip(self.files, (row, loss_row)):
            if values is not None:
                append_line(path, _csv_line(columns, values))
        if self.events is not None:
            self.events.add("episode", row)
            self.events.add("loss", loss_row)

    def sizes(self) -> list[int]:
        return [path.stat().st_size for path, _ in self.files]

    def restore(self, sizes: list[int], resume_file) -> None:
        for (path, _), size in zip(self.files, sizes):
            if not path.exists() or path.stat().st_size < size:
                raise ValueError(f"{path} is shorter than resume checkpoint {resume_file} recorded ({size} bytes): "
                                 "the log was edited or replaced; start the run again")
            truncate(path, size)
        if self.events_dir is not None:
            last = max((_last_env_step(path) for path, _ in self.files), default=0)
            self.events = Events(self.events_dir, purge_step=last + 1)

    def close(self) -> None:
        if self.events is not None:
            self.events.close()
            self.events = None


def _last_env_step(path: Path) -> int:
    """The env_step of a CSV log's last row (0 for a log with only its header)."""
    with open(path, newline="") as file:
        rows = list(csv.DictReader(file))
    return int(float(rows[-1]["env_step"])) if rows else 0


class Interruption:
    """Ctrl-C (SIGINT) as a flag the training loop checks at each env step (`check`), rather than an
    exception raised wherever the signal lands: inside pymunk's C collision callbacks an exception is
    lost, and the episode would go on. `check` then raises KeyboardInterrupt from the loop itself; the
    run's last resume checkpoint (an episode boundary) is what `train --resume` continues from. A
    second Ctrl-C before the loop gets there interrupts at once. Outside the main thread (where signals
    cannot be handled) it does nothing."""

    def __init__(self):
        self.requested, self._previous = False, None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._request)
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)

    def _request(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def check(self, step: int) -> None:
        if self.requested:
            raise KeyboardInterrupt(f"interrupted at env step {step} (train --resume continues from the last "
                                    "resume checkpoint)")

