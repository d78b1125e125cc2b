"""Drive a track with a classical controller: the policies behind `quickstart` and `drive`.

Each controller reads only what a real car has: Follow the Gap the lidar scan (the
observation), pure pursuit and MPC the pose, speed and steering angle (a localisation
estimate, here `info`) and the map (the track, or a racing line computed from it).
"""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

import racelab  # noqa: F401  (registers the ids)
from racelab.control import (MPC, CONTROLLERS, FollowTheGap, PurePursuit, SpeedLimits, centerline,
                             minimum_curvature_line, to_action)
from racelab.rollout import Episode, rollout
from racelab.vehicle import G, VehicleParams

LINES = ("center", "race")
SAFETY_MARGIN_M = 0.15  # racing line: clearance beyond half the car's width


def speed_limits(car: VehicleParams) -> SpeedLimits:
    """A speed profile the car can follow with grip to spare (60 % of mu g in corners)."""
    grip = car.mu * G
    return SpeedLimits(v_max=min(car.v_max, 10.0), a_lat_max=0.6 * grip, a_long_max=0.4 * grip,
                       a_brake_max=0.6 * grip)


def reference_line(track, car: VehicleParams, line: str = "center"):
    if line not in LINES:
        raise ValueError(f"unknown line {line!r}; valid lines: {', '.join(LINES)}")
    limits = speed_limits(car)
    if line == "center":
        return centerline(track, limits)
    return minimum_curvature_line(track, margin=0.5 * car.width + SAFETY_MARGIN_M, limits=limits)


def controller_policy(name: str, env: gym.Env, line: str = "center"):
    """A `policy(obs, info) -> action` that drives `env` with controller `name`."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; valid names: {', '.join(CONTROLLERS)}")
    base = env.unwrapped
    car = base.car_params
    if name == "ftg":
        if "lidar" not in base.sensors:
            raise ValueError("Follow the Gap needs the 'lidar' sensor in the observation")
        ftg = FollowTheGap(base.lidar.angles, base.lidar.max_range, bubble_radius_m=car.width,
                           max_steer=car.max_steer)
        scale = base.lidar.max_range if base.lidar_normalize else 1.0

        def policy(obs, info):
            scan = obs["lidar"] if isinstance(obs, dict) else obs
            target, steering = ftg.action(np.asarray(scan) * scale)
            return to_action(target, steering, info["speed"], car.max_steer)
        return policy

    ref = reference_line(base.track, car, line)
    if name == "pure_pursuit":
        controller = PurePursuit(ref.xy, ref.vx, wheelbase=car.wheelbase, max_steer=car.max_steer)
    else:
        controller = MPC(ref, wheelbase=car.wheelbase, max_steer=car.max_steer, max_steer_rate=car.max_steer_rate,
                         a_min=-speed_limits(car).a_brake_max, a_max=speed_limits(car).a_long_max,
                         v_max=speed_limits(car).v_max, dt=base.dt)

    def policy(obs, info):
        x, y, yaw = info["pose"]
        if info["time"] == 0.0:  # a new episode: the car may have been placed anywhere
            controller.reset()
        # Both controllers use the rear axle as the car's reference point.
        rear_x, rear_y = x - car.lr * math.cos(yaw), y - car.lr * math.sin(yaw)
        if name == "pure_pursuit":
            target, steering = controller.action(rear_x, rear_y, yaw, info["speed"])
        else:
            target, steering = controller.action(rear_x, rear_y, yaw, info["speed"], info["steering"])
        return to_action(target, steering, info["speed"], car.max_steer)
    return policy


def make_drive_env(track, env_id: str = "racelab/F1Tenth-v0", **kwargs) -> gym.Env:
    """The paper-001 setup (walls, 1080-beam lidar) on `track`, one lap, a generous time limit."""
    return gym.make(env_id, track=track, max_time_s=kwargs.pop("max_time_s", 180.0), **kwargs)


def drive(controller: str, track, line: str = "center", episodes: int = 1, seed: int = 0,
          env_id: str = "racelab/F1Tenth-v0", **env_kwargs) -> list[Episode]:
    env = make_drive_env(track, env_id, **env_kwargs)
    policy = controller_policy(controller, env, line)
    runs = [rollout(env, policy, seed=seed + k) for k in range(episodes)]
    env.close()
    return runs


def summarise(track_name: str, controller: str, line: str, runs: list[Episode]) -> dict:
    laps = [r.lap_time for r in runs if r.completed]
    return {
        "track": track_name, "controller": controller, "line": line if controller != "ftg" else None,
        "completion_rate": len(laps) / len(runs),
        "mean_lap_time_s": float(np.mean(laps)) if laps else None,
        "min_lap_time_s": float(np.min(laps)) if laps else None,
        "max_lap_time_s": float(np.max(laps)) if laps else None,
        "mean_progress": float(np.mean([min(r.progress, 1.0) for r in runs])),
        "episodes": [r.summary() for r in runs],
    }
