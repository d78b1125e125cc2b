"""Fixtures for the agent tests: a Pendulum demonstration set from a heuristic controller, a tiny SAC config, a
reader of a run's TensorBoard events."""
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from racelab.agents.common import collect_demonstrations
from racelab.agents.sac import SACConfig
from racelab.events import EVENTS_DIR

TINY = dict(hidden=(32, 32), disc_hidden=(32, 32), batch_size=64, learning_starts=100)


def pendulum_heuristic(obs):
    """Swing-up by energy pumping, PD control near the top; about -150 per episode (random: -1250)."""
    cos, sin, theta_dot = obs
    theta = math.atan2(sin, cos)  # 0 is upright
    energy = 0.5 * theta_dot ** 2 + 15.0 * (cos - 1.0)  # 0 at rest upright (Pendulum-v1: 3g / 2l = 15)
    if cos > 0.85:
        torque = -10.0 * theta - 2.0 * theta_dot
    else:  # push along the motion while short of energy, brake gently once there is enough
        torque = (2.0 if energy < 0 else -0.5) * np.sign(theta_dot or 1.0)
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


@pytest.fixture
def save_tampered():
    """``torch.save`` a checkpoint dict edited in a test as a stranger's file would be: with a checksum
    that matches its edited content (`racelab.agents.common.content_digest`), so the test reaches the
    check it is about rather than the checksum's."""
    from racelab.agents.common import FORMAT, content_digest

    def save(data, path):
        if isinstance(data, dict) and data.get("format") == FORMAT:
            data = {**{k: v for k, v in data.items() if k != "checksum"}}
            data["checksum"] = content_digest(data)
        torch.save(data, path)
    return save


@pytest.fixture
def tensorboard_scalars():
    """`read(run_dir)`: {tag: [(step, value), ...]} of the TensorBoard events beside a run's log.csv, as
    TensorBoard shows them (events a resumed run purged are dropped); the wall-clock tag left out."""
    def read(run_dir):
        events = EventAccumulator(str(run_dir / EVENTS_DIR))
        events.Reload()
        return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
                if tag != "episode/wall_s"}
    return read
