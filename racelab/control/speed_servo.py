"""From a controller's command to the simulator's action.

Every controller in racelab.control answers with the same pair: a target speed (m/s) and
a steering angle (rad, positive turns left, as in f1tenth_gym). The simulator's action is
normalised instead: [motor, steering], both in [-1, 1], where motor > 0 accelerates and
motor < 0 brakes (then reverses). This module is the one place that converts:

    motor    = clip(gain * (v_target - v), -1, 1)     a proportional speed servo
    steering = clip(delta / delta_max, -1, 1)

With gain = 1 (per m/s), a speed error of 1 m/s or more asks for full throttle or full
brake; smaller errors ask for proportionally less.

`discrete_action` answers with one of CarRacing's five discrete actions instead (nothing, left,
right, gas, brake: one at a time, so a frame spent steering is a frame without gas). Each frame:
brake when more than `brake_margin` too fast; else steer towards the commanded wheel angle when
the wheel is more than half a frame's servo travel from it (the wheel then dithers around the
angle, as a driver's hands would on a keyboard); else gas when too slow; else nothing.
"""
from __future__ import annotations

import numpy as np

DEFAULT_SPEED_GAIN = 1.0  # motor command per m/s of speed error
NOTHING, LEFT, RIGHT, GAS, BRAKE = range(5)  # CarRacing's discrete actions (racelab's CARRACING*_ACTIONS)


def to_action(target_speed: float, steering_rad: float, speed: float, max_steer: float,
              gain: float = DEFAULT_SPEED_GAIN) -> np.ndarray:
    """The simulator action [motor, steering] (float32, both in [-1, 1]) for a speed and steering command."""
    motor = min(1.0, max(-1.0, gain * (target_speed - speed)))
    steering = min(1.0, max(-1.0, steering_rad / max_steer))
    return np.array((motor, steering), dtype=np.float32)


def discrete_action(target_speed: float, steering_rad: float, wheel_rad: float, speed: float,
                    servo_step_rad: float, brake_margin: float = 0.3) -> int:
    """One of CarRacing's five actions for a speed and steering command (see the module docstring);
    `wheel_rad` is the wheel's angle now (+ left), `servo_step_rad` how far it turns in one frame."""
    if speed > target_speed + brake_margin:
        return BRAKE
    if steering_rad - wheel_rad > 0.5 * servo_step_rad:
        return LEFT
    if steering_rad - wheel_rad < -0.5 * servo_step_rad:
        return RIGHT
    return GAS if speed < target_speed else NOTHING
