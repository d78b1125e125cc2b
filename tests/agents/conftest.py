"""Fixtures for the agent tests: a Pendulum demonstration set from a heuristic controller."""
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from racelab.agents.common import collect_demonstrations
from racelab.agents.sac import SACConfig

TINY = dict(hidden=(32, 32), disc_hidden=(32, 32), batch_size=64, learning_starts=100)


def pendulum_heuristic(obs):
    """Imperfect swing-up: pump energy in the direction of motion, PD control near the top."""
    cos, sin, theta_dot = obs
    theta = math.atan2(sin, cos)  # 0 is upright
    torque = -10.0 * theta - 2.0 * theta_dot if cos > 0.85 else 2.0 * np.sign(theta_dot or 1.0)
    return np.array([np.clip(torque, -2.0, 2.0)], np.float32)


@pytest.fixture(scope="session")
def demos():
    """Two 200-step Pendulum episodes; the first is given a (made-up) lap time of 30 s."""
    d = collect_demonstrations(pendulum_heuristic, gym.make("Pendulum-v1"), episodes=2, seed=0)
    d["episode_lap_time"] = np.array([30.0, np.nan])
    return d


@pytest.fixture
def tiny_config():
    """A SACConfig with tiny networks and batches, for tests that check mechanics, not learning."""
    return lambda **kw: SACConfig(**{**TINY, **kw})


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Tiny networks run fastest on one thread, and two test processes then share 2 cores well."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
