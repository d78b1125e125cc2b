"""``racelab/CarRacingFrames-v0``: Gymnasium's own CarRacing-v3 with paper 003's preprocessing.

Chapter 04's check against a simulator nobody here wrote: the same agents, on the env paper 003
trained on. CarRacing-v3 (Box2D) draws a new random track at every reset from its ``np_random``,
so ``reset(seed=k)`` is track k and the 50 evaluation seeds (10,000-10,049, `racelab evaluate
--episodes 50`) are tracks training never drives (training resets once with its seed, then
continues the generator). Its five discrete actions (``continuous=False``: nothing, left, right,
gas, brake) are paper 003's. Box2D and pygame are pinned in requirements.txt.

Wrappers, in order: `UndrawnFrameSkip` (each action for n frames, rewards summed, the frames the
skip discards not drawn), `GrayscaleObservation` (96x96 uint8), `NegativeRewardStop` (paper 003's
early termination, a truncation) and `FrameStackObservation` (the last k frames): the observation
is TileRace-v0's.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import GrayscaleObservation

from racelab.envs.setups import check_setup, stacked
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


class UndrawnFrameSkip(FrameSkip):
    """`FrameSkip` on CarRacing-v3 that does not draw the frames it discards. CarRacing draws its
    96x96 frame with pygame at every step, about 95 % of a step's CPU,
    and the drawing only reads the car and the track: skipping it for the first n - 1 frames of
    each repeat leaves the physics, the rewards and the observations bit for bit as they were
    (tests/test_carracing.py), at about a third of the cost. A frame the episode ends on is drawn
    after its step, from the same state."""

    def frame(self, action, shown: bool):
        car = self.env.unwrapped
        if shown:
            return self.env.step(action)
        car._render = _undrawn  # an instance attribute shadows the method for this one step
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
        finally:
            del car._render
        if terminated or truncated:
            obs = car.state = car._render("state_pixels")
        return obs, reward, terminated, truncated, info


def _undrawn(mode: str) -> np.ndarray:
    return np.zeros((96, 96, 3), dtype=np.uint8)  # a blank of CarRacing's 96x96 RGB state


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
    check_setup(ENV_ID, discrete_actions=discrete_actions, frame_skip=frame_skip, max_negative_steps=max_negative_steps)
    if not discrete_actions:
        raise ValueError(f"{ENV_ID} argument discrete_actions=False is not allowed: it plays CarRacing's five discrete "
                         "actions (paper 003's)")
    if not box2d_available():
        raise ValueError(f"{ENV_ID} needs Gymnasium's CarRacing-v3, which needs Box2D and pygame: {INSTALL}")
    env = gym.make(GYMNASIUM_ID, continuous=False, render_mode=render_mode)
    if frame_skip > 1:
        # a window or a video shows every frame: only an env without one skips drawing
        env = (FrameSkip if render_mode else UndrawnFrameSkip)(env, int(frame_skip))
    env = GrayscaleObservation(env)
    if max_negative_steps:
        env = NegativeRewardStop(env, int(max_negative_steps))
    return stacked(env, frame_stack, "CarRacingFrames")
