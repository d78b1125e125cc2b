"""Drive a track with a classical controller: the policies behind `quickstart` and `drive`.

Each controller reads only what a real car has: Follow the Gap the lidar scan (the
observation), pure pursuit and MPC the pose, speed and steering angle (a localisation
estimate, here `info`) and the map (the track, or a racing line computed from it).
"""
from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np

import racelab  # noqa: F401  (registers the ids)
from racelab.control import (MPC, CONTROLLERS, FollowTheGap, PurePursuit, SpeedLimits, centerline,
                             minimum_curvature_line, to_action)
from racelab.sim.path import ClosedPath
from racelab.rollout import Episode, rollout
from racelab.control.racing_line import PointOffTrack, line_through, within_margin
from racelab.sim.track import TrackFileError, load_track, read_raceline_csv
from racelab.sim.vehicle import G, VehicleParams

LINES = ("center", "race")
DEEPRACER_TRACKS = ("reinvent2019_wide", "reinvent2019_track", "new_york")
SAFETY_MARGIN_M = 0.3  # racing line: clearance beyond half the car's width
MPC_MIN_DT_S = 0.04


def speed_limits(car: VehicleParams) -> SpeedLimits:
    """A speed profile the car can follow with grip to spare: half of mu g in corners.

    The controllers plan with a kinematic model; the simulated tires slip (about 0.1 rad at
    half of mu g), so a kinematic tracker runs wide when asked for more."""
    grip = car.mu * G
    return SpeedLimits(v_max=min(car.v_max, 10.0), a_lat_max=0.5 * grip, a_long_max=0.4 * grip,
                       a_brake_max=0.6 * grip)


def reference_line(track, car: VehicleParams, line: str = "center"):
    """The line a controller follows: "center", "race" (racelab's minimum-curvature line) or the
    path of a raceline CSV (F1TENTH / TUM format, e.g. the racetrack database's own) drawn toward the
    centerline just enough to keep `line_margin` (`within_margin`), each with racelab's speed
    profile for `car`."""
    if line not in LINES and not is_line_file(line):
        raise ValueError(f"unknown line {line!r}; valid lines: {', '.join(LINES)} or a raceline CSV path")
    limits = speed_limits(car)
    if line == "center":
        return centerline(track, limits)
    if is_line_file(line):
        # A file's line keeps the clearance racelab's own keeps: the database's racelines pass within
        # about 0.17 m of the edge, a hair beyond the car's half width, closer than pure pursuit tracks.
        table, rows = read_raceline_csv(line)
        try:
            xy = within_margin(track, table[:, 1:3], line_margin(track, car))
        except PointOffTrack as exc:
            raise TrackFileError(str(line), str(exc), rows[exc.index]) from None
        return line_through(xy, limits, name=Path(line).stem)
    return minimum_curvature_line(track, margin=line_margin(track, car), limits=limits)


def line_margin(track, car: VehicleParams) -> float:
    """A racing line's clearance from both edges: half the car's width and SAFETY_MARGIN_M, or half
    the free room on tracks too narrow for that."""
    free = 0.5 * (track.min_width - car.width)
    return 0.5 * car.width + min(SAFETY_MARGIN_M, 0.5 * free)


def is_line_file(line: str) -> bool:
    """Whether `line` names a raceline file rather than one of LINES."""
    return line not in LINES and (str(line).lower().endswith(".csv") or Path(line).exists())


def controller_policy(name: str, env: gym.Env, line: str = "center"):
    """A `policy(obs, info) -> action` that drives `env` with controller `name`, and the line it follows.

    The line is None for Follow the Gap (it follows no line)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; valid names: {', '.join(CONTROLLERS)}")
    base = env.unwrapped
    car = base.car_params
    limits = speed_limits(car)
    # MPC plans in steps of at least 0.04 s (25 Hz, paper 000); its target speed is one such step
    # ahead, so the speed servo gets the gain that reaches it within that step.
    mpc_dt = max(base.dt, MPC_MIN_DT_S)
    gain = 1.0 / (limits.a_long_max * mpc_dt) if name == "mpc" else 1.0

    def command(target_speed, steering, speed):
        if car.speed_command:  # the car's motor takes a target speed itself (DeepRacer): no servo
            return to_action(target_speed, steering, 0.0, car.max_steer, gain=1.0 / car.v_max)
        return to_action(target_speed, steering, speed, car.max_steer, gain)

    if name == "ftg":
        if "lidar" not in base.sensors:
            raise ValueError("Follow the Gap needs the 'lidar' sensor in the observation")
        # A bubble of 1.5 car widths keeps Follow the Gap off the inside walls it otherwise clips.
        # Under a speed limit it may drive up to the limit, as every other controller may.
        top = {} if base.config["speed_limit_mps"] is None else {"v_max": car.v_max}
        # A pooled scan (lidar_pool) has one beam per group of adjacent beams, at the group's mean angle.
        angles = base.lidar.angles.reshape(-1, base.lidar_pool).mean(axis=1)
        ftg = FollowTheGap(angles, base.lidar.max_range, bubble_radius_m=1.5 * car.width,
                           max_steer=car.max_steer, **top)
        def policy(obs, info):
            scan = obs["lidar"] if isinstance(obs, dict) else obs
            if base.lidar_normalize:  # Follow the Gap works in metres
                scan = scan * base.lidar.max_range
            target, steering = ftg.action(scan)
            return command(target, steering, info["speed"])
        policy.controller = ftg
        return policy, None

    ref = reference_line(base.track, car, line)
    if name == "pure_pursuit":
        controller = PurePursuit(ref.xy, ref.vx, wheelbase=car.wheelbase, max_steer=car.max_steer)
    else:
        controller = MPC(ref, wheelbase=car.wheelbase, max_steer=car.max_steer, max_steer_rate=car.max_steer_rate,
                         a_min=-limits.a_brake_max, a_max=limits.a_long_max, v_max=limits.v_max, dt=mpc_dt)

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
        return command(target, steering, info["speed"])
    policy.controller = controller
    return policy, ref


def make_drive_env(track, env_id: str = "racelab/F1Tenth-v0", **kwargs) -> gym.Env:
    """The paper-001 setup (walls, 1080-beam lidar) on `track`, one lap, a generous time limit."""
    return gym.make(env_id, track=track, max_time_s=kwargs.pop("max_time_s", 180.0), **kwargs)


def drive(controller: str, track, line: str = "center", episodes: int = 1, seed: int = 0, spawn: str = "start",
          car: str | None = None, env_id: str = "racelab/F1Tenth-v0", env_kwargs: dict | None = None) -> list[Episode]:
    """Run `episodes` laps. Each starts at rest on the controller's own line (the centerline for
    Follow the Gap), at the start line or, with spawn="random", at a random place drawn from `seed`.
    `env_kwargs`: further env arguments, e.g. ``{"speed_limit_mps": 5.0}``."""
    if spawn not in ("start", "random"):
        raise ValueError(f"spawn must be 'start' or 'random', got {spawn!r}")
    env_kwargs = env_kwargs or {}
    taken = sorted({"track", "car", "spawn"} & set(env_kwargs))
    if taken:
        raise ValueError(f"env arguments {', '.join(taken)} have their own options here (--track, --car, --spawn)")
    track = load_track(track)
    env = make_drive_env(track, env_id, car=car or default_car(track), **env_kwargs)
    policy, ref = controller_policy(controller, env, line)
    rng = np.random.default_rng(seed)
    line_path = ClosedPath(ref.xy) if ref is not None else None
    runs = []
    for k in range(episodes):
        s0 = float(rng.uniform(0.0, track.length)) if spawn == "random" else 0.0
        d0 = 0.0
        if line_path is not None:  # the line's lateral offset from the centerline there
            x, y, _ = track.pose_at(s0)
            d0 = track.project(*line_path.point_at(line_path.project(x, y)[0]))[1]
        runs.append(rollout(env, policy, seed=seed + k, options={"s": s0, "d": d0, "speed": 0.0}))
    env.close()
    return runs


def default_car(track) -> str:
    """The car a track was made for: the DeepRacer for paper 002's tracks, the F1TENTH car otherwise."""
    return "deepracer" if track.name in DEEPRACER_TRACKS else "f1tenth"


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
