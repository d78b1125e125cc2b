"""Pure pursuit: steer along the circular arc that reaches a point on the line ahead.

Geometry (kinematic bicycle, reference point at the rear axle, wheelbase L). A car with
steering angle delta drives on a circle of radius R = L / tan(delta). Take a goal point
G on the reference line at distance l from the car, seen at angle alpha from the car's
heading. The circle through the car that is tangent to the heading and passes through G
has its chord of length l at angle alpha to the tangent, so l = 2 R sin(alpha), i.e.

    curvature 1/R = 2 sin(alpha) / l      and      delta = atan(2 L sin(alpha) / l).

A goal straight ahead (alpha = 0) gives delta = 0; a goal on a circle of radius R gives
exactly delta = atan(L / R).

The controller, each step (the F1TENTH course's pure pursuit, with a speed-scheduled
lookahead):

1. nearest point of the line (progress s), searched locally from the last step;
2. lookahead distance L_d = clip(L_min + k * v, L_min, L_max): a longer lookahead at speed
   steadies the car, a shorter one at low speed follows tight bends;
3. goal point G at progress s + L_d along the line; alpha = angle to G minus yaw, and
   l = |G - car| (equal to L_d on a straight);
4. delta from the law above, clipped to the steering limit (positive = left);
5. target speed: the line's speed profile at s.
"""
from __future__ import annotations

import math

import numpy as np

from racelab.sim.path import ClosedPath, wrap_angle


def pure_pursuit_steering(alpha: float, lookahead: float, wheelbase: float) -> float:
    """Steering angle of the arc to a goal at angle `alpha` (rad, + left) and distance `lookahead` (m)."""
    return math.atan2(2.0 * wheelbase * math.sin(alpha), lookahead)


class PurePursuit:
    """Pure pursuit on a closed line: `.action(x, y, yaw, speed) -> (target_speed, steering)`.

    (x, y) is the rear-axle point. Defaults suit the F1TENTH car (wheelbase 0.33 m, max
    steer 0.35 rad, paper 001 Table 3.4).
    """

    def __init__(self, line_xy: np.ndarray, speeds: np.ndarray, wheelbase: float = 0.33,
                 max_steer: float = 0.35, lookahead_min: float = 0.6, lookahead_gain: float = 0.12,
                 lookahead_max: float = 3.0):
        self.path = ClosedPath(line_xy)
        self.speeds = np.asarray(speeds, dtype=np.float64)
        if self.speeds.shape != (len(self.path.xy),):
            raise ValueError(f"need one speed per line point: {len(self.path.xy)} points, {self.speeds.shape} speeds")
        self.wheelbase = float(wheelbase)
        self.max_steer = float(max_steer)
        self.lookahead_min, self.lookahead_gain, self.lookahead_max = lookahead_min, lookahead_gain, lookahead_max
        self._index = -1  # last nearest segment; -1 = search the whole line

    def reset(self) -> None:
        """Forget the last position (call after the car is placed somewhere new)."""
        self._index = -1

    def action(self, x: float, y: float, yaw: float, speed: float) -> tuple[float, float]:
        s, _, self._index = self.path.project(x, y, self._index)
        lookahead = min(max(self.lookahead_min + self.lookahead_gain * speed, self.lookahead_min),
                        self.lookahead_max)
        goal_x, goal_y = self.path.point_at(s + lookahead)
        dx, dy = goal_x - x, goal_y - y
        alpha = wrap_angle(math.atan2(dy, dx) - yaw)
        steering = pure_pursuit_steering(alpha, math.hypot(dx, dy), self.wheelbase)
        steering = min(max(steering, -self.max_steer), self.max_steer)
        return float(self.path.interpolate(self.speeds, s)), steering
