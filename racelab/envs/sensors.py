"""The sensors a `RaceEnv` observation is made of: one `Sensor` object each, registered by name.

A sensor has a name, a one-line description (units included), its Gymnasium space built from
the env's settings, and how it is read from the env after a step. `SENSORS` maps every name
to its sensor: adding a sensor is one `register(Sensor(...))` call here, and the help text,
the space and the reading cannot drift apart.

Every reading is a float32 vector except the camera's uint8 image.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from gymnasium import spaces

from racelab.named import Registry
from racelab.sim.lidar import pool_beams
from racelab.sim.path import wrap_angle


@dataclass(frozen=True)
class Sensor:
    name: str
    description: str
    space: Callable  # space(env) -> gymnasium.spaces.Box, from the env's settings
    read: Callable  # read(env) -> array-like of that space's shape, after reset or step


SENSORS: Registry = Registry("sensor")
register = SENSORS.register


def describe() -> str:
    """One line per sensor, 'name: description' (for docs and error messages)."""
    return "\n".join(f"{s.name}: {s.description}" for s in SENSORS.values())


def _box(n: int, low=-np.inf, high=np.inf) -> spaces.Box:
    return spaces.Box(low, high, shape=(n,), dtype=np.float32)


def _lidar_space(env) -> spaces.Box:
    lidar = env.lidar
    beams = lidar.angles.size // env.lidar_pool
    if env.lidar_normalize:
        return _box(beams, lidar.min_range / lidar.max_range, 1.0)
    return _box(beams, lidar.min_range, lidar.max_range)


def _read_lidar(env):
    car, lidar = env.car, env.lidar
    scan = lidar.scan(car.x, car.y, car.yaw, env.lidar_index, env.dynamic_segments(), out=env.scan_buffer)
    if env.lidar_noise_std > 0:
        scan = np.clip(scan + env.np_random.normal(0.0, env.lidar_noise_std, scan.shape),
                       lidar.min_range, lidar.max_range)
    if env.lidar_pool > 1:
        scan = pool_beams(scan, env.lidar_pool)
    return scan / lidar.max_range if env.lidar_normalize else scan


def _read_camera(env):
    car = env.car
    return env.camera.capture(car.x, car.y, car.yaw, env.world.other_boxes(exclude=car))


register(Sensor("lidar", "ranges of the lidar beams (m, or a share of the range when lidar_normalize), "
                "lidar_rays / lidar_pool beams over lidar_fov_deg (each the nearest of lidar_pool adjacent rays), "
                "counter-clockwise from the right",
                _lidar_space, _read_lidar))
register(Sensor("velocity", "body-frame [vx, vy, yaw rate] (m/s, m/s, rad/s)",
                lambda env: _box(3), lambda env: env.velocity))
register(Sensor("acceleration", "body-frame [ax, ay, yaw acceleration] over the last step (m/s^2, m/s^2, rad/s^2)",
                lambda env: _box(3), lambda env: env.acceleration))
register(Sensor("yaw_error", "heading minus the centerline tangent at the nearest point (rad), in (-pi, pi]",
                lambda env: _box(1, -np.pi, np.pi),
                lambda env: (wrap_angle(env.car.yaw - env.track.heading[env.track_index]),)))
register(Sensor("contact", "1 if the car touched a wall, an obstacle or another car during the last step, else 0",
                lambda env: _box(1, 0.0, 1.0), lambda env: (float(env.contact),)))
register(Sensor("curvature_preview", "centerline curvature (1/m) at preview_points points ahead, "
                "preview_spacing_m apart",
                lambda env: _box(env.preview_offsets.size),
                lambda env: env.track.interpolate(env.track.curvature, env.frenet_s + env.preview_offsets)))
register(Sensor("previous_action", "the last [motor, steering] action applied, in [-1, 1]^2 (zeros after reset)",
                lambda env: _box(2, -1.0, 1.0), lambda env: env.last_action))
register(Sensor("previous_steering", "the last steering command, in [-1, 1] (zero after reset)",
                lambda env: _box(1, -1.0, 1.0), lambda env: env.last_action[1:]))
register(Sensor("camera", "top-down grayscale image around the car, uint8 (height, width) = camera_size, "
                "camera_view_m wide, the car at camera_car_row of the height",
                lambda env: spaces.Box(0, 255, shape=tuple(env.camera_size), dtype=np.uint8), _read_camera))
