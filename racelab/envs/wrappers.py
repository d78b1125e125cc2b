"""Wrappers that give a racelab env the action spaces of the papers' setups."""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

# Paper 002 Table 1: (steering, speed) tuples (0 deg, 0.6 m/s) and (+/-30 deg, 0.6 m/s). With the
# deepracer car the motor command is a target speed share of v_max = 1 m/s, steering a share of 30 deg.
DEEPRACER_ACTIONS = ((0.6, 0.0), (0.6, 1.0), (0.6, -1.0))

# Paper 003: CarRacing's five essential actions: nothing, steer left, steer right, gas, brake.
CARRACING_ACTIONS = ((0.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-0.8, 0.0))
# CarRacing-v3's own discrete actions (``continuous=False``), for TileRace-v1's CarRacing car: its
# "gas" is 0.2 of the throttle, its "brake" 0.8, and its steering target 0.6 rad is past the 0.42 rad lock.
CARRACING_V3_ACTIONS = ((0.0, 0.0), (0.0, 1.0), (0.0, -1.0), (0.2, 0.0), (-0.8, 0.0))
# TileRace-v1's ``action_table``s: CarRacing-v3's own, or the same five with full gas (TileRace-v0's,
# paper 003's five as cut from a 12-action set whose gas is 1.0)
ACTION_TABLES = {"carracing_v3": CARRACING_V3_ACTIONS, "full_gas": CARRACING_ACTIONS}


class DiscreteActions(gym.ActionWrapper):
    """Action i of a `Discrete(n)` space plays the continuous [motor, steering] action `table[i]`."""

    def __init__(self, env: gym.Env, table=DEEPRACER_ACTIONS):
        super().__init__(env)
        self.table = np.asarray(table, dtype=np.float32)
        if self.table.ndim != 2 or self.table.shape[1] != 2 or not np.all(np.abs(self.table) <= 1.0):
            raise ValueError(f"the action table must be a list of [motor, steering] pairs in [-1, 1], got {table!r}")
        self.action_space = gym.spaces.Discrete(len(self.table))

    def action(self, action):
        value = np.asarray(action)
        if value.shape != () or not np.isfinite(value) or value != math.floor(value) or not 0 <= value < len(self.table):
            raise ValueError(f"action {action!r} is not one of the {len(self.table)} discrete actions 0..{len(self.table) - 1}")
        return self.table[int(value)]


class FrameSkip(gym.Wrapper):
    """Each action is played for ``skip`` steps of the wrapped env (paper 003's frame skip, n = 3):
    the reward is the sum of the skipped steps' rewards, the observation and ``info`` are the last
    step's, and the repeat stops early when the episode ends. Unlike `RaceEnv`'s ``action_repeat``
    (several physics steps inside one env step, one reward computed at its end), every skipped step
    is a whole env step: its tile reward and its per-frame penalty both count."""

    def __init__(self, env: gym.Env, skip: int):
        super().__init__(env)
        if isinstance(skip, bool) or not isinstance(skip, int) or skip < 1:
            raise ValueError(f"frame skip must be an integer >= 1, got {skip!r}")
        self.skip = skip

    def step(self, action):
        total = 0.0
        for i in range(self.skip):
            obs, reward, terminated, truncated, info = self.frame(action, shown=i == self.skip - 1)
            total += float(reward)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, info

    def frame(self, action, shown: bool):
        """One step of the wrapped env; ``shown`` is False for a frame whose observation the skip
        discards unless the episode ends on it (an env that can skip drawing it overrides this)."""
        return self.env.step(action)


class NegativeRewardStop(gym.Wrapper):
    """Paper 003's early termination: after ``patience`` steps in a row with a negative reward (the car
    off the road or standing, earning only the time penalty) the episode is cut, with
    ``info["negative_reward_stop"] = True``. The cut is a truncation, not a terminal state: the car
    could still have driven on, so a value-based agent keeps bootstrapping from the last observation
    (marking it terminal would teach it that leaving the road ends the penalties)."""

    def __init__(self, env: gym.Env, patience: int):
        super().__init__(env)
        if isinstance(patience, bool) or not isinstance(patience, int) or patience < 1:
            raise ValueError(f"the negative-reward patience must be an integer >= 1, got {patience!r}")
        self.patience, self.run, self.stopped = patience, 0, False

    def reset(self, **kwargs):
        self.run, self.stopped = 0, False
        return self.env.reset(**kwargs)

    def step(self, action):
        if self.stopped:  # the env underneath has not ended, but the episode has
            raise RuntimeError(f"the episode has ended (truncated after {self.patience} steps in a row with a negative "
                               "reward); call reset() before stepping again")
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.run = self.run + 1 if reward < 0 else 0
        if self.run >= self.patience and not (terminated or truncated):
            truncated, info, self.stopped = True, {**info, "negative_reward_stop": True}, True
        return obs, reward, terminated, truncated, info


class TermTotals(gym.Wrapper):
    """Adds ``info["episode_terms"]``: each weighted reward term (``info["reward_terms"]``) summed
    over the episode so far, to read where a return comes from."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.totals: dict[str, float] = {}

    def reset(self, **kwargs):
        self.totals = {}
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        for name, value in info["reward_terms"].items():
            self.totals[name] = self.totals.get(name, 0.0) + float(value)
        return obs, reward, terminated, truncated, {**info, "episode_terms": dict(self.totals)}
