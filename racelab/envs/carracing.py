"""``racelab/CarRacingFrames-v0``: Gymnasium's own CarRacing-v3 with paper 003's preprocessing.

Chapter 04's check against a simulator nobody here wrote: the same agents, on the env paper 003
trained on. CarRacing-v3 (Box2D) draws a new random track at every reset from its ``np_random``,
so ``reset(seed=k)`` is track k and the 50 evaluation seeds (10,000-10,049, `racelab evaluate
--episodes 50`) are tracks training never drives (training resets once with its seed, then
continues the generator). Its five discrete actions (``continuous=False``: nothing, left, right,
gas, brake) are paper 003's. Box2D and pygame are pinned in requirements.txt.

Wrappers, in order: `GrayscaleObservation` (96x96 uint8), `racelab.envs.wrappers.FrameSkip`
(each action for n frames, rewards summed), `NegativeRewardStop` (paper 003's early termination,
a truncation) and `FrameStackObservation` (the last k frames): the observation is TileRace-v0's.
"""
from __future__ import annotations

import gymnasium as gym
from gymnasium.wrappers import GrayscaleObservation

from racelab.envs.setups import check_count, check_flag, stacked
from racelab.envs.wrappers import FrameSkip, NegativeRewardStop

ENV_ID = "racelab/CarRacingFrames-v0"
GYMNASIUM_ID = "CarRacing-v3"
TRACK = "generated"  # the only track: CarRacing draws a new one every reset
INSTALL = "pip install -r requirements.txt (it pins Box2D 2.3.10 and pygame 2.6.1)"


def box2d_available() -> bool:
    """Whether CarRacing-v3 can be built here (Box2D and pygame installed)."""
    try:
        import Box2D  # noqa: F401
        import pygame  # noqa: F401
    except ImportError:
        return False
    return True


def make_carracing(track: str = TRACK, frame_stack: int = 3, frame_skip: int = 3, max_negative_steps: int = 0,
                   discrete_actions: bool = True, render_mode: str | None = None):
    """``racelab/CarRacingFrames-v0``: CarRacing-v3 (discrete actions, 1,000 frames, a new track every
    reset) in grayscale, each action played ``frame_skip`` frames (paper 003: 3), truncated after
    ``max_negative_steps`` decisions in a row with a negative reward (0 = off), the last
    ``frame_stack`` frames stacked (paper 003: 3). ``track`` must be "generated" and
    ``discrete_actions`` True (the arguments `racelab train` records)."""
    if track != TRACK:
        raise ValueError(f"{ENV_ID} argument track={track!r} is not allowed: CarRacing draws a new track every reset "
                         f"(give track={TRACK!r}, or use racelab/TileRace-v0 for a named track)")
    check_flag("discrete_actions", discrete_actions)
    if not discrete_actions:
        raise ValueError(f"{ENV_ID} argument discrete_actions=False is not allowed: it plays CarRacing's five discrete "
                         "actions (paper 003's)")
    check_count("frame_skip", frame_skip, 1)
    check_count("max_negative_steps", max_negative_steps, 0)
    if not box2d_available():
        raise ValueError(f"{ENV_ID} needs Gymnasium's CarRacing-v3, which needs Box2D and pygame: {INSTALL}")
    env = GrayscaleObservation(gym.make(GYMNASIUM_ID, continuous=False, render_mode=render_mode))
    if frame_skip > 1:
        env = FrameSkip(env, int(frame_skip))
    if max_negative_steps:
        env = NegativeRewardStop(env, int(max_negative_steps))
    return stacked(env, frame_stack, "CarRacingFrames")
