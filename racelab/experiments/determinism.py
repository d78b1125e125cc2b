"""Determinism traces: a digest of every env id's seeded episodes, so that a change which alters episodes
shows itself (`python -m racelab trace`; tests/test_determinism.py compares today's code with the file).

A trace plays ``steps`` env steps of the action space's own seeded samples from ``reset(seed=s)``,
resetting (unseeded, continuing the env's generator) whenever an episode ends, and hashes every
observation, reward, ``terminated``/``truncated`` flag and the ``info`` values that are numbers or
arrays (sha256, its first 16 hex digits). Two codes with the same traces give the same episodes on
these ids and seeds bit for bit; a trace that changes says which ids need a new version (Gymnasium's
rule) or their shipped results re-made. The traces are of this machine's floating point: the file
records the CPU it was made on, and a trace made on a CPU of another kind that differs says so.
"""
from __future__ import annotations

import hashlib
import json
import numbers
from pathlib import Path

import gymnasium as gym
import numpy as np

import racelab
from racelab.experiments.provenance import machine
from racelab.paths import DATA_DIR

TRACES_FILE = DATA_DIR / "results" / "determinism_traces.json"
STEPS = 300
SEEDS = (0, 1)
COMMAND = "python -m racelab trace --write"


def _info_bytes(info: dict) -> bytes:
    """The numbers and arrays of ``info``, by sorted key, nested dicts included (strings and flags of
    how an episode ended are covered by the episode's own flags and observations)."""
    chunks = []
    for key in sorted(info):
        value = info[key]
        if isinstance(value, dict):
            chunks.append(key.encode() + _info_bytes(value))
        elif isinstance(value, (numbers.Number, np.ndarray, np.generic)) and not isinstance(value, bool):
            chunks.append(key.encode() + np.asarray(value, dtype=np.float64).tobytes())
    return b"".join(chunks)


def episode_bytes(env_id: str, seed: int, steps: int = STEPS, **kwargs) -> bytes:
    """Everything ``steps`` seeded env steps of ``env_id`` produce, as bytes (see the module)."""
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    chunks = [np.asarray(gym.spaces.flatten(env.observation_space, obs)).tobytes(), _info_bytes(info)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        chunks += [np.asarray(gym.spaces.flatten(env.observation_space, obs)).tobytes(),
                   np.float64(reward).tobytes(), bytes([terminated, truncated]), _info_bytes(info)]
        if terminated or truncated:
            obs, info = env.reset()
            chunks += [np.asarray(gym.spaces.flatten(env.observation_space, obs)).tobytes(), _info_bytes(info)]
    env.close()
    return b"".join(chunks)


def digest(env_id: str, seed: int, steps: int = STEPS) -> str:
    return hashlib.sha256(episode_bytes(env_id, seed, steps)).hexdigest()[:16]


def traced_ids() -> list[str]:
    """Every registered id: racelab's simulator and Gymnasium's CarRacing-v3 as chapter 04 wraps it."""
    return [*racelab.ENV_IDS, *racelab.EXTERNAL_IDS]


def traces(ids=None, seeds=None, steps: int | None = None) -> dict[str, str]:
    """{"id/seedN": digest} for each id and seed (default: every id, `SEEDS`, `STEPS`)."""
    return {f"{env_id}/seed{seed}": digest(env_id, seed, steps or STEPS)
            for env_id in (ids or traced_ids()) for seed in (seeds or SEEDS)}


def recorded(path: Path | None = None) -> dict:
    """The traces file (default `TRACES_FILE`): {"command", "steps", "seeds", "machine", "traces", "history"}."""
    path = path or TRACES_FILE
    try:
        found = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"cannot read the determinism traces {path}: {error} (re-make them: {COMMAND})") from None
    if not isinstance(found.get("traces"), dict):
        raise ValueError(f"{path} has no 'traces' table (re-make it: {COMMAND})")
    return found


def changed(today: dict[str, str], before: dict[str, str]) -> list[str]:
    """The ids/seeds whose traces differ, or that one side lacks."""
    return sorted(k for k in set(today) | set(before) if today.get(k) != before.get(k))


def write(path: Path | None = None, history: list | None = None) -> dict:
    """Trace every id and write the file (default `TRACES_FILE`), keeping its ``history`` (earlier traces
    and what changed them)."""
    path = path or TRACES_FILE
    if history is None:
        try:
            history = recorded(path).get("history", [])
        except ValueError:  # no file yet, or one this replaces
            history = []
    made = {"command": COMMAND, "steps": STEPS, "seeds": list(SEEDS), "machine": machine(), "traces": traces(),
            "history": history}
    Path(path).write_text(json.dumps(made, indent=1) + "\n")
    return made
