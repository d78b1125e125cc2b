"""The sim-to-real proxy's env settings (`racelab.envs.real_car`, ``racelab/F1TenthReal-v0``): each
effect measured on its own, and every setting deterministic per seed."""
import math

import gymnasium as gym
import numpy as np
import pymunk
import pytest

import racelab  # noqa: F401
from racelab.envs.env import RaceEnv, validate_env_kwargs
from racelab.envs.real_car import ActionDelay, delay_steps, episode_value
from racelab.envs.setups import DOMAIN_RANDOMIZED, REAL_CAR
from racelab.sim.vehicle import F1TENTH, G
from racelab.sim.world import Car

OPEN_ROAD = dict(track="columbia", sensors=("lidar",), obs_format="flat", lidar_rays=36, action_repeat=4,
                 terminate_on=())


def test_action_delay_returns_the_command_of_k_steps_ago():
    delay = ActionDelay(2)
    assert [delay.push((float(t), 0.0)) for t in range(1, 5)] == [(0.0, 0.0), (0.0, 0.0), (1.0, 0.0), (2.0, 0.0)]
    assert ActionDelay(0).push((0.3, -0.2)) == (0.3, -0.2)
    assert delay_steps(0.04, 0.04) == 1 and delay_steps(0.04, 0.01) == 4 and delay_steps(0.0, 0.04) == 0


def _speeds(env, steps=12, seed=0):
    env.reset(seed=seed)
    return [env.step(np.array([1.0, 0.0]))[4]["speed"] for _ in range(steps)]


@pytest.mark.parametrize("k", [1, 3])
def test_delay_shifts_the_response_by_k_control_steps(k):
    nominal = _speeds(RaceEnv(**OPEN_ROAD))
    delayed = _speeds(RaceEnv(**OPEN_ROAD, action_delay_s=k * 0.04))
    assert np.allclose(delayed[:k], 0.0) and nominal[0] > 0.1
    assert np.allclose(delayed[k:], nominal[:-k])


def test_lidar_noise_has_the_stated_std():
    plain, noisy = (RaceEnv(**{**OPEN_ROAD, "lidar_rays": 1080}, lidar_noise_std=std) for std in (0.0, 0.05))
    clean, dirty = plain.reset(seed=0)[0], noisy.reset(seed=0)[0]
    inside = (clean > 0.5) & (clean < 9.5)  # away from the clipping at the range's ends
    assert np.std((dirty - clean)[inside]) == pytest.approx(0.05, rel=0.1)
    assert abs(np.mean((dirty - clean)[inside])) < 0.01


def _steady_lateral_acceleration(params, speed=3.0, seconds=3.0) -> float:
    """m/s^2: v * yaw rate in the last second of a full-lock turn held at `speed` in open space."""
    space = pymunk.Space()
    car = Car(space, params)
    car.place(0.0, 0.0, 0.0, speed)
    samples = []
    for t in range(int(seconds / 0.01)):
        car.apply_controls(max(-1.0, min(1.0, 2.0 * (speed - car.vx))), 1.0, 0.01)
        space.step(0.01)
        car.read_state()
        if t >= (seconds - 1.0) / 0.01:
            samples.append(math.hypot(car.vx, car.vy) * abs(car.yaw_rate))
    return float(np.mean(samples))


def test_friction_scale_lowers_the_grip_limited_cornering_speed():
    low, nominal = RaceEnv(track="columbia", friction_scale=0.6), RaceEnv(track="columbia")
    assert nominal.car_params.mu == F1TENTH.mu and low.car_params.mu == pytest.approx(0.6 * F1TENTH.mu)
    # Full lock at 3 m/s asks for about 10 m/s^2: the low-grip car slides at its friction limit.
    grip_low, grip_nominal = (_steady_lateral_acceleration(env.car_params) for env in (low, nominal))
    # (the motor holding the speed takes part of the friction circle)
    assert 0.8 * 0.6 * F1TENTH.mu * G < grip_low <= 1.05 * 0.6 * F1TENTH.mu * G
    # On a bend of radius R the car holds sqrt(a_lat R): about sqrt(0.6) of the nominal speed, or less.
    assert math.sqrt(grip_low) < 0.85 * math.sqrt(grip_nominal)


def test_ranges_are_drawn_per_episode_and_replayed_per_seed():
    env = RaceEnv(**OPEN_ROAD, lidar_noise_std=(0.0, 0.04), action_delay_s=(0.0, 0.12))
    draws = []
    for seed in (0, 1, 2, 0):
        obs, _ = env.reset(seed=seed)
        draws.append((env.lidar_noise_std, env.action_delay.steps, obs.tobytes()))
    assert draws[0] == draws[3] and len({d[:2] for d in draws}) == 3
    assert all(0.0 <= d[0] <= 0.04 and 0 <= d[1] <= 3 for d in draws)
    assert episode_value(0.5, None) == 0.5  # a fixed value draws nothing


def test_a_range_keeps_the_spawn_of_a_seed():
    spawn = [RaceEnv(**OPEN_ROAD, spawn="random", **extra).reset(seed=3)[1]["pose"]
             for extra in ({}, {"action_delay_s": (0.0, 0.1), "lidar_noise_std": (0.0, 0.1)})]
    assert spawn[0] == spawn[1]


@pytest.mark.parametrize("preset", [REAL_CAR, DOMAIN_RANDOMIZED])
def test_real_car_episodes_are_deterministic_per_seed(preset):
    def episode(seed):
        env = gym.make("racelab/F1Tenth-v0", lidar_pool=10, action_repeat=4, spawn="random", **preset)
        obs, _ = env.reset(seed=seed)
        trace = [obs]
        for t in range(30):
            obs, reward, terminated, truncated, _ = env.step(np.array([0.6, np.sin(t / 5)]))
            trace.append(np.append(obs, reward))
            if terminated or truncated:
                break
        return np.concatenate(trace)
    assert np.array_equal(episode(4), episode(4)) and not np.array_equal(episode(4), episode(5))


def test_the_real_car_id_applies_the_preset():
    env = gym.make("racelab/F1TenthReal-v0").unwrapped
    assert env.car_params.v_max == 3.0 and env.car_params.mu == pytest.approx(0.6 * F1TENTH.mu)
    assert env.config["lidar_noise_std"] == 0.02 and env.config["action_delay_s"] == 0.04
    env.reset(seed=0)
    assert env.action_delay.steps == 4  # 0.04 s at F1Tenth-v0's 100 Hz control


@pytest.mark.parametrize("bad", [{"friction_scale": 0}, {"friction_scale": "low"}, {"action_delay_s": 2.0},
                                 {"action_delay_s": (0.1, 0.0)}, {"lidar_noise_std": (0.1,)},
                                 {"lidar_noise_std": (-0.1, 0.1)}])
def test_bad_real_car_settings_are_refused_by_name(bad):
    (name,) = bad
    with pytest.raises(ValueError, match=name):
        validate_env_kwargs(bad)
