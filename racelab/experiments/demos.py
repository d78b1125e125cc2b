"""Paper 000's imperfect demonstrations: an MPC that tracks the centerline, recorded on SparseRace-v0.

The MPC follows a reference (the centerline with a cautious speed profile) and does not
try to minimise the lap time, so, as in the paper, the data shows one narrow way round the
track: no late braking, no out-in-out lines.

File schema (``DEMO_SCHEMA``, version ``SCHEMA_VERSION``), one ``.npz`` archive:

=====================  ======================  ==============================================
field                  shape, dtype            meaning
=====================  ======================  ==============================================
obs                    (T, 60) float32         observation o_t (SparseRace-v0 layout)
action                 (T, 2) float32          action a_t = [motor, steering] applied
reward                 (T,) float32            sparse reward r_t
next_obs               (T, 60) float32         o_{t+1}
terminated             (T,) bool               the episode ended at t+1 (lap done, stopped)
truncated              (T,) bool               the time limit ended it at t+1
episode_id             (T,) int32              which episode the transition belongs to
episode_lap_time       (E,) float64            lap time of episode e in s (NaN: no lap)
meta                   () str (JSON)           schema version, env id, track, seed, command
=====================  ======================  ==============================================
"""
from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np

import racelab  # noqa: F401  (registers the ids)
from racelab.experiments.drive import controller_policy
from racelab.rollout import record_transitions

SCHEMA_VERSION = 1
DEMO_SCHEMA = {
    "obs": (2, np.float32), "action": (2, np.float32), "reward": (1, np.float32), "next_obs": (2, np.float32),
    "terminated": (1, np.bool_), "truncated": (1, np.bool_), "episode_id": (1, np.int32),
    "episode_lap_time": (1, np.float64),
}
ENV_ID = "racelab/SparseRace-v0"


def collect_mpc_demonstrations(track: str, episodes: int = 20, seed: int = 0, progress: bool = True) -> dict:
    """Run the MPC for `episodes` episodes (random spawns, rolling starts) and return the transitions;
    episode e starts from ``env.reset(seed=seed + e)``."""
    env = gym.make(ENV_ID, track=track)
    policy, _ = controller_policy("mpc", env, line="center")
    data = record_transitions(env, policy, episodes, seed, dtypes={k: dtype for k, (_, dtype) in DEMO_SCHEMA.items()},
                              progress=f"MPC demos on {track}" if progress else None)
    env.close()
    data["meta"] = {"schema_version": SCHEMA_VERSION, "env_id": ENV_ID, "track": str(track), "seed": seed,
                    "episodes": episodes, "controller": "mpc on the centerline"}
    return data


def save_demonstrations(data: dict, path: str | Path) -> None:
    arrays = {k: v for k, v in data.items() if k != "meta"}
    np.savez_compressed(path, meta=np.array(json.dumps(data["meta"])), **arrays)


def load_demonstrations(path: str | Path) -> dict:
    """Read a demonstration file; refuse one with a missing field, a wrong shape or another schema version."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such demonstration file")
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a demonstration file ({exc})") from exc
    with archive:
        if "meta" not in archive.files:
            raise ValueError(f"{path}: missing field 'meta' (schema version {SCHEMA_VERSION} expected)")
        meta = json.loads(str(archive["meta"]))
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise ValueError(f"{path}: schema_version is {meta.get('schema_version')!r}, this racelab reads "
                             f"version {SCHEMA_VERSION}")
        data = {"meta": meta}
        for field, (ndim, dtype) in DEMO_SCHEMA.items():
            if field not in archive.files:
                raise ValueError(f"{path}: missing field {field!r}")
            value = archive[field]
            if value.ndim != ndim or value.dtype != dtype:
                raise ValueError(f"{path}: field {field!r} is {value.dtype}{list(value.shape)}, expected "
                                 f"{np.dtype(dtype)} with {ndim} dimension(s)")
            data[field] = value
    steps = len(data["obs"])
    for field in ("action", "reward", "next_obs", "terminated", "truncated", "episode_id"):
        if len(data[field]) != steps:
            raise ValueError(f"{path}: field {field!r} has {len(data[field])} rows, 'obs' has {steps}")
    return data


def lap_time_stats(data: dict) -> dict:
    laps = data["episode_lap_time"][np.isfinite(data["episode_lap_time"])]
    return {"episodes": int(len(data["episode_lap_time"])), "completed": int(len(laps)),
            "mean_lap_time_s": float(laps.mean()) if len(laps) else None,
            "std_lap_time_s": float(laps.std()) if len(laps) else None, "transitions": int(len(data["obs"]))}
