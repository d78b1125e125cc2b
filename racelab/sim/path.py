"""A closed line as a path: arc length, nearest point (Frenet coordinates), interpolation.

The track's centreline, a racing line, any reference that pure pursuit or MPC follows: each
is a closed polyline p_0 ... p_{n-1} (the loop closes from p_{n-1} back to p_0). They all need
the same queries, so they live here once:

- **arc length**: s_0 = 0, s_{i+1} = s_i + |p_{i+1} - p_i|; the lap length L adds the
  closing segment |p_0 - p_{n-1}|. Points need not be equally spaced.
- **nearest point** of the car q: on segment i, with e_i = p_{i+1} - p_i,
  t = clip((q - p_i) . e_i / |e_i|^2, 0, 1) and the foot point p_i + t e_i; the segment
  with the closest foot point gives the progress s = s_i + t |e_i| and the signed lateral
  offset d = +-|q - foot|, positive when (e_i / |e_i|) x (q - foot) > 0, i.e. to the left of the direction of travel:
  (s, d) are the Frenet coordinates of q.
- **interpolation** of any per-point quantity (position, speed, ...) at a progress s,
  linearly between the two points around it, wrapping at the end of the lap;
- **angle wrapping** to [-pi, pi), for headings and differences of headings.

Searching all n segments costs O(n) per call. Between two control steps the car moves a
few centimetres, so after the first call we search only a window around the previous
answer; if the answer lands on the window's edge the car has jumped (a reset, a spawn)
and we search the whole loop again.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# Half-width of the local search window, in metres of line either side of the last index.
SEARCH_WINDOW_M = 3.0


def ring_segments(ring: np.ndarray) -> np.ndarray:
    """(n, 4) segments [x0, y0, x1, y1] joining consecutive points of a closed ring."""
    return np.hstack([ring, np.roll(ring, -1, axis=0)])


def wrap_angle(angle):
    """An angle (rad; a float or an array) wrapped to [-pi, pi): headings and their differences."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def nearest_segment(xy, seg_len, s, px, py, start, count):
    """Nearest foot point on `count` segments of the closed polyline from `start`: (s, d, segment)."""
    n = xy.shape[0]
    best_d2 = np.inf
    best_i = 0
    best_t = 0.0
    for k in range(count):
        i = (start + k) % n
        j = (i + 1) % n
        ex, ey = xy[j, 0] - xy[i, 0], xy[j, 1] - xy[i, 1]
        t = ((px - xy[i, 0]) * ex + (py - xy[i, 1]) * ey) / (seg_len[i] * seg_len[i])
        t = min(1.0, max(0.0, t))
        dx, dy = xy[i, 0] + t * ex - px, xy[i, 1] + t * ey - py
        d2 = dx * dx + dy * dy
        if d2 < best_d2:
            best_d2, best_i, best_t = d2, i, t
    j = (best_i + 1) % n
    ex, ey = (xy[j, 0] - xy[best_i, 0]) / seg_len[best_i], (xy[j, 1] - xy[best_i, 1]) / seg_len[best_i]
    rx = px - (xy[best_i, 0] + best_t * ex * seg_len[best_i])
    ry = py - (xy[best_i, 1] + best_t * ey * seg_len[best_i])
    # |d| is the distance to the foot point; its sign says which side. (At a corner both segments
    # share the foot point, and the plain cross product would differ between them.)
    return s[best_i] + best_t * seg_len[best_i], math.copysign(math.hypot(rx, ry), ex * ry - ey * rx), best_i


class ClosedPath:
    """A closed polyline with arc length, nearest-point search and interpolation."""

    def __init__(self, xy: np.ndarray):
        self.xy = np.ascontiguousarray(xy, dtype=np.float64)
        if self.xy.ndim != 2 or self.xy.shape[1] != 2 or len(self.xy) < 3:
            raise ValueError(f"a closed path needs (n >= 3, 2) points, got shape {self.xy.shape}")
        self.segment_length = np.hypot(*(np.roll(self.xy, -1, axis=0) - self.xy).T)
        if np.any(self.segment_length <= 0):
            raise ValueError(f"path point {int(np.argmin(self.segment_length))} repeats the next one")
        self.s = np.concatenate([[0.0], np.cumsum(self.segment_length[:-1])])
        self.length = float(self.s[-1] + self.segment_length[-1])
        self.window = int(math.ceil(SEARCH_WINDOW_M / self.segment_length.min())) + 2  # segments either side

    def project(self, x: float, y: float, hint: int = -1) -> tuple[float, float, int]:
        """Frenet coordinates (s, d) of a point and the segment index; `hint` (a previous index) searches locally."""
        n = len(self.xy)
        if 0 <= hint and 2 * self.window + 1 < n:
            start = hint - self.window
            s, d, index = nearest_segment(self.xy, self.segment_length, self.s, x, y, start, 2 * self.window + 1)
            if index not in (start % n, (start + 2 * self.window) % n):
                return s, d, index
        return nearest_segment(self.xy, self.segment_length, self.s, x, y, 0, n)

    def interpolate(self, values: np.ndarray, s):
        """`values` (one row per point, shape (n,) or (n, k)) linearly interpolated at progress s (wraps)."""
        s = np.mod(s, self.length)
        i = np.searchsorted(self.s, s, side="right") - 1
        t = (s - self.s[i]) / self.segment_length[i]
        j = (i + 1) % len(self.s)
        if values.ndim > 1:
            t = np.expand_dims(t, -1)
        return values[i] + (values[j] - values[i]) * t

    def point_at(self, s):
        """World position(s) (x, y) at progress s."""
        return self.interpolate(self.xy, s)


def frenet_coordinates(xy: np.ndarray, x: float, y: float) -> tuple[float, float]:
    """Frenet coordinates (s, d) of the point (x, y) relative to the closed polyline `xy` (n, 2)."""
    s, d, _ = ClosedPath(xy).project(float(x), float(y))
    return s, d
