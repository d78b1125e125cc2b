"""racelab/CarRacingFrames-v0: Gymnasium's CarRacing-v3 with paper 003's preprocessing (chapter 04).
Box2D and pygame are in requirements.txt, so every test here drives the env."""
import gymnasium as gym
import numpy as np
import pytest

import racelab  # noqa: F401  (registers the ids)
from racelab.envs import carracing

def test_without_box2d_the_error_says_how_to_install_it(monkeypatch):
    monkeypatch.setattr(carracing, "box2d_available", lambda: False)
    with pytest.raises(ValueError, match="requirements.txt"):
        carracing.make_carracing()


@pytest.mark.parametrize("kwargs, message", [({"track": "carracing"}, "track='carracing' is not allowed"),
                                             ({"discrete_actions": False}, "discrete_actions=False is not allowed"),
                                             ({"frame_skip": 0}, "frame_skip=0 is not allowed")])
def test_bad_arguments_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        carracing.make_carracing(**kwargs)


def test_observation_and_actions_are_tileraces_and_a_seed_replays_the_episode():
    env = gym.make(carracing.ENV_ID, max_negative_steps=50)
    tiles = gym.make("racelab/TileRace-v0", discrete_actions=True, frame_skip=3)
    assert env.observation_space == tiles.observation_space and env.action_space == tiles.action_space

    def episode(seed):
        obs, _ = env.reset(seed=seed)
        frames, rewards = [obs], []
        for action in (3, 3, 1, 3, 2, 0):
            obs, reward, *_ = env.step(action)
            frames.append(obs)
            rewards.append(reward)
        return np.stack(frames), rewards

    first, again, other = episode(7), episode(7), episode(8)
    assert np.array_equal(first[0], again[0]) and first[1] == again[1]
    assert not np.array_equal(first[0][-1], other[0][-1])  # another seed, another track
    assert np.array_equal(first[0][1][:-1], first[0][0][1:])  # a stack of the last 3 frames


@pytest.mark.parametrize("frames", [31, 32, 33])  # the episode ends on a frame the skip would not draw, or on a drawn one
def test_skipping_the_discarded_frames_drawing_leaves_the_episode_bit_for_bit(frames):
    from racelab.envs.wrappers import FrameSkip

    def episode(skip):
        env = skip(gym.make(carracing.GYMNASIUM_ID, continuous=False, max_episode_steps=frames), 3)
        obs, _ = env.reset(seed=11)
        steps, ended = [(obs, 0.0, False, False)], False
        while not ended:
            obs, reward, terminated, truncated, _ = env.step(3 if len(steps) % 4 else 1)
            steps.append((obs, reward, terminated, truncated))
            ended = terminated or truncated
        env.close()
        return steps

    drawn, undrawn = episode(FrameSkip), episode(carracing.UndrawnFrameSkip)
    assert len(drawn) == len(undrawn) == 1 + -(-frames // 3) and drawn[-1][3]  # ended by the time limit
    for (obs, *rest), (obs_undrawn, *rest_undrawn) in zip(drawn, undrawn):
        assert np.array_equal(obs, obs_undrawn) and obs.any() and rest == rest_undrawn
