"""The one episode loop of racelab: play a policy in a Gymnasium env until the episode ends.

Every episode the package plays goes through `rollout`: the controllers' laps (`drive`), the
evaluations of trained agents, and the demonstration sets (`record_transitions`). It works with
any Gymnasium env; from a racelab env (an ``info`` with ``pose``) it also keeps the car's path.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

TRANSITION_KEYS = ("obs", "action", "reward", "next_obs", "terminated", "truncated")


@dataclass
class Episode:
    xy: np.ndarray  # (T+1, 2) car positions, the spawn first; (0, 2) outside racelab (no "pose" in info)
    speed: np.ndarray  # (T+1,) m/s; (0,) outside racelab
    total_reward: float
    steps: int
    lap_times: list[float]
    progress: float  # laps of progress since the spawn at the end; NaN outside racelab
    crashed: bool  # ended by a contact or by leaving the track
    ended_by: str = ""  # `ending`'s reason
    info: dict = field(repr=False, default_factory=dict)  # the last step's info
    transitions: dict[str, list] | None = field(repr=False, default=None)  # record=True: TRANSITION_KEYS, per step

    @property
    def completed(self) -> bool:
        return bool(self.lap_times)

    @property
    def lap_time(self) -> float | None:
        return self.lap_times[0] if self.lap_times else None

    def summary(self) -> dict:
        top_speed = round(float(self.speed.max()), 2) if len(self.speed) else None
        return {"completed": self.completed, "lap_time_s": self.lap_time, "progress": round(self.progress, 4),
                "crashed": self.crashed, "ended_by": self.ended_by, "steps": self.steps, "top_speed": top_speed}


STANDING = 0.1  # m/s: a car slower than this stands


def ending(terminated: bool, truncated: bool, info: dict, lapped: bool, crashed: bool) -> str:
    """Why an episode ended: "lap"; "out of the playfield" (terminated outside CarRacing's square,
    TileRace-v1's ``out_of_bounds``); "crash" (terminated by a contact or by leaving the track); "step
    cap" (the caller's ``max_steps``); "stuck off the road" (cut short or out of time, standing off the
    road or against a wall: a car that cannot reverse may stay there); paper 003's early stop
    (`NegativeRewardStop`) "off the road" (no new tile while off it) or "negative rewards" (on it);
    "time limit" (any other truncation); "terminated" (any other end)."""
    if lapped:
        return "lap"
    if terminated and info.get("out_of_bounds"):
        return "out of the playfield"
    if crashed:
        return "crash"
    if not (terminated or truncated):
        return "step cap"
    if (info.get("contact") or info.get("off_track")) and info.get("speed", math.inf) < STANDING:
        return "stuck off the road"
    if info.get("negative_reward_stop"):
        return "off the road" if info.get("off_track") else "negative rewards"
    return "time limit" if truncated else "terminated"


Policy = Callable[[object, dict], np.ndarray]


def rollout(env, policy: Policy, seed: int | None = None, max_steps: int | None = None,
            options: dict | None = None, record: bool = False) -> Episode:
    """Play `policy(observation, info) -> action` in a Gymnasium env until the episode ends.

    The return is the undiscounted sum of the rewards. With `record`, the episode also keeps
    every transition (o_t, a_t, r_t, o_{t+1}, terminated, truncated), a_t as passed to `env.step`.
    """
    obs, info = env.reset(seed=seed, options=options)
    racing = "pose" in info
    xy, speed = ([info["pose"][:2]], [info["speed"]]) if racing else ([], [])
    transitions = {k: [] for k in TRANSITION_KEYS} if record else None
    total, steps = 0.0, 0
    terminated = truncated = False
    while not (terminated or truncated) and (max_steps is None or steps < max_steps):
        action = policy(obs, info)
        next_obs, reward, terminated, truncated, info = env.step(action)
        if record:
            for key, value in zip(TRANSITION_KEYS, (obs, action, reward, next_obs, terminated, truncated)):
                transitions[key].append(value)
        obs = next_obs
        total += float(reward)
        steps += 1
        if racing:
            xy.append(info["pose"][:2])
            speed.append(info["speed"])
    crashed = bool(terminated and (info.get("contact") or info.get("off_track")))
    lap_times = list(info.get("lap_times", []))
    return Episode(np.asarray(xy) if racing else np.empty((0, 2)), np.asarray(speed), total, steps, lap_times,
                   info.get("progress", math.nan), crashed, ending(terminated, truncated, info, bool(lap_times), crashed),
                   info, transitions)


def record_transitions(env, policy: Policy, episodes: int, seed: int = 0, dtypes: dict | None = None,
                       progress: str | None = None) -> dict[str, np.ndarray]:
    """Episodes e = 0 .. `episodes` - 1, each from ``env.reset(seed=seed + e)``, as one table.

    Returns numpy arrays: TRANSITION_KEYS and ``episode_id`` (e), one row per transition, and
    ``episode_lap_time`` (E,), episode e's first lap time in seconds (NaN where it completed no
    lap). `dtypes` maps a key to its array dtype (default: numpy's choice); `progress`, a
    progress-bar title (None: no bar).
    """
    from tqdm import tqdm

    columns = {k: [] for k in (*TRANSITION_KEYS, "episode_id")}
    lap_time = np.full(episodes, np.nan)
    for e in tqdm(range(episodes), desc=progress, disable=progress is None):
        episode = rollout(env, policy, seed=seed + e, record=True)
        for key, values in episode.transitions.items():
            columns[key] += values
        columns["episode_id"] += [e] * episode.steps
        if episode.completed:
            lap_time[e] = episode.lap_time
    table = {k: np.asarray(v, dtype=(dtypes or {}).get(k)) for k, v in columns.items()}
    table["episode_lap_time"] = lap_time
    return table
