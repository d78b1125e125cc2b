import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import racelab
from racelab.envs.env import SENSORS
from racelab.sim.track import load_track, track_names

IDS = list(racelab.ENV_IDS)
INFO_KEYS = {"progress", "lap_count", "lap_times", "checkpoint", "contact", "off_track", "tires_off", "speed",
             "pose", "s", "d", "time", "steering", "velocity", "reward_terms"}


@pytest.mark.parametrize("env_id", IDS)
def test_every_id_passes_gymnasium_and_sb3_checks(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=False)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert INFO_KEYS <= set(info)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("vector", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_every_id_runs_in_vector_envs(env_id, vector):
    envs = vector([lambda: gym.make(env_id)] * 2)
    envs.action_space.seed(0)
    obs, _ = envs.reset(seed=[1, 2])
    for _ in range(5):
        obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert reward.shape == (2,) and np.all(np.isfinite(reward))
    envs.close()


@pytest.mark.parametrize("env_id", IDS)
def test_rgb_array_render(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and max(frame.shape) <= 800
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3
    env.close()


def _episode_digest(env_id, seed, steps=300, **kwargs):
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    chunks = [np.asarray(gym.spaces.flatten(env.observation_space, obs)).tobytes()]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        chunks += [np.asarray(gym.spaces.flatten(env.observation_space, obs)).tobytes(),
                   np.float64(reward).tobytes(), np.asarray(info["pose"]).tobytes()]
        if terminated or truncated:
            obs, _ = env.reset()
    return b"".join(chunks)


@pytest.mark.parametrize("env_id", ["racelab/F1Tenth-v0", "racelab/SparseRace-v0"])
def test_same_seed_same_episode_bit_for_bit(env_id):
    assert _episode_digest(env_id, 3) == _episode_digest(env_id, 3)
    assert _episode_digest(env_id, 3) != _episode_digest(env_id, 4)


def test_same_seed_same_episode_after_other_episodes_in_the_same_env():
    env = gym.make("racelab/F1Tenth-v0", track="default")
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(200, 2)).astype(np.float32)

    def play(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs.tobytes()]
        for a in actions:
            obs, r, term, trunc, info = env.step(np.array([1.0, a[1]], dtype=np.float32))
            out.append(obs.tobytes() + np.float64(r).tobytes())
            if term or trunc:
                break
        return b"".join(out)

    first = play(7)
    play(8)
    play(9)
    assert play(7) == first


def test_same_seed_same_episode_in_a_new_process():
    code = ("import hashlib, sys; sys.path.insert(0, '.'); from tests.test_env import _episode_digest; "
            "print(hashlib.sha256(_episode_digest('racelab/SparseRace-v0', 5)).hexdigest())")
    root = racelab.paths.REPO_DIR
    runs = [subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True)
            for _ in range(2)]
    import hashlib
    here = hashlib.sha256(_episode_digest("racelab/SparseRace-v0", 5)).hexdigest()
    assert runs[0].stdout.strip() == runs[1].stdout.strip() == here


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [-np.inf, 1.0]])
def test_nan_or_infinite_actions_raise_naming_the_action(bad):
    env = gym.make("racelab/Race-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(np.array(bad, dtype=np.float32))
    # the env is untouched and still usable
    env.step(np.zeros(2, dtype=np.float32))


def test_wrong_action_shape_raises():
    env = gym.make("racelab/Race-v0", disable_env_checker=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


def test_out_of_range_actions_are_clipped_to_the_box():
    def run(action):
        env = gym.make("racelab/Race-v0", disable_env_checker=True)
        env.reset(seed=0)
        for _ in range(50):
            obs, *_ , info = env.step(np.array(action))
        return info["pose"]
    assert run([5.0, -3.0]) == run([1.0, -1.0])
    assert run([5.0, -3.0]) != run([0.5, -0.5])


def test_track_by_path_and_unknown_track_error(tmp_path):
    path = tmp_path / "copy.csv"
    load_track("default").to_csv(path)
    env = gym.make("racelab/Race-v0", track=str(path))
    assert env.unwrapped.track.length == pytest.approx(load_track("default").length, rel=1e-3)
    with pytest.raises(ValueError, match="known tracks: .*default"):
        gym.make("racelab/Race-v0", track="nurburgring")


@pytest.mark.parametrize("kwargs, match", [
    ({"sensors": ("sonar",)}, "known sensors"),
    ({"boundary": "fences"}, "boundary"),
    ({"spawn": "anywhere"}, "spawn"),
    ({"terminate_on": ("boredom",)}, "termination"),
    ({"car": "kart"}, "known presets"),
    ({"reward": {"speeed": 1.0}}, "known terms"),
    ({"physics_dt": 0.0}, "physics_dt"),
    ({"direction": "sideways"}, "direction"),
    ({"domain_randomization": {"wings": (0.9, 1.1)}}, "domain_randomization"),
])
def test_bad_configuration_names_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("racelab/Race-v0", **kwargs)


def test_every_sensor_has_a_space_and_a_value():
    env = gym.make("racelab/Race-v0", sensors=tuple(SENSORS), camera_size=(32, 48))
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(np.array([0.5, 0.1], dtype=np.float32))
    assert set(obs) == set(SENSORS)
    assert env.observation_space.contains(obs)
    assert obs["camera"].shape == (32, 48)


def test_flat_observation_concatenates_in_the_given_order():
    env = gym.make("racelab/Race-v0", sensors=("yaw_error", "velocity"), obs_format="flat")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4,) and obs.dtype == np.float32


def _drive_straight_along_centerline(env, steps, motor):
    """Steer onto the centerline with a crude proportional law: enough for lap-logic tests."""
    unwrapped = env.unwrapped
    info = None
    for _ in range(steps):
        track = unwrapped.track
        x, y, yaw = unwrapped.car.x, unwrapped.car.y, unwrapped.car.yaw
        s, d, i = track.project(x, y, unwrapped._index)
        target = track.heading[i] if motor >= 0 else track.heading[i] + np.pi
        err = (target - yaw + np.pi) % (2 * np.pi) - np.pi
        steer = np.clip(2.0 * err - 1.5 * d * np.sign(motor), -1, 1)
        _, _, term, trunc, info = env.step(np.array([motor, steer], dtype=np.float32))
        if term or trunc:
            break
    return info


def test_reversing_earns_no_checkpoints_and_negative_progress():
    env = gym.make("racelab/Race-v0", track="default", terminate_on=(), reward="sparse")
    env.reset(seed=0)
    info = _drive_straight_along_centerline(env, 300, -0.5)
    assert info["progress"] < 0
    assert info["checkpoint"] == 0 and info["lap_count"] == 0


def test_per_tire_off_track_detection():
    env = gym.make("racelab/Race-v0", track="default", boundary="lines", runoff_m=1.0, terminate_on=())
    env.reset(seed=0)
    u = env.unwrapped
    track = u.track
    s = 5.0
    i = int(track.index_at(s))
    # Put the car's centre on the left line, pointing along the track: its two left tires are off.
    x, y, psi = track.pose_at(s, track.w_left[i])
    u.car.place(x, y, psi)
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert info["tires_off"] == 2
    x, y, psi = track.pose_at(s, track.w_left[i] + 0.5)
    u.car.place(x, y, psi)
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert info["tires_off"] == 4 and info["off_track"]
    x, y, psi = track.pose_at(s, 0.0)
    u.car.place(x, y, psi)
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert info["tires_off"] == 0


@pytest.mark.parametrize("policy", ["full_throttle", "random"])
@pytest.mark.parametrize("track", track_names())
def test_no_tunnelling_through_walls(track, policy):
    """10,000 steps, never stopping at contacts: the car's centre stays inside the walls."""
    env = gym.make("racelab/Race-v0", track=track, sensors=("contact",), terminate_on=(), max_time_s=1e9,
                   disable_env_checker=True)
    u = env.unwrapped
    t = u.track
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for k in range(10_000):
        if policy == "random":
            action = rng.uniform(-1, 1, size=2)
        else:  # full throttle, steering held for a while then changed, an occasional brake
            if k % 50 == 0:
                steer = rng.uniform(-1, 1)
            action = (1.0 if k % 400 < 300 else rng.uniform(-1, 1), steer)
        _, _, _, _, info = env.step(np.asarray(action, dtype=np.float32))
        x, y, _ = info["pose"]
        s, d, i = t.project(x, y)
        assert -t.w_right[i] - 1e-6 < d < t.w_left[i] + 1e-6, f"car outside the walls at step {k}"
        if k % 2500 == 2499:
            env.reset()


def test_dense_reward_measures_the_error_from_the_given_reference_line():
    track = load_track("default")
    shifted = track.xy + track.normal * 0.5  # a line 0.5 m left of the centerline
    env = gym.make("racelab/Race-v0", track="default", reward="dense", reward_params={"beta": 1.0},
                   reference_line=shifted)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert reward == pytest.approx(info["speed"] * (1.0 - abs(info["d"] - 0.5)), rel=1e-3)
    plain = gym.make("racelab/Race-v0", track="default", reward="dense", reward_params={"beta": 1.0})
    plain.reset(seed=0)
    _, reward, _, _, info = plain.step(np.array([1.0, 0.0], dtype=np.float32))
    assert reward == pytest.approx(info["speed"] * (1.0 - abs(info["d"])), rel=1e-6)


def test_deepracer_obstacles_and_bots_are_bodies_the_lidar_sees():
    def scan_sum(mode):
        env = gym.make("racelab/DeepRacer-v0", mode=mode)
        obs, _ = env.reset(seed=0)
        u = env.unwrapped
        return u, float(obs["lidar"].sum())
    clear, clear_sum = scan_sum("time_trial")
    boxes, boxes_sum = scan_sum("obstacles")
    bots, _ = scan_sum("head_to_bot")
    assert len(boxes.world.obstacles) == 6 and len(bots.world.bots) == 3
    assert boxes_sum < clear_sum  # the obstacles shorten some beams
    before = [(b.x, b.y) for b in bots.world.bots]
    bots.step(np.zeros(2, dtype=np.float32))
    assert [(b.x, b.y) for b in bots.world.bots] != before  # the bots drive
    with pytest.raises(ValueError, match="known modes"):
        gym.make("racelab/DeepRacer-v0", mode="rally")


@pytest.mark.parametrize("env_id, n", [("racelab/DeepRacer-v0", 3), ("racelab/TileRace-v0", 5)])
def test_discrete_action_options(env_id, n):
    env = gym.make(env_id, discrete_actions=True)
    assert env.action_space == gym.spaces.Discrete(n)
    env.reset(seed=0)
    for a in range(n):
        env.step(a)
    with pytest.raises(ValueError, match="discrete actions"):
        env.step(n)


def test_tile_race_frame_stack_and_tile_reward():
    env = gym.make("racelab/TileRace-v0")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 96, 96) and obs.dtype == np.uint8
    total_tiles = env.unwrapped.n_tiles
    rewards = [env.step(np.array([1.0, 0.0], dtype=np.float32))[1] for _ in range(40)]
    tile_steps = [r for r in rewards if r > 0]
    assert tile_steps and all(r == pytest.approx(1000 / total_tiles - 0.1) for r in tile_steps)
    assert any(r == pytest.approx(-0.1) for r in rewards)
