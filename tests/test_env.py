import ast
import inspect
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import racelab
from racelab.envs.env import (ARGUMENTS, MAX_PHYSICS_DT_S, RaceEnv, documented_arguments, max_physics_dt, top_speed,
                              validate_env_kwargs)
from racelab.envs.sensors import SENSORS, Sensor, register
from racelab.experiments.determinism import digest, episode_bytes
from racelab.sim.vehicle import DEEPRACER, F1TENTH, G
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


@pytest.mark.parametrize("env_id", ["racelab/F1Tenth-v0", "racelab/SparseRace-v0"])
def test_same_seed_same_episode_bit_for_bit(env_id):
    assert episode_bytes(env_id, 3) == episode_bytes(env_id, 3)
    assert episode_bytes(env_id, 3) != episode_bytes(env_id, 4)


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
    code = "from racelab.experiments.determinism import digest\nprint(digest('racelab/SparseRace-v0', 5))\n"
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
            for _ in range(2)]
    assert runs[0].stdout.strip() == runs[1].stdout.strip() == digest("racelab/SparseRace-v0", 5)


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
    # an episode that would never end, and factors that overflow the no-tunnelling bound
    ({"max_time_s": 1e12}, "max_time_s=.* more than 1,000,000"),
    ({"physics_dt": 1e-300}, "physics steps, more than 1,000,000"),
    ({"domain_randomization": {"v_max": (1e300, 1e300)}, "rolling_start_mps": (1e4, 1e4)}, "low <= high <= 100"),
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
        s, d, i = track.project(x, y, unwrapped.track_index)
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
    env = gym.make("racelab/Race-v0", track=track, sensors=("contact",), terminate_on=(), max_time_s=1e4,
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
    with pytest.raises(ValueError, match="DeepRacer argument mode=.rally. is not allowed: mode must be one of .time_trial."):
        gym.make("racelab/DeepRacer-v0", mode="rally")


def test_deepracer_v1_ends_a_reversed_episode_after_15_steps_of_falling_progress():
    """DeepRacer-v1's one change: a car that turns round, or circles, is stopped as AWS DeepRacer stops
    it; v0 pays the circle until its 180 s limit."""
    ends = {}
    for env_id in ("racelab/DeepRacer-v0", "racelab/DeepRacer-v1"):
        env = gym.make(env_id, discrete_actions=True)
        _, info = env.reset(seed=0)
        falling, previous = 0, info["progress"]
        for t in range(1, 4000):  # action 1: full left at 0.6 m/s, a circle on the spot
            _, _, terminated, truncated, info = env.step(1)
            falling = falling + 1 if info["progress"] < previous else 0
            previous = info["progress"]
            if terminated or truncated:
                break
        ends[env_id] = (t, terminated, info["reversed"], falling)
    assert ends["racelab/DeepRacer-v0"][:2] == (3000, False)  # truncated at 180 s of 0.06 s steps
    steps, terminated, reversed_, falling = ends["racelab/DeepRacer-v1"]
    assert terminated and reversed_ and falling == 15 and steps < 60
    forward = gym.make("racelab/DeepRacer-v1", discrete_actions=True)
    forward.reset(seed=0)
    for _ in range(200):  # straight ahead from the start line: progress never falls
        _, _, terminated, _, info = forward.step(0)
        assert not info["reversed"]
        if terminated:
            break
    with pytest.raises(ValueError, match="reverse_steps"):
        gym.make("racelab/DeepRacer-v1", reverse_steps=0)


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



def test_tile_race_frame_skip_sums_the_skipped_frames_rewards_and_stacks_every_nth_frame():
    """Paper 003's frame skip: one action plays 3 frames; the reward is their sum (action_repeat
    would compute one reward, a single -0.1, at the end of its physics steps)."""
    single, skipped = (gym.make("racelab/TileRace-v0", discrete_actions=True, frame_stack=2, frame_skip=k)
                       for k in (1, 3))
    single.reset(seed=0)
    obs, _ = skipped.reset(seed=0)
    frames, rewards = [], []
    for _ in range(45):
        frame, reward, *_ = single.step(3)  # gas
        frames.append(frame[-1])
        rewards.append(reward)
    for i in range(15):
        obs, reward, *_ = skipped.step(3)
        assert reward == pytest.approx(sum(rewards[3 * i:3 * i + 3]))
        assert np.array_equal(obs[-1], frames[3 * i + 2])
        assert i == 0 or np.array_equal(obs[0], frames[3 * i - 1])  # the stack holds every third frame
    assert sum(r > 0 for r in rewards) >= 2 and min(rewards) == pytest.approx(-0.1)
    assert skipped.unwrapped.steps == 45


def test_tile_race_brake_stops_the_car_and_never_reverses_it():
    """CarRacing's brake: tiles count in any direction, so a car that reverses can score backwards."""
    speeds = {}
    for reverse in (False, True):
        env = gym.make("racelab/TileRace-v0", discrete_actions=True, frame_skip=3, reverse=reverse)
        env.reset(seed=0)
        for _ in range(10):
            info = env.step(3)[4]  # gas
        assert info["velocity"][0] > 0.5
        for _ in range(60):
            info = env.step(4)[4]  # brake
        speeds[reverse] = info["velocity"][0]
    assert abs(speeds[False]) < 0.01 and speeds[True] < -4.0  # stopped, against reversing at ~5 m/s
    with pytest.raises(ValueError, match="reverse"):
        gym.make("racelab/TileRace-v0", reverse="no")


def test_tile_race_negative_reward_stop_truncates_a_run_of_negative_rewards():
    env = gym.make("racelab/TileRace-v0", discrete_actions=True, frame_stack=1, max_negative_steps=5)
    env.reset(seed=0)
    ends = [env.step(0)[2:] for _ in range(5)]  # standing still: only the -0.1 frame penalty
    assert [(terminated, truncated) for terminated, truncated, _ in ends] == [(False, False)] * 4 + [(False, True)]
    assert ends[-1][2]["negative_reward_stop"] is True
    with pytest.raises(RuntimeError, match="the episode has ended"):  # as any ended episode, until reset()
        env.step(0)
    env.reset(seed=0)  # the count starts again
    assert not env.step(0)[3]
    for bad in ({"frame_skip": 0}, {"max_negative_steps": -1}, {"frame_skip": 1.5}):
        with pytest.raises(ValueError, match=f"{next(iter(bad))}=.* must be an integer"):
            gym.make("racelab/TileRace-v0", **bad)


# ---------------------------------------------------------------------- arguments (issue 11)

@pytest.mark.parametrize("kwargs", [
    {"n_laps": 0}, {"runoff_m": -1}, {"max_tires_off": -1}, {"lidar_noise_std": float("nan")},
    {"lidar_noise_std": -1}, {"action_repeat": 2.7}, {"bots": -2}, {"rolling_start_mps": (-3, -1)},
    {"camera_size": (0, 0)}, {"obstacles": -1}, {"preview_points": -3}, {"physics_dt": 0.5},
    {"lidar_range": (5.0, 1.0)}, {"sensors": "lidar"}, {"lidar_normalize": 1}, {"bot_speed_mps": 50.0},
    {"lidar_pool": 7}, {"lidar_pool": 0}, {"speed_limit_mps": 0.0}, {"speed_limit_mps": "fast"},
    {"rolling_start_mps": (1.0, 30.0)}, {"camera_car_row": 1.5}, {"lidar_fov_deg": 0},
    {"reference_line": [[0, 0], [1, 1]]}, {"render_mode": "human"}, {"domain_randomization": {"name": (1, 1)}},
])
def test_settings_out_of_range_are_refused_naming_argument_value_and_range(kwargs):
    (name, value), = kwargs.items()
    with pytest.raises(ValueError, match=rf"RaceEnv argument {name}=.* is not allowed: .*(must|at most)"):
        RaceEnv(**kwargs)


def test_validate_env_kwargs_fills_the_defaults_and_normalises_json_values():
    config = validate_env_kwargs({"rolling_start_mps": [1, 2], "sensors": ["lidar"], "camera_size": [32, 48]})
    assert set(config) == set(inspect.signature(RaceEnv.__init__).parameters) - {"self"} == set(ARGUMENTS)
    assert config["rolling_start_mps"] == (1.0, 2.0) and config["sensors"] == ("lidar",)
    assert config["camera_size"] == (32, 48) and config["physics_dt"] == 0.01
    with pytest.raises(ValueError, match="unknown RaceEnv argument.*'speed'"):
        validate_env_kwargs({"speed": 3.0})


def test_tile_race_frame_stack_must_be_a_positive_integer():
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="frame_stack"):
            gym.make("racelab/TileRace-v0", frame_stack=bad)


@pytest.mark.parametrize("bad", [["0.5", "0.1"], [0.5 + 1j, 0.0], [True, False]])
def test_actions_that_are_not_two_real_numbers_raise(bad):
    env = RaceEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="two real numbers"):
        env.step(bad)
    env.step([0.5, 0.1])  # still usable


def test_reset_refuses_a_spawn_faster_than_the_top_speed():
    env = RaceEnv()
    with pytest.raises(ValueError, match="speed=1000000.0 m/s exceeds .* top speed 20"):
        env.reset(seed=0, options={"speed": 1e6})
    with pytest.raises(ValueError, match="reset option d=99"):
        env.reset(seed=0, options={"d": 99.0})
    env.reset(seed=0, options={"speed": F1TENTH.v_max})


def test_the_physics_dt_bound_follows_the_car_and_its_randomisation():
    bound = max_physics_dt(F1TENTH)
    v_step = F1TENTH.v_max + (F1TENTH.max_accel + F1TENTH.mu * G) * bound
    assert v_step * bound == pytest.approx(0.25)  # half the 0.5 m wall per physics step
    RaceEnv(physics_dt=bound)
    with pytest.raises(ValueError, match="physics_dt=.* at most 0.01235 s for the f1tenth car"):
        RaceEnv(physics_dt=1.01 * bound)
    assert max_physics_dt(F1TENTH, {"v_max": (0.9, 2.0)}) < bound
    assert max_physics_dt(DEEPRACER) == MAX_PHYSICS_DT_S  # slow car: the general cap


@pytest.mark.parametrize("car", ["f1tenth", "deepracer"])
@pytest.mark.parametrize("track", track_names())
def test_no_tunnelling_at_the_largest_accepted_physics_dt_and_spawn_speed(track, car):
    """Spawned at the top speed, full throttle, the steering changed every 50 steps, never
    stopping at contacts: the car's centre stays inside the walls and its speed within the
    bound the docstring derives."""
    params = RaceEnv(car=car).car_params
    dt, v_top = max_physics_dt(params), top_speed(params)
    env = RaceEnv(track=track, car=car, sensors=("contact",), terminate_on=(), max_time_s=1e4 * dt, physics_dt=dt)  # 10,000 steps
    t = env.track
    rng = np.random.default_rng(0)
    contacts, fastest = 0, 0.0
    for episode in range(2):
        env.reset(seed=episode, options={"speed": v_top, "s": float(rng.uniform(0, t.length))})
        for k in range(1000):
            if k % 50 == 0:
                steer = rng.uniform(-1, 1)
            _, _, _, _, info = env.step(np.array([1.0, steer], dtype=np.float32))
            s, d, i = t.project(*info["pose"][:2])
            assert -t.w_right[i] - 1e-6 < d < t.w_left[i] + 1e-6, f"car outside the walls at step {k}"
            contacts += info["contact"]
            fastest = max(fastest, info["speed"])
    assert contacts > 100  # it did hit the walls, many times
    assert fastest <= v_top + (params.max_accel + params.mu * G) * dt


# ---------------------------------------------------------------------- ended episodes

def test_stepping_an_ended_episode_raises_until_reset():
    env = gym.make("racelab/F1Tenth-v0", track="default")
    env.reset(seed=0)
    terminated = truncated = False
    for _ in range(2000):  # full throttle, wheel turned: into the wall
        _, _, terminated, truncated, info = env.step(np.array([1.0, 0.6], dtype=np.float32))
        if terminated or truncated:
            break
    assert terminated and info["contact"]
    for _ in range(3):
        with pytest.raises(RuntimeError, match="episode has ended .*terminated.*call reset"):
            env.step(np.zeros(2, dtype=np.float32))
    env.reset(seed=1)
    env.step(np.zeros(2, dtype=np.float32))
    short = RaceEnv(max_time_s=0.03)
    short.reset(seed=0)
    assert [short.step([0.0, 0.0])[3] for _ in range(3)] == [False, False, True]
    with pytest.raises(RuntimeError, match="truncated"):
        short.step([0.0, 0.0])


@pytest.mark.parametrize("vector", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_vector_envs_reset_ended_episodes_themselves(vector):
    envs = vector([lambda: gym.make("racelab/Race-v0", sensors=("velocity",), max_time_s=0.05)] * 2)
    envs.reset(seed=[1, 2])
    ended = 0
    for _ in range(30):
        _, _, terminated, truncated, _ = envs.step(np.tile([0.5, 0.0], (2, 1)).astype(np.float32))
        ended += int(np.sum(terminated | truncated))
    assert ended >= 8
    envs.close()


def test_sb3_learns_with_short_episodes_in_a_dummy_vec_env():
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    make = lambda: Monitor(RaceEnv(sensors=("velocity", "yaw_error"), obs_format="flat", max_time_s=0.3))  # noqa: E731
    sb3_check_env(make().unwrapped, warn=False)
    venv = DummyVecEnv([make, make])
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=384)
    assert model.num_timesteps >= 384
    assert len(model.ep_info_buffer) >= 10  # many episodes ended and were reset by the VecEnv


# ---------------------------------------------------------------------- docs and sensors

def test_docstring_arguments_table_lists_every_keyword_with_its_default():
    table = documented_arguments()
    parameters = {k: p.default for k, p in inspect.signature(RaceEnv.__init__).parameters.items() if k != "self"}
    assert list(table) == list(parameters) and set(table) == set(ARGUMENTS)
    for name, default in parameters.items():
        assert ast.literal_eval(table[name]["default"]) == default, name
        assert all(table[name].values()), name  # a type, a unit, a default and a meaning


def test_sensor_registry_gives_each_sensor_its_name_description_space_and_reading():
    doc = RaceEnv.__doc__
    table = doc[doc.index("| sensor | shape | meaning |"):doc.index("## Rewards")]
    assert [line.split("|")[1].strip() for line in table.strip().splitlines()[2:]] == list(SENSORS)
    for name, sensor in SENSORS.items():
        assert isinstance(sensor, Sensor) and sensor.name == name and len(sensor.description) > 10
    env = RaceEnv(sensors=("lidar", "curvature_preview"), lidar_rays=7, preview_points=4, lidar_range=(0.5, 5.0),
                  lidar_normalize=True)
    assert env.observation_space["lidar"] == gym.spaces.Box(0.1, 1.0, (7,), np.float32)
    assert env.observation_space["curvature_preview"].shape == (4,)
    with pytest.raises(ValueError, match="already registered"):
        register(SENSORS["lidar"])


def test_lidar_pool_keeps_the_nearest_reading_of_each_group_of_beams():
    full = RaceEnv(sensors=("lidar",), obs_format="flat", lidar_rays=1080)
    pooled = RaceEnv(sensors=("lidar",), obs_format="flat", lidar_rays=1080, lidar_pool=10, lidar_normalize=True)
    assert pooled.observation_space == gym.spaces.Box(0.006, 1.0, (108,), np.float32)
    for seed in (0, 3):
        raw, _ = full.reset(seed=seed)
        small, _ = pooled.reset(seed=seed)
        np.testing.assert_allclose(small, raw.reshape(108, 10).min(axis=1) / 10.0, rtol=1e-6)
        assert pooled.observation_space.contains(small)


def full_throttle_top_speed(**kwargs) -> float:
    """The fastest the car gets in 6 s of full throttle straight ahead on the default track."""
    env = RaceEnv(sensors=("velocity",), obs_format="flat", terminate_on=(), action_repeat=10, **kwargs)
    env.reset(seed=0)
    return max(env.step(np.array([1.0, 0.0], np.float32))[4]["speed"] for _ in range(60))


def test_speed_limit_caps_the_cars_top_speed_and_the_bounds_that_depend_on_it():
    assert full_throttle_top_speed() > 8.0
    # no motor force above the limit: at most one physics step's acceleration beyond it
    assert 2.8 < full_throttle_top_speed(speed_limit_mps=3.0) <= 3.0 + F1TENTH.max_accel * 0.01
    assert RaceEnv(speed_limit_mps=3.0).car_params.v_reverse == 3.0
    assert RaceEnv(car="deepracer", speed_limit_mps=3.0).car_params.v_max == 1.0  # a cap, not a boost
    with pytest.raises(ValueError, match="bot_speed_mps.*top speed 3"):
        RaceEnv(speed_limit_mps=3.0, bots=1, bot_speed_mps=4.0)


def test_a_new_sensor_is_one_registration():
    speed = Sensor("speed_test", "the car's speed (m/s)", lambda env: gym.spaces.Box(0.0, np.inf, (1,), np.float32),
                   lambda env: (float(np.hypot(*env.velocity[:2])),))
    register(speed)
    try:
        env = RaceEnv(sensors=("speed_test", "velocity"), obs_format="flat")
        obs, _ = env.reset(seed=0, options={"speed": 2.0})
        assert obs.shape == (4,) and obs[0] == pytest.approx(2.0)
    finally:
        del SENSORS["speed_test"]


def _random_direction_episode(env, seed, steps=40):
    obs, info = env.reset(seed=seed)
    out = [info["direction"].encode(), np.asarray(info["pose"]).tobytes()]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(np.array([0.6, 0.1], dtype=np.float32))
        out += [obs.tobytes(), np.float64(reward).tobytes()]
        if terminated or truncated:
            break
    return b"".join(out), info["direction"]


def test_random_direction_is_drawn_from_the_reset_seed_and_drives_the_reversed_track():
    env = gym.make("racelab/Race-v0", track="default", direction="random", spawn="random", sensors=("lidar",),
                   obs_format="flat", lidar_rays=36)
    episodes = {seed: _random_direction_episode(env, seed) for seed in range(12)}
    assert {direction for _, direction in episodes.values()} == {"forward", "reverse"}
    # the same seed replays the same direction and episode, after other episodes in the same env
    # and in a new env
    fresh = gym.make("racelab/Race-v0", track="default", direction="random", spawn="random", sensors=("lidar",),
                     obs_format="flat", lidar_rays=36)
    for seed in (11, 3, 0):
        assert _random_direction_episode(env, seed) == episodes[seed]
        assert _random_direction_episode(fresh, seed) == episodes[seed]
    # a reverse episode is on the reversed track: its centerline runs the other way round
    reverse_seed = next(seed for seed, (_, direction) in episodes.items() if direction == "reverse")
    env.reset(seed=reverse_seed)
    forward = load_track("default")
    assert env.unwrapped.track.clockwise != forward.clockwise
    assert env.unwrapped.track.length == pytest.approx(forward.length, rel=1e-3)


def test_random_direction_builds_each_direction_once():
    env = RaceEnv(track="default", direction="random", sensors=("lidar",), lidar_rays=36)
    worlds = {}
    for seed in range(10):
        env.reset(seed=seed)
        worlds.setdefault(env.direction, set()).add(id(env.world))
    assert set(worlds) == {"forward", "reverse"} and all(len(ids) == 1 for ids in worlds.values())


def test_fixed_directions_draw_nothing_so_their_episodes_are_unchanged():
    # "reverse" spawns where the seed's generator puts it, with no direction drawn before
    reverse = RaceEnv(track="default", direction="reverse", spawn="random", sensors=("lidar",), lidar_rays=36)
    reverse.reset(seed=5)
    rng = np.random.default_rng(5)  # Gymnasium seeds np_random with default_rng(seed)
    assert reverse.frenet_s == pytest.approx(float(rng.uniform(0.0, reverse.track.length)), abs=0.05)
    assert reverse.direction == "reverse"
