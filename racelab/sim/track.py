"""Race tracks: a closed centerline with left and right widths.

A track file is the F1TENTH / TUM racetrack-database centerline CSV::

    # x_m, y_m, w_tr_right_m, w_tr_left_m
    0.0, 0.0, 1.1, 1.1
    ...

(comma or semicolon separated, ``#`` starts a comment). The loop closes from the last
point back to the first. From the points we build a periodic cubic spline (SciPy), resample
it at equal arc-length steps ``ds`` (about 0.1 m) and derive, per resampled point i:

- arc length ``s_i`` along the resampled polyline (its chords sum to the lap length ``L``);
- heading ``psi_i = atan2(y', x')`` and curvature ``kappa_i = (x'y'' - y'x'') / (x'^2 + y'^2)^(3/2)``
  (positive for a left turn);
- left / right boundaries ``c_i +/- w_i * n_i`` with the unit left normal ``n_i = (-sin psi_i, cos psi_i)``.

The Frenet projection of a point p (racelab.sim.path) returns the progress ``s`` of its nearest
centerline point and the signed lateral offset ``d`` (positive to the left of the driving
direction).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numba import njit
from scipy.interpolate import CubicSpline

from racelab.sim.path import ClosedPath, nearest_segment, ring_segments, wrap_angle
from racelab.paths import TRACKS_DIR

MIN_POINTS = 5
TARGET_SPACING_M = 0.1
MAX_RESAMPLED_POINTS = 20000


class TrackFileError(ValueError):
    """A track file (or array) that cannot be a track; the message names file, line and problem."""

    def __init__(self, source: str, reason: str, line: int | None = None):
        self.source, self.reason, self.line = source, reason, line
        where = f"{source}:{line}" if line is not None else str(source)
        super().__init__(f"{where}: {reason}")


# ----------------------------------------------------------------------------- reading files

def read_centerline_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """Parse a centerline CSV into (xy (n,2), w_right (n,), w_left (n,), file line of each row)."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise TrackFileError(source, f"cannot read file ({exc.strerror})") from exc
    rows, lines = [], []
    for number, raw in enumerate(text.splitlines(), start=1):
        content = raw.split("#", 1)[0].strip()
        if not content:
            continue
        fields = [f.strip() for f in content.replace(";", ",").split(",")]
        if fields and fields[-1] == "":  # a trailing separator is harmless
            fields = fields[:-1]
        if len(fields) != 4:
            raise TrackFileError(
                source, f"expected 4 columns (x_m, y_m, w_tr_right_m, w_tr_left_m), found {len(fields)}", number)
        try:
            values = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise TrackFileError(source, f"value {bad!r} is not a number", number) from None
        rows.append(values)
        lines.append(number)
    if not rows:
        raise TrackFileError(source, "empty file: no centerline points")
    data = np.asarray(rows, dtype=np.float64)
    return data[:, :2].copy(), data[:, 2].copy(), data[:, 3].copy(), lines


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# ----------------------------------------------------------------------------- fast queries

@njit(cache=True)
def _interpolate_uniform(values, spacing, s):
    """Periodic linear interpolation of per-point `values` (points `spacing` apart) at progress s."""
    n = values.shape[0]
    out = np.empty(s.shape[0])
    for k in range(s.shape[0]):
        u = (s[k] / spacing) % n
        i = int(u)
        t = u - i
        out[k] = values[i % n] * (1.0 - t) + values[(i + 1) % n] * t
    return out


@njit(cache=True)
def _count_outside(xy, seg_len, s_points, w_left, w_right, x, y, yaw, body_points, hint, window):
    """How many body-frame `body_points` of a body at (x, y, yaw) lie outside the boundary lines."""
    c, s = np.cos(yaw), np.sin(yaw)
    outside = 0
    for k in range(body_points.shape[0]):
        px = x + c * body_points[k, 0] - s * body_points[k, 1]
        py = y + s * body_points[k, 0] + c * body_points[k, 1]
        _, d, i = nearest_segment(xy, seg_len, s_points, px, py, hint - window, 2 * window + 1)
        if d > w_left[i] or d < -w_right[i]:
            outside += 1
    return outside


# ----------------------------------------------------------------------------- the track

class Track:
    """A closed track resampled at equal arc-length steps. Build with `Track.from_csv` or `load_track`."""

    def __init__(self, xy, w_right, w_left, name: str = "track", source: str | None = None,
                 lines: list[int] | None = None):
        self.name = name
        self.source = source or name
        xy = np.asarray(xy, dtype=np.float64)
        w_right = np.asarray(w_right, dtype=np.float64)
        w_left = np.asarray(w_left, dtype=np.float64)
        self._input = (xy, w_right, w_left, lines)
        self._lines = lines if lines is not None else list(range(1, len(xy) + 1))
        xy, w_right, w_left, self._lines = self._check_points(xy, w_right, w_left)
        self._build(xy, w_right, w_left)
        self._check_simple()

    # -- construction ------------------------------------------------------------------

    @classmethod
    def from_csv(cls, path: str | Path, name: str | None = None) -> "Track":
        path = Path(path)
        xy, w_right, w_left, lines = read_centerline_csv(path)
        return cls(xy, w_right, w_left, name=name or path.stem, source=str(path), lines=lines)

    def _fail(self, reason: str, index: int | None = None):
        line = self._lines[index] if index is not None and self._lines else None
        raise TrackFileError(self.source, reason, line)

    def _check_points(self, xy, w_right, w_left):
        if xy.ndim != 2 or xy.shape[1] != 2 or w_right.shape != (len(xy),) or w_left.shape != (len(xy),):
            self._fail(f"centerline must be (n, 2) with n widths per side, got {xy.shape}, {w_right.shape}, "
                       f"{w_left.shape}")
        for column, values in (("x_m", xy[:, 0]), ("y_m", xy[:, 1]), ("w_tr_right_m", w_right),
                               ("w_tr_left_m", w_left)):
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                self._fail(f"{column} is {values[bad[0]]} (must be a finite number)", bad[0])
        for column, values in (("w_tr_right_m", w_right), ("w_tr_left_m", w_left)):
            bad = np.flatnonzero(values <= 0)
            if bad.size:
                self._fail(f"{column} is {values[bad[0]]:g} (widths must be positive)", bad[0])
        lines = list(self._lines)
        steps = np.hypot(*np.diff(xy, axis=0).T)
        # Points closer than this are the same point written twice (rounding in the file).
        same = max(1e-6, 1e-3 * float(np.median(steps))) if steps.size else 1e-6
        # A file may repeat its first point at the end to show that the loop closes.
        if len(xy) > 1 and np.hypot(*(xy[-1] - xy[0])) < same:
            xy, w_right, w_left, lines = xy[:-1], w_right[:-1], w_left[:-1], lines[:-1]
            steps = steps[:-1]
        self._lines = lines
        if len(xy) < MIN_POINTS:
            self._fail(f"too few points: {len(xy)} (a closed track needs at least {MIN_POINTS})")
        repeated = np.flatnonzero(steps < same)
        if repeated.size:
            self._fail("point repeats the previous one (zero-length step)", repeated[0] + 1)
        gap = float(np.hypot(*(xy[-1] - xy[0])))
        if gap > 3.0 * steps.max():
            self._fail(f"centerline is not closed: the last point is {gap:.2f} m from the first, "
                       f"while consecutive points are at most {steps.max():.2f} m apart", len(xy) - 1)
        return xy, w_right, w_left, lines

    def _build(self, xy, w_right, w_left):
        closed = np.vstack([xy, xy[:1]])
        u = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
        spline = CubicSpline(u, closed, bc_type="periodic")
        # Arc length of the spline by dense sampling, then equal-arc-length resampling.
        dense_u = np.linspace(0.0, u[-1], 20 * len(u) + 2000)
        dense_s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(spline(dense_u), axis=0).T))])
        length = float(dense_s[-1])
        n = int(np.clip(round(length / TARGET_SPACING_M), 100, MAX_RESAMPLED_POINTS))
        s = np.arange(n) * (length / n)
        ui = np.interp(s, dense_s, dense_u)
        d1, d2 = spline(ui, 1), spline(ui, 2)
        self.xy = np.ascontiguousarray(spline(ui))
        # Progress is measured along this polyline (with 0.1 m chords it is a hair shorter than
        # the spline's own arc length: about 1e-6 of the lap).
        self.path = ClosedPath(self.xy)
        self.length = self.path.length
        self.spacing = self.length / n
        self.s = self.path.s
        self.heading = np.arctan2(d1[:, 1], d1[:, 0])
        self.curvature = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.hypot(d1[:, 0], d1[:, 1]) ** 3
        self.w_right = np.interp(ui, u, np.append(w_right, w_right[0]))
        self.w_left = np.interp(ui, u, np.append(w_left, w_left[0]))
        self.normal = np.stack([-np.sin(self.heading), np.cos(self.heading)], axis=1)
        self.left = self.xy + self.normal * self.w_left[:, None]
        self.right = self.xy - self.normal * self.w_right[:, None]
        self._input_u = u[:-1]
        self._resampled_u = ui
        # Signed area (shoelace) < 0 means the loop runs clockwise.
        x, y = xy[:, 0], xy[:, 1]
        self.clockwise = bool(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y) < 0)

    def _check_simple(self):
        import shapely
        from shapely.validation import explain_validity

        # A boundary folds back on itself where its width exceeds the turn radius on that side.
        for label, fold in (("left", self.w_left * self.curvature), ("right", -self.w_right * self.curvature)):
            bad = np.flatnonzero(fold >= 1.0)
            if bad.size:
                i = bad[np.argmax(fold[bad])]
                self._fail(f"{label} boundary crosses itself: width {(self.w_left if label == 'left' else self.w_right)[i]:.2f} m "
                           f"exceeds the turn radius {1 / abs(self.curvature[i]):.2f} m", self._input_index(i))
        for label, ring in (("centerline", self.xy), ("left boundary", self.left), ("right boundary", self.right)):
            if shapely.LinearRing(ring).is_simple:
                continue
            reason = explain_validity(shapely.Polygon(ring))
            if "[" in reason:
                px, py = (float(v) for v in reason.split("[", 1)[1].rstrip("]").split()[:2])
                i = int(np.argmin(np.hypot(ring[:, 0] - px, ring[:, 1] - py)))
                self._fail(f"{label} crosses itself near x={px:.2f}, y={py:.2f}", self._input_index(i))
            self._fail(f"{label} crosses itself")

    def _input_index(self, i: int) -> int:
        """The input point (file row) just before resampled point i."""
        return int(np.searchsorted(self._input_u, self._resampled_u[i], side="right") - 1)

    # -- queries -------------------------------------------------------------------------

    @property
    def min_width(self) -> float:
        return float((self.w_left + self.w_right).min())

    @property
    def max_width(self) -> float:
        return float((self.w_left + self.w_right).max())

    def project(self, x: float, y: float, hint: int = -1) -> tuple[float, float, int]:
        """Frenet coordinates (s, d) of a point and its centerline index; `hint` (a previous index) makes it fast."""
        return self.path.project(x, y, hint)

    def index_at(self, s: np.ndarray | float) -> np.ndarray | int:
        return np.floor(np.mod(s, self.length) / self.spacing).astype(int) % len(self.xy)

    def interpolate(self, values: np.ndarray, s):
        """Linear interpolation of a per-point array (e.g. curvature) at progress s (wraps around)."""
        s_array = np.atleast_1d(np.asarray(s, dtype=np.float64))
        out = _interpolate_uniform(np.asarray(values, dtype=np.float64), self.spacing, s_array)
        return out if np.ndim(s) else float(out[0])

    def count_outside(self, x: float, y: float, yaw: float, body_points: np.ndarray, hint: int) -> int:
        """How many (k, 2) body-frame points (e.g. the tires) of a body at (x, y, yaw) are outside the lines.

        `hint` is a nearby centerline index, as in `project`."""
        path = self.path
        if hint < 0:
            hint = path.project(x, y)[2]
        return int(_count_outside(path.xy, path.segment_length, path.s, self.w_left, self.w_right, x, y, yaw,
                                  body_points, hint, path.window))

    def pose_at(self, s: float, d: float = 0.0) -> tuple[float, float, float]:
        """World (x, y, heading) of the point at progress s and lateral offset d."""
        i = int(self.index_at(s))
        j = (i + 1) % len(self.xy)
        t = (float(np.mod(s, self.length)) - self.s[i]) / self.spacing
        x, y = (float(v) for v in self.xy[i] * (1 - t) + self.xy[j] * t)
        psi = float(self.heading[i] + t * wrap_angle(self.heading[j] - self.heading[i]))
        return x - d * math.sin(psi), y + d * math.cos(psi), psi

    def boundary_segments(self, offset: float = 0.0) -> np.ndarray:
        """Both boundaries, pushed outward by `offset` metres, as (2n, 4) segments [x0, y0, x1, y1]."""
        left = self.xy + self.normal * (self.w_left + offset)[:, None]
        right = self.xy - self.normal * (self.w_right + offset)[:, None]
        return np.vstack([ring_segments(left), ring_segments(right)])

    def reversed(self) -> "Track":
        """The same track driven the other way round (left and right swap)."""
        xy, w_right, w_left, lines = self._input
        lines = list(reversed(lines)) if lines is not None else None
        return Track(xy[::-1], w_left[::-1], w_right[::-1], name=self.name, source=self.source, lines=lines)

    def to_csv(self, path: str | Path) -> None:
        """Write the track's input points in the F1TENTH centerline CSV format."""
        xy, w_right, w_left, _ = self._input
        with open(path, "w") as fh:
            fh.write("# x_m, y_m, w_tr_right_m, w_tr_left_m\n")
            for (x, y), wr, wl in zip(xy, w_right, w_left):
                fh.write(f"{x:.4f}, {y:.4f}, {wr:.4f}, {wl:.4f}\n")

    def __repr__(self) -> str:
        return (f"Track({self.name!r}, length={self.length:.2f} m, width={self.min_width:.2f}-"
                f"{self.max_width:.2f} m, {'clockwise' if self.clockwise else 'counter-clockwise'})")


# ----------------------------------------------------------------------------- the shipped tracks

def track_names() -> list[str]:
    return sorted(p.stem for p in TRACKS_DIR.glob("*.csv"))


def load_track(track: "str | Path | Track") -> Track:
    """A Track from a shipped name (see `track_names()`), a path to a CSV file, or a Track (returned as is)."""
    if isinstance(track, Track):
        return track
    text = str(track)
    if text in track_names():
        return Track.from_csv(TRACKS_DIR / f"{text}.csv")
    path = Path(text)
    if path.suffix.lower() == ".csv" or path.exists():
        if not path.exists():
            raise TrackFileError(text, "no such file")
        return Track.from_csv(path)
    raise ValueError(f"unknown track {text!r}; known tracks: {', '.join(track_names())} (or give a path to a CSV file)")
