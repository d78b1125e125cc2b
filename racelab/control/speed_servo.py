"""From a controller's command to the simulator's action.

Every controller in racelab.control answers with the same pair: a target speed (m/s) and
a steering angle (rad, positive turns left, as in f1tenth_gym). The simulator's action is
normalised instead: [motor, steering], both in [-1, 1], where motor > 0 accelerates and
motor < 0 brakes (then reverses). This module is the one place that converts:

    motor    = clip(gain * (v_target - v), -1, 1)     a proportional speed servo
    steering = clip(delta / delta_max, -1, 1)

With gain = 1 (per m/s), a speed error of 1 m/s or more asks for full throttle or full
brake; smaller errors ask for proportionally less.
"""
from __future__ import annotations

import numpy as np

DEFAULT_SPEED_GAIN = 1.0  # motor command per m/s of speed error


def to_action(target_speed: float, steering_rad: float, speed: float, max_steer: float,
              gain: float = DEFAULT_SPEED_GAIN) -> np.ndarray:
    """The simulator action [motor, steering] (float32, both in [-1, 1]) for a speed and steering command."""
    motor = min(1.0, max(-1.0, gain * (target_speed - speed)))
    steering = min(1.0, max(-1.0, steering_rad / max_steer))
    return np.array((motor, steering), dtype=np.float32)
