"""The racing line: a minimum-curvature path and a friction-limited speed profile.

**Minimum-curvature path** (the "minimum curvature" method of Heilmeier et al. 2019, as in
TUM's global_racetrajectory_optimization, here with finite differences in place of
splines). Every point of the line sits on the centreline's normal at that point:

    r_i = c_i + alpha_i n_i,        -(w_right_i - m) <= alpha_i <= (w_left_i - m),

and inside a turn |alpha_i| <= 0.8 / |kappa_i| (the normals of a hairpin tighter than the half
width cross at its centre of curvature: beyond it they would fold the line over),

with c_i the centreline points, n_i their unit left normals, alpha_i the lateral offset
(+ left) and m the margin (half the car's width plus a safety distance). A curve's
curvature is kappa = (x' y'' - y' x'') / |r'|^3. With the points indexed at a fixed step
h, the second derivative r''_i = (r_{i+1} - 2 r_i + r_{i-1}) / h^2 is linear in alpha;
the first derivative r'_i = (r_{i+1} - r_{i-1}) / (2h) is not (it sits in the
denominator too), so we freeze it at the current line r^(k):

    kappa(alpha) ~= M alpha + kappa_0,
    M        = diag(t_x) D2 diag(n_y) - diag(t_y) D2 diag(n_x),
    kappa_0  = diag(t_x) D2 c_y  - diag(t_y) D2 c_x,       t = r'^(k) / |r'^(k)|^3,

with D2 the periodic second-difference matrix. Minimising sum_i kappa_i^2 is then the
quadratic programme

    minimise  1/2 alpha^T (2 M^T M) alpha + (2 M^T kappa_0)^T alpha   subject to the bounds,

solved with OSQP. Its solution moves the line, so the tangents change: we re-linearise at
the new line and solve again (2-3 times is enough, as in the TUM "iterative QP").
A smaller total curvature lets the car carry more speed through the corners.

**Speed profile** (a forward-backward pass, as in TUM's velocity profile):

1. cornering limit: v_i <= sqrt(a_lat_max / |kappa_i|), and v_i <= v_max;
2. forward pass, accelerating out of each point with what the tyres have left after the
   cornering force a_y = v^2 kappa (friction ellipse):
   v_{i+1}^2 <= v_i^2 + 2 ds_i a_long_max sqrt(1 - (a_y,i / a_lat_max)^2);
3. backward pass, the same for braking into each point with a_brake_max;
4. the lap is a loop, so both passes run round it, starting at the slowest corner (whose
   speed no pass can change), and repeat until the profile no longer changes.

The longitudinal acceleration is then a_x,i = (v_{i+1}^2 - v_i^2) / (2 ds_i), and the lap
time t = sum_i 2 ds_i / (v_i + v_{i+1}) (exact for constant acceleration on each step).

**File format** (the F1TENTH / TUM raceline CSV, semicolon separated)::

    # s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2

In the file, psi follows the TUM convention: heading measured from the y axis ("north"),
counter-clockwise positive, in [-pi, pi). In memory `RacingLine.psi` is the usual racelab
heading from the x axis (like `Track.heading`): psi_file = psi - pi/2, wrapped.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import osqp
import scipy.sparse as sparse
from scipy.interpolate import CubicSpline
from numba import njit

from racelab.sim.path import wrap_angle
from racelab.sim.track import Track, read_raceline_csv

CSV_HEADER = "s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2"
MAX_QP_POINTS = 3000
LINE_WIDTH_M = 0.05  # the nominal width of a racing line built as a Track
INNER_RADIUS_SHARE = 0.8  # the line keeps inside a turn to at most this share of the centreline's radius


@dataclass(frozen=True)
class SpeedLimits:
    """What the car can do, for the speed profile. Defaults: the F1TENTH car, kept below its
    friction limit (mu g ~ 10 m/s^2) so that a tracking controller has grip to spare."""

    v_max: float = 8.0        # m/s
    a_lat_max: float = 6.0    # m/s^2, cornering
    a_long_max: float = 4.0   # m/s^2, accelerating
    a_brake_max: float = 6.0  # m/s^2, braking (a positive number)


@dataclass
class RacingLine:
    """A closed line with its speed profile, one row per point (F1TENTH raceline columns)."""

    s: np.ndarray      # progress along the line, m (starts at 0)
    xy: np.ndarray     # (n, 2) points, m
    psi: np.ndarray    # heading from the x axis, rad (counter-clockwise)
    kappa: np.ndarray  # curvature, 1/m (+ = left turn)
    vx: np.ndarray     # target speed, m/s
    ax: np.ndarray     # longitudinal acceleration along the profile, m/s^2

    @property
    def length(self) -> float:
        return float(self.s[-1] + self.step_lengths[-1])

    @property
    def step_lengths(self) -> np.ndarray:
        """ds_i from point i to point i + 1 (the last one closes the loop)."""
        return _step_lengths(self.s, self.xy)

    @property
    def lap_time(self) -> float:
        """Estimated lap time (s) when driving the speed profile exactly."""
        return float(np.sum(2.0 * self.step_lengths / (self.vx + np.roll(self.vx, -1))))

    def to_csv(self, path: str | Path) -> None:
        psi_from_north = wrap_angle(self.psi - np.pi / 2.0)
        table = np.column_stack([self.s, self.xy, psi_from_north, self.kappa, self.vx, self.ax])
        np.savetxt(path, table, fmt="%.6f", delimiter="; ", header=CSV_HEADER, comments="# ")

    @classmethod
    def from_csv(cls, path: str | Path) -> "RacingLine":
        """A raceline file as it is, its own speed profile included (errors name the file and line)."""
        table, _ = read_raceline_csv(path)
        s, x, y, psi_from_north, kappa, vx, ax = table.T
        return cls(s=s, xy=np.column_stack([x, y]), psi=wrap_angle(psi_from_north + np.pi / 2.0),
                   kappa=kappa, vx=vx, ax=ax)


def _step_lengths(s: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Steps of progress between consecutive points; the last step is the closing chord back to the start."""
    return np.append(np.diff(s), np.hypot(*(xy[0] - xy[-1])))


# ----------------------------------------------------------------------------- speed profile

@njit(cache=True)
def _accelerate_around(v, kappa, ds, a_max, a_lat_max, start):
    """One pass round the loop from `start`: v_{i+1}^2 <= v_i^2 + 2 ds_i a_max sqrt(1 - (v_i^2 kappa_i / a_lat_max)^2)."""
    n = v.shape[0]
    for k in range(n):
        i = (start + k) % n
        j = (i + 1) % n
        lateral_use = min(1.0, v[i] * v[i] * abs(kappa[i]) / a_lat_max)
        available = a_max * np.sqrt(1.0 - lateral_use * lateral_use)
        v[j] = min(v[j], np.sqrt(v[i] * v[i] + 2.0 * ds[i] * available))


def speed_profile(kappa: np.ndarray, ds, v_max: float, a_lat_max: float, a_long_max: float,
                  a_brake_max: float) -> np.ndarray:
    """Friction-limited speed (m/s) at each point of a closed line; ds is the step to the next point (scalar or (n,))."""
    kappa = np.asarray(kappa, dtype=np.float64)
    ds = np.broadcast_to(np.asarray(ds, dtype=np.float64), kappa.shape).copy()
    v = np.minimum(v_max, np.sqrt(a_lat_max / np.maximum(np.abs(kappa), 1e-12)))
    # Braking into point i is accelerating out of it on the loop driven backwards; there the
    # step from reversed point k to k + 1 is the original step ds[n - 2 - k].
    ds_backwards = np.roll(ds[::-1], -1)
    while True:
        previous = v.copy()
        _accelerate_around(v, kappa, ds, a_long_max, a_lat_max, int(np.argmin(v)))
        backwards = v[::-1].copy()
        _accelerate_around(backwards, kappa[::-1].copy(), ds_backwards, a_brake_max, a_lat_max,
                           int(np.argmin(backwards)))
        v = backwards[::-1].copy()
        if np.array_equal(v, previous):
            return v


def acceleration_profile(vx: np.ndarray, ds) -> np.ndarray:
    """Longitudinal acceleration a_i = (v_{i+1}^2 - v_i^2) / (2 ds_i) along a closed speed profile."""
    return (np.roll(vx, -1) ** 2 - vx ** 2) / (2.0 * np.asarray(ds, dtype=np.float64))


def _with_speed_profile(line: Track, limits: SpeedLimits) -> RacingLine:
    """The RacingLine of a track's own (resampled) centreline, with its speed profile."""
    ds = _step_lengths(line.s, line.xy)
    vx = speed_profile(line.curvature, ds, **asdict(limits))
    return RacingLine(s=line.s.copy(), xy=line.xy.copy(), psi=line.heading.copy(), kappa=line.curvature.copy(),
                      vx=vx, ax=acceleration_profile(vx, ds))


def centerline(track: Track, limits: SpeedLimits = SpeedLimits()) -> RacingLine:
    """The track's centreline as a RacingLine, with the same friction-limited speed profile."""
    return _with_speed_profile(track, limits)


class PointOffTrack(ValueError):
    """A point of a line that lies outside the track's edges (`index`: its row in the line)."""

    def __init__(self, index: int, message: str):
        self.index = index
        super().__init__(message)


def within_margin(track: Track, xy: np.ndarray, margin: float) -> np.ndarray:
    """The closed line `xy` on `track` (e.g. another planner's raceline) drawn toward the centreline
    until every point keeps `margin` inside both edges (and off the inside of tight turns, as the
    minimum-curvature line's bounds): each point's offset alpha from the centreline becomes k alpha,
    with the largest k <= 1 that meets the bounds. One factor for the whole line keeps its shape
    smooth; clipping points one by one would put a kink, a spike of curvature, wherever the line
    meets a bound. Returns the points. A point a little outside the edges is drawn in like the
    rest (the F1TENTH database's YasMarina line leaves them by 0.05 m); one farther outside than the
    road is wide raises `PointOffTrack` (the line of another track, or of another scale)."""
    s, alpha = np.empty(len(xy)), np.empty(len(xy))
    hint = -1
    for i, (x, y) in enumerate(xy):
        s[i], alpha[i], hint = track.project(x, y, hint)
    w_right, w_left = track.interpolate(track.w_right, s), track.interpolate(track.w_left, s)
    outside = np.maximum(alpha - w_left, -alpha - w_right)
    if (outside > w_left + w_right).any():
        i = int(np.argmax(outside / (w_left + w_right)))
        raise PointOffTrack(i, f"point ({xy[i, 0]:g}, {xy[i, 1]:g}) is {outside[i]:.2f} m outside the edges of "
                               f"track {track.name!r}: a line must lie on the track it is driven on")
    lower, upper = _offset_bounds(w_right, w_left, track.interpolate(track.curvature, s), margin)
    room = np.where(alpha > 0.0, upper, -lower)
    off = np.abs(alpha) > 1e-9
    k = float(min(1.0, np.min(np.maximum(room[off], 0.0) / np.abs(alpha[off])))) if off.any() else 1.0
    return np.array([track.pose_at(si, k * ai)[:2] for si, ai in zip(s, alpha)])


def line_through(xy: np.ndarray, limits: SpeedLimits = SpeedLimits(), name: str = "line") -> RacingLine:
    """A closed line through the points `xy` (e.g. another planner's raceline) with racelab's
    friction-limited speed profile, so that two lines are compared for the same car."""
    width = np.full(len(xy), LINE_WIDTH_M)
    return _with_speed_profile(Track(xy, width, width, name=name), limits)


# ----------------------------------------------------------------------------- minimum curvature

def _periodic_differences(n: int, h: float) -> tuple[sparse.csc_matrix, sparse.csc_matrix]:
    """Central first and second differences on a closed loop of n points at parameter step h."""
    ahead = sparse.eye(n, k=1, format="csc") + sparse.eye(n, k=-(n - 1), format="csc")
    behind = ahead.T
    first = (ahead - behind) / (2.0 * h)
    second = (ahead - 2.0 * sparse.eye(n, format="csc") + behind) / h ** 2
    return first.tocsc(), second.tocsc()


def _linearised_curvature(centre, normal, alpha, first, second):
    """(M, kappa_0) with kappa(alpha') ~= M alpha' + kappa_0, tangents frozen at the line of offsets `alpha`."""
    points = centre + normal * alpha[:, None]
    tangent = first @ points
    scale = np.hypot(tangent[:, 0], tangent[:, 1]) ** 3
    tx, ty = sparse.diags(tangent[:, 0] / scale), sparse.diags(tangent[:, 1] / scale)
    matrix = tx @ second @ sparse.diags(normal[:, 1]) - ty @ second @ sparse.diags(normal[:, 0])
    offset = tx @ (second @ centre[:, 1]) - ty @ (second @ centre[:, 0])
    return matrix.tocsc(), offset


def _check_room(track: Track, margin: float) -> None:
    room = track.w_left + track.w_right - 2.0 * margin
    if room.min() < 0.0:
        i = int(np.argmin(room))
        x, y = track.xy[i]
        raise ValueError(
            f"track {track.name!r}: no feasible racing line with margin {margin:.2f} m: at s = {track.s[i]:.2f} m "
            f"(x = {x:.2f}, y = {y:.2f}) the track is {track.w_left[i] + track.w_right[i]:.2f} m wide, "
            f"less than 2 x margin = {2 * margin:.2f} m")


def _offset_bounds(w_right, w_left, kappa, margin):
    """Bounds on the line's offset alpha: `margin` inside both edges, and on the inside of a turn
    short of the centre of curvature (at most INNER_RADIUS_SHARE of the radius 1/|kappa|), where
    a hairpin tighter than the half width would fold the normals over."""
    inner = INNER_RADIUS_SHARE / np.maximum(np.abs(kappa), 1e-12)
    lower = -(w_right - margin)
    upper = w_left - margin
    return np.where(kappa < 0, np.maximum(lower, -inner), lower), np.where(kappa > 0, np.minimum(upper, inner), upper)


def minimum_curvature_line(track: Track, margin: float, limits: SpeedLimits = SpeedLimits(),
                           iterations: int = 3) -> RacingLine:
    """The minimum-curvature racing line of `track`, keeping `margin` (m) from both boundaries.

    margin = half the car's width + a safety distance (F1TENTH: 0.295 / 2 + 0.1 ~ 0.25 m).
    Raises ValueError naming the track and the place when the track is too narrow for it.
    """
    _check_room(track, margin)
    # The QP runs on at most MAX_QP_POINTS points evenly spaced along the centreline (long tracks
    # would make it large and badly conditioned: the curvature's second differences scale as
    # 1/h^2); the offsets are then interpolated back onto every centreline point.
    n = min(len(track.xy), MAX_QP_POINTS)
    s = np.arange(n) * (track.length / n)
    centre = np.column_stack([track.interpolate(track.xy[:, k], s) for k in range(2)])
    normal = np.column_stack([track.interpolate(track.normal[:, k], s) for k in range(2)])
    normal /= np.hypot(normal[:, 0], normal[:, 1])[:, None]
    lower, upper = _offset_bounds(track.interpolate(track.w_right, s), track.interpolate(track.w_left, s),
                                  track.interpolate(track.curvature, s), margin)
    first, second = _periodic_differences(n, track.length / n)
    bounds = sparse.eye(n, format="csc")
    alpha = np.zeros(n)
    for _ in range(iterations):
        matrix, offset = _linearised_curvature(centre, normal, alpha, first, second)
        solver = osqp.OSQP()
        solver.setup(sparse.triu(2.0 * matrix.T @ matrix, format="csc"), 2.0 * (matrix.T @ offset), bounds,
                     lower, upper, verbose=False, eps_abs=1e-4, eps_rel=1e-4, max_iter=20000)
        result = solver.solve(raise_error=False)
        if result.info.status_val not in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE):
            raise ValueError(f"track {track.name!r}: the minimum-curvature QP failed ({result.info.status})")
        alpha = np.clip(result.x, lower, upper)  # OSQP meets the bounds to its tolerance; make them exact
    # A periodic cubic spline carries the offsets back smoothly (linear interpolation would put
    # kinks, i.e. curvature spikes, at the QP's points).
    spline = CubicSpline(np.append(s, track.length), np.append(alpha, alpha[0]), bc_type="periodic")
    alpha = np.clip(spline(track.s), *_offset_bounds(track.w_right, track.w_left, track.curvature, margin))
    # Building the line as a Track resamples it at equal steps and gives its heading and
    # curvature. Its widths are nominal: the road's edges, described around a line that hugs an
    # apex, could fold over in the Track's checks.
    line_width = np.full(len(alpha), LINE_WIDTH_M)
    line = Track(track.xy + track.normal * alpha[:, None], line_width, line_width,
                 name=f"{track.name} racing line")
    return _with_speed_profile(line, limits)
