"""Follow the Gap: a reactive lidar controller (the baseline of paper 001, section 4.1.3).

Follow the Gap drives toward the largest free space it sees. It needs no map, no
localisation and no reference line: one lidar scan in, one command out. Paper 001 uses it
as the baseline for its RL agents, because it sees exactly what they see. This is the
variant taught in the F1TENTH course (safety bubble, widest gap, best point):

1. **Preprocess.** Keep the beams within the view (default +-90 degrees: a gap behind
   the car is no use), clip each range to [0, max_range] (no return counts as max_range)
   and optionally smooth with a moving average over neighbouring beams.
2. **Safety bubble.** The closest point p_c (range d_c, angle theta_c) is the most urgent
   obstacle. A ray at angle theta passes within r of it when
   d_c * sin|theta - theta_c| <= r, i.e. |theta - theta_c| <= asin(min(1, r / d_c)).
   Those beams are set to zero: the car (of half-width about r) cannot go that way.
3. **Widest gap.** The longest run of consecutive non-zero beams.
4. **Best point.** In that gap, the furthest beam (if several tie, e.g. all clipped at
   max_range, the middle one). Our choice: the furthest point, as in the F1TENTH lab. The
   paper's reference [2] aims at the gap's centre instead; the furthest point follows a
   corridor round a bend sooner, the centre keeps further from the gap's edges.
5. **Steer** to the best beam's angle, clipped to the steering limit (positive = left).
6. **Speed** from the free distance straight ahead, d_ahead = the shortest range within
   a small cone around the heading: v = clip(k * d_ahead, v_min, v_max). If no gap is
   left at all, stop.

Beam angles are measured counter-clockwise from the car's heading, in radians, in any
order and over any field of view (1080 beams over 270 degrees in paper 001, 21 over 200
degrees in paper 000, 64 over 360 degrees in paper 002).
"""
from __future__ import annotations

import numpy as np

from racelab.sim.path import wrap_angle


def preprocess(scan_m: np.ndarray, max_range: float, window: int = 1) -> np.ndarray:
    """Ranges clipped to [0, max_range] (no return -> max_range), moving average over `window` beams."""
    ranges = np.maximum(np.fmin(scan_m, max_range), 0.0)  # fmin also turns NaN into max_range
    if window <= 1:
        return ranges
    # Pad with the edge values so the first and last beams average over real readings only.
    half = window // 2
    padded = np.concatenate((np.full(half, ranges[0]), ranges, np.full(half, ranges[-1])))
    return np.convolve(padded, np.full(window, 1.0 / window), mode="valid")


def safety_bubble(ranges: np.ndarray, angles: np.ndarray, radius_m: float) -> np.ndarray:
    """A copy of `ranges` with zeros on every beam whose ray passes within `radius_m` of the closest point."""
    closest = int(np.argmin(ranges))
    half_width = np.arcsin(min(1.0, radius_m / max(ranges[closest], 1e-9)))
    bubbled = ranges.copy()
    bubbled[np.abs(angles - angles[closest]) <= half_width] = 0.0
    return bubbled


def widest_gap(ranges: np.ndarray) -> tuple[int, int]:
    """(start, stop) of the longest run of non-zero beams (stop exclusive); (0, 0) when every beam is zero."""
    free = np.concatenate(([False], ranges > 0.0, [False]))
    edges = np.flatnonzero(free[1:] != free[:-1])  # alternately the start and the stop of a run
    if edges.size == 0:
        return 0, 0
    starts, stops = edges[::2], edges[1::2]
    k = int(np.argmax(stops - starts))
    return int(starts[k]), int(stops[k])


def best_point(ranges: np.ndarray, start: int, stop: int) -> int:
    """Index of the furthest beam in ranges[start:stop]; the middle one if several tie."""
    gap = ranges[start:stop]
    furthest = np.flatnonzero(gap == gap.max())
    return start + int(furthest[len(furthest) // 2])


class FollowTheGap:
    """Follow the Gap on a lidar scan: `.action(scan_m) -> (target_speed_mps, steering_rad)`.

    Defaults suit the F1TENTH car (width 0.295 m, max steer 0.35 rad, paper 001 Table 3.4).
    """

    def __init__(self, angles: np.ndarray, max_range: float, bubble_radius_m: float = 0.3,
                 max_steer: float = 0.35, view_half_angle_rad: float = np.pi / 2,
                 smoothing_rad: float = 0.02, v_min: float = 1.0, v_max: float = 4.0,
                 speed_per_free_metre: float = 1.0, ahead_half_angle_rad: float = 0.1):
        angles = np.asarray(angles, dtype=np.float64)
        wrapped = wrap_angle(angles)
        view = np.flatnonzero(np.abs(wrapped) <= view_half_angle_rad)
        if view.size == 0:
            raise ValueError(f"no beam within the view of +-{view_half_angle_rad:.2f} rad")
        # Beams in the view, ordered right to left, so that neighbours in the array are neighbours in space.
        self._beams = view[np.argsort(wrapped[view])]
        self.angles = wrapped[self._beams]
        self.max_range = float(max_range)
        self.bubble_radius_m = float(bubble_radius_m)
        self.max_steer = float(max_steer)
        spacing = float(np.median(np.diff(self.angles))) if self.angles.size > 1 else np.inf
        self.smoothing_window = 2 * int(round(smoothing_rad / spacing / 2.0)) + 1  # odd, so it stays centred
        self.v_min, self.v_max = float(v_min), float(v_max)
        self.speed_per_free_metre = float(speed_per_free_metre)
        ahead = np.abs(self.angles) <= ahead_half_angle_rad
        self._ahead = ahead if ahead.any() else np.abs(self.angles) == np.abs(self.angles).min()

    def reset(self) -> None:
        """Nothing to forget: Follow the Gap reacts to the current scan only."""

    def action(self, scan_m: np.ndarray) -> tuple[float, float]:
        ranges = preprocess(np.asarray(scan_m)[self._beams], self.max_range, self.smoothing_window)
        free = safety_bubble(ranges, self.angles, self.bubble_radius_m)
        start, stop = widest_gap(free)
        if stop == start:
            return 0.0, 0.0
        target = best_point(free, start, stop)
        steering = min(max(float(self.angles[target]), -self.max_steer), self.max_steer)
        free_ahead = float(ranges[self._ahead].min())
        target_speed = min(max(self.speed_per_free_metre * free_ahead, self.v_min), self.v_max)
        return target_speed, steering
