"""racelab.rollout is the one episode loop: it sees exactly what a plain Gymnasium loop sees, and
every caller (evaluation, both demonstration collectors, drive) gets the same episodes through it."""
import gymnasium as gym
import numpy as np

import racelab  # noqa: F401  (registers the ids)
from racelab.agents.common import collect_demonstrations, evaluate
from racelab.experiments.demos import DEMO_SCHEMA, ENV_ID, collect_mpc_demonstrations
from racelab.experiments.drive import controller_policy
from racelab.rollout import TRANSITION_KEYS, rollout


def plain_loop(env, policy, episodes, seed):
    """The textbook Gymnasium loop, written out: transitions, episode ids, returns, last infos."""
    rows, returns, infos = {k: [] for k in (*TRANSITION_KEYS, "episode_id")}, [], []
    for e in range(episodes):
        obs, info = env.reset(seed=seed + e)
        total, done = 0.0, False
        while not done:
            action = policy(obs, info)
            next_obs, reward, terminated, truncated, info = env.step(action)
            for key, value in zip(rows, (obs, action, reward, next_obs, terminated, truncated, e)):
                rows[key].append(value)
            total += float(reward)
            obs, done = next_obs, terminated or truncated
        returns.append(total)
        infos.append(info)
    return rows, returns, infos


def pendulum_policy(obs, info=None):
    return np.array([np.clip(-2.0 * obs[2], -2.0, 2.0)], np.float32)


def test_evaluate_and_collect_demonstrations_equal_the_plain_loop():
    env = gym.make("Pendulum-v1", max_episode_steps=40)
    rows, returns, _ = plain_loop(env, pendulum_policy, episodes=3, seed=7)
    assert evaluate(pendulum_policy, env, episodes=3, seed=7) == returns
    demos = collect_demonstrations(pendulum_policy, env, episodes=3, seed=7)
    for key, values in rows.items():
        expected = np.asarray(values)
        assert demos[key].dtype == expected.dtype
        np.testing.assert_array_equal(demos[key], expected)
    assert np.isnan(demos["episode_lap_time"]).all()


def test_a_non_racelab_episode_has_no_path_and_no_progress():
    episode = rollout(gym.make("Pendulum-v1", max_episode_steps=25), pendulum_policy, seed=0, record=True)
    assert episode.steps == 25 and episode.xy.shape == (0, 2) and episode.speed.shape == (0,)
    assert np.isnan(episode.progress) and not episode.completed and not episode.crashed
    assert all(len(episode.transitions[k]) == 25 for k in TRANSITION_KEYS)
    assert rollout(gym.make("Pendulum-v1", max_episode_steps=25), pendulum_policy, seed=0).transitions is None


def test_mpc_demonstrations_equal_the_plain_loop_bit_for_bit():
    data = collect_mpc_demonstrations("ciirc", episodes=1, seed=3, progress=False)
    env = gym.make(ENV_ID, track="ciirc")
    rows, _, infos = plain_loop(env, controller_policy("mpc", env, line="center")[0], episodes=1, seed=3)
    for key, values in rows.items():
        np.testing.assert_array_equal(data[key], np.asarray(values, DEMO_SCHEMA[key][1]))
        assert data[key].dtype == DEMO_SCHEMA[key][1]
    assert data["episode_lap_time"].tolist() == [infos[0]["lap_times"][0]]


def test_demonstrations_from_the_command_line_replay_from_their_seed(tmp_path):
    """`racelab demos` in a new process writes the episode this process collects from the same seed.

    (The shipped data/demos files belong to chapter 08's recorded runs and were made before the
    tire fix, so they are not expected to replay on today's car: see README, Demonstrations.)"""
    import subprocess
    import sys

    from racelab.experiments.demos import load_demonstrations

    out = tmp_path / "ciirc.npz"
    subprocess.run([sys.executable, "-m", "racelab", "demos", "--track", "ciirc", "--episodes", "1", "--seed", "5",
                    "--out", str(out)], check=True, capture_output=True, timeout=600)
    shipped = load_demonstrations(out)
    again = collect_mpc_demonstrations("ciirc", episodes=1, seed=5, progress=False)
    for key in (*TRANSITION_KEYS, "episode_id"):
        np.testing.assert_array_equal(again[key], shipped[key])
    assert again["episode_lap_time"][0] == shipped["episode_lap_time"][0]


def test_a_racelab_episode_keeps_the_path_of_the_car():
    env = gym.make("racelab/F1Tenth-v0", track="ciirc")
    policy, _ = controller_policy("pure_pursuit", env, line="center")
    episode = rollout(env, policy, seed=0, max_steps=50)
    assert episode.steps == 50 and episode.xy.shape == (51, 2) and episode.speed.shape == (51,)
    assert 0.0 < episode.progress < 1.0


def test_an_episode_says_how_it_ended():
    """Full gas on TileRace: off the road at the first corner, then either paper 003's early stop (no new
    tile off the road) or, without it, the time limit; standing on the road: its early stop."""
    def tiles(**kwargs):
        return gym.make("racelab/TileRace-v0", discrete_actions=True, frame_skip=3, track="carracing", **kwargs)

    gas, idle = (lambda obs, info: 3), (lambda obs, info: 0)
    fast = rollout(tiles(max_negative_steps=50), gas, seed=0)
    assert fast.summary()["ended_by"] == "off the road" and fast.info["off_track"] and fast.summary()["top_speed"] > 10
    standing = rollout(tiles(max_negative_steps=20), idle, seed=0).summary()
    assert (standing["ended_by"], standing["steps"], standing["top_speed"]) == ("negative rewards", 20, 0.0)
    assert rollout(tiles(max_negative_steps=20), idle, seed=0, max_steps=5).summary()["ended_by"] == "step cap"
    assert rollout(tiles(), gas, seed=0).summary()["ended_by"] in ("stuck off the road", "time limit")
    assert rollout(gym.make("CartPole-v1"), lambda obs, info: 0, seed=0).summary()["ended_by"] == "terminated"
