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
