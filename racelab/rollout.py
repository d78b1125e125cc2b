"""Run a policy for an episode and keep what the evaluation tables and plots need."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass
class Episode:
    xy: np.ndarray  # (T+1, 2) car positions, the spawn first
    speed: np.ndarray  # (T+1,) m/s
    total_reward: float
    steps: int
    lap_times: list[float]
    progress: float  # laps of progress since the spawn at the end
    crashed: bool  # ended by a contact or by leaving the track
    info: dict = field(repr=False, default_factory=dict)  # the last step's info

    @property
    def completed(self) -> bool:
        return bool(self.lap_times)

    @property
    def lap_time(self) -> float | None:
        return self.lap_times[0] if self.lap_times else None

    def summary(self) -> dict:
        return {"completed": self.completed, "lap_time_s": self.lap_time, "progress": round(self.progress, 4),
                "crashed": self.crashed}


Policy = Callable[[object, dict], np.ndarray]


def rollout(env, policy: Policy, seed: int | None = None, max_steps: int | None = None,
            options: dict | None = None) -> Episode:
    """Play `policy(observation, info) -> action` in a Gymnasium env until the episode ends."""
    obs, info = env.reset(seed=seed, options=options)
    xy, speed = [info["pose"][:2]], [info["speed"]]
    total, steps = 0.0, 0
    terminated = truncated = False
    while not (terminated or truncated) and (max_steps is None or steps < max_steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        total += reward
        steps += 1
        xy.append(info["pose"][:2])
        speed.append(info["speed"])
    crashed = bool(terminated and (info["contact"] or info["off_track"]))
    return Episode(np.asarray(xy), np.asarray(speed), total, steps, list(info["lap_times"]), info["progress"],
                   crashed, info)
