"""Race tracks: a closed centerline with left and right widths, and the road they make.

A track file is the F1TENTH / TUM racetrack-database centerline CSV::

    # x_m, y_m, w_tr_right_m, w_tr_left_m
    0.0, 0.0, 1.1, 1.1
    ...

(comma or semicolon separated, ``#`` starts a comment, UTF-8 with or without a byte-order mark).
The loop closes from the last point back to the first. From the points we build a periodic cubic
spline (SciPy) and resample it at equal arc-length steps ``ds`` (about 0.1 m).

**Smoothing.** Centerlines traced from occupancy-grid maps carry centimetres of noise and kinks
that an interpolating spline turns into curvature spikes. So a file's resampled points p_i
(``h`` ~ 0.1 m apart) are smoothed by the periodic discrete smoothing spline (Whittaker smoother)

    z = argmin_z  sum_i |z_i - p_i|^2 + lam sum_i |(D3 z)_i|^2,   (D3 z)_i = z_{i+2} - 3 z_{i+1} + 3 z_i - z_{i-1},

which penalises the change of curvature (a discrete quintic smoothing spline), solved exactly in
Fourier space (the matrix is circulant: z_k = p_k / (1 + lam (2 - 2 cos w_k)^3)). lam halves
wiggles of wavelength ``SMOOTHING_WAVELENGTH_M`` (1 m): lam = 1 / (2 - 2 cos(2 pi h / 1 m))^3,
so shorter wiggles go and the shape (longer wavelengths) stays; if that would move a point by
more than ``SMOOTHING_TOLERANCE_M``, lam is the largest that does not. **The centerline racelab
uses is never more than 2 cm from the spline through the file's points** (measured: 0.1-6.6 mm
on the shipped tracks, 0.01-10.1 mm on the F1TENTH racetrack database; `Track.smoothing_shift_m`).
A second periodic spline through z, resampled again, gives per point i:

- arc length ``s_i`` along the resampled polyline (its chords sum to the lap length ``L``);
- heading ``psi_i = atan2(y', x')`` and curvature ``kappa_i = (x'y'' - y'x'') / (x'^2 + y'^2)^(3/2)``
  (positive for a left turn);
- the edges ``c_i +/- w_i * n_i`` with the unit left normal ``n_i = (-sin psi_i, cos psi_i)``.

Tracks made by code (`Track(...)` with ``smoothing_m=0``: the generator, racing lines) are taken
as exact.

**The road and its edges.** The road is the union of the quads (left_i, left_i+1, right_i+1,
right_i). Where a real hairpin is tighter than the half width on its inner side, the inner edge
offset c_i + w_i n_i folds into a small loop (a swallowtail); the road's real edge there has a
corner. So each edge's local loops are cut at their crossing point X: the points of the loop all
become X (``left``/``right`` keep one point per centerline point, some repeated). Walls, painted
lines, lidar segments and the camera's raster are all built from these edges (17 of the 23
database tracks have such corners). A loop is local if it spans at most ``FOLD_MAX_WIDTHS`` (10)
road widths of centerline (the database's Montreal hairpin, whose legs run ~2 m apart, spans 9);
a longer one means the road would overlap another part of the track, and the track is refused,
as is an edge point closer than its width (less ``OVERLAP_TOLERANCE_M``) to any other part of the
centerline.

The Frenet projection of a point p (racelab.sim.path) returns the progress ``s`` of its nearest
centerline point and the signed lateral offset ``d`` (positive to the left of the driving
direction); a point is on the road when -w_right <= d <= w_left there (`count_outside`), which is
the same area as the union of the quads up to the 0.1 m resampling.

**Refused** (`TrackFileError`, a ValueError naming the file, the line and the problem): a file
that is not UTF-8 text, not numeric, NaN or infinite, beyond 1e6 m, a non-positive width, a
wrong column count, fewer than 5 points, not closed, empty; a centerline that crosses itself (a
figure eight or a bridge: racelab's tracks are flat); a road that overlaps another part of itself;
and a file track too small for the widest car preset (`check_room_for_cars`).
"""
from __future__ import annotations

import math
import stat
from pathlib import Path

import numpy as np
import shapely
from numba import njit
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from racelab.sim.path import ClosedPath, nearest_segment, ring_segments, wrap_angle
from racelab.paths import TRACKS_DIR
from racelab.sim.vehicle import PRESETS

MIN_POINTS = 5
TARGET_SPACING_M = 0.1
MAX_RESAMPLED_POINTS = 20000
SMOOTHING_TOLERANCE_M = 0.02   # how far smoothing may move a file's centerline
SMOOTHING_WAVELENGTH_M = 1.0   # wiggles this long are halved (longer ones kept, shorter ones removed)
FOLD_MAX_WIDTHS = 10.0         # a local fold of an edge spans at most this many road widths
# An edge point closer than its width to centerline at most this many of its widths away along the lap is
# its own corner: past a corner of turn angle a the cut inner edge stays within its width of the centerline
# for about 2 w tan(a / 2) (TUM's Shanghai, Sochi and Spa: up to 1.13 widths; a 74-degree polygon corner:
# 1.39); an edge across a 5 m circle's infield onto its far side is 1.65 widths away (tests/test_tracks.py).
LOCAL_CORNER_WIDTHS = 1.5
OVERLAP_TOLERANCE_M = 0.05     # an edge point may be this much closer to another part of the centerline
MAX_COORDINATE_M = 1e6
MAX_FILE_BYTES = 50_000_000
MIN_ROAD_CAR_WIDTHS = 1.5      # a file track's road: at least this many widths of the widest car
MIN_LAP_CAR_LENGTHS = 10.0     # and a lap of at least this many lengths of the longest car
CENTERLINE_COLUMNS = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m")
RACELINE_COLUMNS = ("s_m", "x_m", "y_m", "psi_rad", "kappa_radpm", "vx_mps", "ax_mps2")


class TrackFileError(ValueError):
    """A track file (or array) that cannot be a track; the message names file, line and problem."""

    def __init__(self, source: str, reason: str, line: int | None = None):
        self.source, self.reason, self.line = source, reason, line
        where = f"{source}:{line}" if line is not None else str(source)
        super().__init__(f"{where}: {reason}")


# ----------------------------------------------------------------------------- reading files

def read_text(path: str | Path) -> str:
    """A file's text, refusing what is not a readable UTF-8 text file (naming the file and why).

    A directory, a pipe or a device is refused before it is opened (reading a pipe could wait
    forever); a UTF-8 byte-order mark is dropped."""
    path = Path(path)
    source = str(path)
    try:
        info = path.stat()
    except OSError as exc:
        raise TrackFileError(source, f"cannot read file ({exc.strerror})") from exc
    if stat.S_ISDIR(info.st_mode):
        raise TrackFileError(source, "is a directory, not a CSV file: give the path of a file in it")
    if not stat.S_ISREG(info.st_mode):
        raise TrackFileError(source, "is not a regular file (a pipe, socket or device): save it to a file first")
    if info.st_size > MAX_FILE_BYTES:
        raise TrackFileError(source, f"is {info.st_size / 1e6:.0f} MB, more than a track file's "
                                     f"{MAX_FILE_BYTES / 1e6:.0f} MB: is it the right file?")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise TrackFileError(source, f"cannot read file ({exc.strerror})") from exc
    if b"\0" in data:
        raise TrackFileError(source, "is a binary file, not CSV text", data[:data.index(b"\0")].count(b"\n") + 1)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TrackFileError(source, f"is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}): "
                                     "save it as UTF-8", data[:exc.start].count(b"\n") + 1) from None


def read_table(path: str | Path, columns: tuple[str, ...]) -> tuple[np.ndarray, list[int]]:
    """Rows of numbers (comma or semicolon separated, `#` comments) and the file line of each row.

    Every value must be a finite number within +-MAX_COORDINATE_M; the error names the line."""
    source = str(path)
    rows, lines = [], []
    for number, raw in enumerate(read_text(path).splitlines(), start=1):
        content = raw.split("#", 1)[0].strip()
        if not content:
            continue
        fields = [f.strip() for f in content.replace(";", ",").split(",")]
        if fields and fields[-1] == "":  # a trailing separator is harmless
            fields = fields[:-1]
        if len(fields) != len(columns):
            raise TrackFileError(
                source, f"expected {len(columns)} columns ({', '.join(columns)}), found {len(fields)}", number)
        try:
            values = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise TrackFileError(source, f"value {bad!r} is not a number", number) from None
        for column, value in zip(columns, values):
            _check_value(source, column, value, number)
        rows.append(values)
        lines.append(number)
    if not rows:
        raise TrackFileError(source, "empty file: no points")
    return np.asarray(rows, dtype=np.float64), lines


def _check_value(source: str, column: str, value: float, line: int | None) -> None:
    if not math.isfinite(value):
        raise TrackFileError(source, f"{column} is {value} (must be a finite number)", line)
    if abs(value) > MAX_COORDINATE_M:
        raise TrackFileError(source, f"{column} is {value:g}, beyond +-{MAX_COORDINATE_M:g} m: "
                                     "coordinates are metres", line)


def read_centerline_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """Parse a centerline CSV into (xy (n,2), w_right (n,), w_left (n,), file line of each row)."""
    data, lines = read_table(path, CENTERLINE_COLUMNS)
    return data[:, :2].copy(), data[:, 2].copy(), data[:, 3].copy(), lines


def read_raceline_csv(path: str | Path) -> tuple[np.ndarray, list[int]]:
    """Parse an F1TENTH / TUM raceline CSV (``# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2``).

    Returns the (n, 7) table, without a last row that repeats the first point, and the file line
    of each row. Refused (naming the line): fewer than 3 points, s not increasing, a
    speed vx that is not positive."""
    source = str(path)
    table, lines = read_table(path, RACELINE_COLUMNS)
    # Some files repeat the first point at the end to close the loop; we close it implicitly.
    if len(table) > 1 and np.hypot(*(table[-1, 1:3] - table[0, 1:3])) < 1e-9:
        table, lines = table[:-1], lines[:-1]
    if len(table) < 3:
        raise TrackFileError(source, f"too few points: {len(table)} (a closed line needs at least 3)")
    bad = np.flatnonzero(np.diff(table[:, 0]) <= 0)
    if bad.size:
        raise TrackFileError(source, f"s_m is {table[bad[0] + 1, 0]:g} after {table[bad[0], 0]:g} "
                                     "(it must increase along the line)", lines[bad[0] + 1])
    bad = np.flatnonzero(table[:, 5] <= 0)
    if bad.size:
        raise TrackFileError(source, f"vx_mps is {table[bad[0], 5]:g} (speeds must be positive)", lines[bad[0]])
    return table, lines


def raceline_points(path: str | Path) -> np.ndarray:
    """The (n, 2) points of a raceline CSV: a `reference_line` for RaceEnv or a controller."""
    return read_raceline_csv(path)[0][:, 1:3].copy()


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# ----------------------------------------------------------------------------- geometry

def _spline_resample(xy: np.ndarray, count: int | None = None):
    """A periodic cubic spline through the closed `xy`, resampled at `count` (default: ~0.1 m) equal
    arc-length steps: (knot parameters u incl. the closing one, parameters ui, points, x', x'')."""
    closed = np.vstack([xy, xy[:1]])
    u = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
    spline = CubicSpline(u, closed, bc_type="periodic")
    # Arc length of the spline by dense sampling, then equal-arc-length resampling.
    dense_u = np.linspace(0.0, u[-1], 20 * len(u) + 2000)
    dense_s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(spline(dense_u), axis=0).T))])
    length = float(dense_s[-1])
    n = count or int(np.clip(round(length / TARGET_SPACING_M), 100, MAX_RESAMPLED_POINTS))
    ui = np.interp(np.arange(n) * (length / n), dense_s, dense_u)
    return u, ui, spline(ui), spline(ui, 1), spline(ui, 2)


def smooth_closed(points: np.ndarray, spacing: float, tolerance: float,
                  wavelength: float = SMOOTHING_WAVELENGTH_M) -> np.ndarray:
    """The periodic discrete smoothing spline of closed `points` (n, 2), `spacing` metres apart:
    lam halves the wiggles of `wavelength` metres, or less if that would move a point by more than
    `tolerance` (module docstring)."""
    spectrum = np.fft.rfft(points, axis=0)
    frequency = 2.0 * np.pi * np.arange(len(spectrum)) / len(points)
    penalty = (2.0 - 2.0 * np.cos(frequency)) ** 3

    def smoothed(lam):
        return np.fft.irfft(spectrum / (1.0 + lam * penalty)[:, None], n=len(points), axis=0)

    def shift(lam):
        return np.hypot(*(smoothed(lam) - points).T).max()

    cutoff = 1.0 / (2.0 - 2.0 * math.cos(2.0 * math.pi * spacing / wavelength)) ** 3
    if shift(cutoff) <= tolerance:
        return smoothed(cutoff)
    low, high = -6.0, math.log10(cutoff)  # lam = 1e-6 moves nothing visible
    if shift(10.0 ** low) > tolerance:
        return points
    for _ in range(30):  # lam to within a factor 10^(18 / 2^30)
        middle = 0.5 * (low + high)
        low, high = (middle, high) if shift(10.0 ** middle) <= tolerance else (low, middle)
    return smoothed(10.0 ** low)


def _distinct_indices(ring: np.ndarray) -> np.ndarray:
    """Indices of the points of a closed ring that differ from the point before them."""
    keep = np.flatnonzero(np.any(ring != np.roll(ring, 1, axis=0), axis=1))
    return keep if keep.size else np.array([0])


def _distinct(ring: np.ndarray) -> np.ndarray:
    return ring[_distinct_indices(ring)]


def _crossings(ring: np.ndarray):
    """Where segments of a closed ring that are not neighbours meet: (i, j, points), i < j segment indices."""
    m = len(ring)
    segments = shapely.linestrings(np.stack([ring, np.roll(ring, -1, axis=0)], axis=1))
    first, second = shapely.STRtree(segments).query(segments, predicate="intersects")
    gap = second - first
    pick = (gap > 1) & (gap < m - 1)
    first, second = first[pick], second[pick]
    meet = shapely.intersection(segments[first], segments[second])
    points = shapely.get_coordinates(shapely.centroid(meet)).reshape(-1, 2)
    return first, second, points


def check_room_for_cars(track: "Track") -> None:
    """Refuse a track too small for the widest or longest car preset (MIN_ROAD_CAR_WIDTHS wide,
    MIN_LAP_CAR_LENGTHS long): a car there would crash on its first step."""
    widest = max(PRESETS.values(), key=lambda p: p.width)
    longest = max(PRESETS.values(), key=lambda p: p.length)
    need = MIN_ROAD_CAR_WIDTHS * widest.width
    width = track.w_left + track.w_right
    if width.min() < need:
        i = int(np.argmin(width))
        raise TrackFileError(track.source, f"the road is {width[i]:.3f} m wide here, too narrow for the "
                                           f"{widest.name} car ({widest.width} m wide): a track needs "
                                           f"{MIN_ROAD_CAR_WIDTHS:g} car widths = {need:.3f} m",
                             track._lines[track._input_index(i)])
    need = MIN_LAP_CAR_LENGTHS * longest.length
    if track.length < need:
        raise TrackFileError(track.source, f"the lap is {track.length:.3f} m long, too short for the "
                                           f"{longest.name} car ({longest.length} m long): a track needs "
                                           f"{MIN_LAP_CAR_LENGTHS:g} car lengths = {need:.2f} m")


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
    """A closed track resampled at equal arc-length steps. Build with `Track.from_csv` or `load_track`.

    `smoothing_m`: how far the smoothing may move the centerline (0: the points are exact)."""

    def __init__(self, xy, w_right, w_left, name: str = "track", source: str | None = None,
                 lines: list[int] | None = None, smoothing_m: float = 0.0):
        self.name = name
        self.source = source or name
        xy = np.asarray(xy, dtype=np.float64)
        w_right = np.asarray(w_right, dtype=np.float64)
        w_left = np.asarray(w_left, dtype=np.float64)
        self._input = (xy, w_right, w_left, lines)
        self.smoothing_m = float(smoothing_m)
        self._lines = lines if lines is not None else list(range(1, len(xy) + 1))
        xy, w_right, w_left, self._lines = self._check_points(xy, w_right, w_left)
        self._build(xy, w_right, w_left)
        self._check_centerline()
        self._build_edges()

    # -- construction ------------------------------------------------------------------

    @classmethod
    def from_csv(cls, path: str | Path, name: str | None = None) -> "Track":
        """A track file, smoothed by at most SMOOTHING_TOLERANCE_M and checked for room for every car preset."""
        path = Path(path)
        xy, w_right, w_left, lines = read_centerline_csv(path)
        track = cls(xy, w_right, w_left, name=name or path.stem, source=str(path), lines=lines,
                    smoothing_m=SMOOTHING_TOLERANCE_M)
        check_room_for_cars(track)
        return track

    def _fail(self, reason: str, index: int | None = None):
        line = self._lines[index] if index is not None and self._lines else None
        raise TrackFileError(self.source, reason, line)

    def _check_points(self, xy, w_right, w_left):
        if xy.ndim != 2 or xy.shape[1] != 2 or w_right.shape != (len(xy),) or w_left.shape != (len(xy),):
            self._fail(f"centerline must be (n, 2) with n widths per side, got {xy.shape}, {w_right.shape}, "
                       f"{w_left.shape}")
        for column, values in zip(CENTERLINE_COLUMNS, (xy[:, 0], xy[:, 1], w_right, w_left)):
            bad = np.flatnonzero(~np.isfinite(values) | (np.abs(values) > MAX_COORDINATE_M))
            if bad.size:
                line = self._lines[bad[0]] if self._lines else None
                _check_value(self.source, column, float(values[bad[0]]), line)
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
        u, ui, points, d1, d2 = _spline_resample(xy)
        if self.smoothing_m > 0:
            smooth = smooth_closed(points, float(np.hypot(*(points[1] - points[0]))), self.smoothing_m)
            self.smoothing_shift_m = float(np.hypot(*(smooth - points).T).max())
            # The smoothed points sit at the parameters ui of the first spline: carry them over.
            knots, uj, points, d1, d2 = _spline_resample(smooth, count=len(points))
            ui = np.interp(uj, knots, np.append(ui, u[-1]))
        else:
            self.smoothing_shift_m = 0.0
        self.xy = np.ascontiguousarray(points)
        # Progress is measured along this polyline (with 0.1 m chords it is a hair shorter than
        # the spline's own arc length: about 1e-6 of the lap).
        self.path = ClosedPath(self.xy)
        self.length = self.path.length
        self.spacing = self.length / len(points)
        self.s = self.path.s
        self.heading = np.arctan2(d1[:, 1], d1[:, 0])
        self.curvature = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.hypot(d1[:, 0], d1[:, 1]) ** 3
        self.w_right = np.interp(ui, u, np.append(w_right, w_right[0]))
        self.w_left = np.interp(ui, u, np.append(w_left, w_left[0]))
        self.normal = np.stack([-np.sin(self.heading), np.cos(self.heading)], axis=1)
        self._input_u = u[:-1]
        self._resampled_u = ui
        # Signed area (shoelace) < 0 means the loop runs clockwise.
        x, y = xy[:, 0], xy[:, 1]
        self.clockwise = bool(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y) < 0)

    def _check_centerline(self):
        first, second, points = _crossings(self.xy)
        if not first.size:
            return
        k = int(np.argmax(self._arc_between(first, second)))
        i, j = int(first[k]), int(second[k])
        x, y = points[k]
        if self._arc_between(i, j) > FOLD_MAX_WIDTHS * self.max_width:
            self._fail(f"centerline crosses itself near x={x:.2f}, y={y:.2f} (again at line "
                       f"{self._lines[self._input_index(j)]}): a figure eight or a bridge; racelab tracks are flat "
                       "and cannot cross themselves", self._input_index(i))
        self._fail(f"centerline crosses itself near x={x:.2f}, y={y:.2f} (a small loop)", self._input_index(i))

    def _build_edges(self):
        """Each edge's anchor a_i and reach r_i (edge point a_i + r_i * outward_i), local folds cut."""
        self._edges = []
        for label, outward, width in (("left", self.normal, self.w_left), ("right", -self.normal, self.w_right)):
            anchor, reach = self.xy.copy(), width.copy()
            self._cut_folds(label, anchor, reach, outward)
            self._edges.append((anchor, outward, reach))
        self.left, self.right = self.edge(0), self.edge(1)
        self._check_overlap()
        left, right = (shapely.LinearRing(_distinct(ring)) for ring in (self.left, self.right))
        for label, ring in (("left", left), ("right", right)):
            if not ring.is_simple:  # what is left after cutting the local loops
                self._fail(f"{label} edge crosses itself")
        if left.intersects(right):
            x, y = shapely.get_coordinates(left.intersection(right))[0]
            i = int(np.argmin(np.hypot(*(self.xy - (x, y)).T)))
            self._fail(f"the road overlaps another part of the track near x={x:.2f}, y={y:.2f}: the left and "
                       "right edges meet (parts of the track closer than their widths)", self._input_index(i))

    def _check_overlap(self):
        """Every edge point must be at least its width from the centerline of every other part of the
        track (else it lies on another part of the road); a cut fold's corner is, as it lies on both
        offset curves. Centerline within `LOCAL_CORNER_WIDTHS` of the edge's width along the lap is the
        same corner, not another part: at a corner sharper than the road is wide, the cut edge passes closer
        than its width to the centerline a few points on."""
        distance, nearest = cKDTree(self.xy).query(np.vstack([self.left, self.right]))
        width = np.concatenate([self.w_left, self.w_right])
        here = np.tile(np.arange(len(self.xy)), 2)
        local = self._arc_between(here, nearest) <= LOCAL_CORNER_WIDTHS * width
        short = np.where(local, -np.inf, width - distance - OVERLAP_TOLERANCE_M)
        if short.max() > 0:
            k = int(np.argmax(short))
            i, j = k % len(self.xy), int(nearest[k])
            x, y = np.vstack([self.left, self.right])[k]
            self._fail(f"the road overlaps another part of the track near x={x:.2f}, y={y:.2f}: the "
                       f"{'left' if k < len(self.xy) else 'right'} edge here is {distance[k]:.2f} m from the "
                       f"centerline at line {self._lines[self._input_index(j)]}, closer than the width "
                       f"{width[k]:.2f} m; narrow the track there or move the parts apart", self._input_index(i))

    def _cut_folds(self, label, anchor, reach, outward):
        """Cut the local loops of the edge a + r * outward at their crossing points, in place."""
        n = len(self.xy)
        for _ in range(8):
            edge = anchor + outward * reach[:, None]
            keep = _distinct_indices(edge)
            first, second, points = _crossings(edge[keep])
            if not first.size:
                return
            m = len(keep)
            # The loop of a crossing of segments i < j is either vertices i+1..j or j+1..i (wrapping).
            forward = self._arc_between(keep[first], keep[second], forward_only=True)
            inside = forward <= 0.5 * self.length
            start = np.where(inside, first, second) + 1
            count = np.where(inside, second - first, m - (second - first))
            arc = np.minimum(forward, self.length - forward)
            limit = FOLD_MAX_WIDTHS * (self.w_left + self.w_right)[keep[first]]
            if np.any(arc > limit):
                k = int(np.argmax(arc - limit))
                i, j = int(keep[first[k]]), int(keep[second[k]])
                x, y = points[k]
                self._fail(f"the {label} edge near x={x:.2f}, y={y:.2f} runs over the road again {arc[k]:.1f} m "
                           f"further on (line {self._lines[self._input_index(j)]}): the road would overlap another "
                           f"part of the track (a fold longer than {FOLD_MAX_WIDTHS:g} road widths); narrow the "
                           "track there or move the parts apart", self._input_index(i))
            done = np.zeros(n, dtype=bool)
            # Each compact vertex v stands for a run of equal points: keep[v] .. keep[v + 1] - 1.
            ends = np.append(keep, keep[0] + n)
            for k in np.argsort(-count, kind="stable"):  # the widest loop first: it holds the others
                vertices = np.arange(start[k], start[k] + count[k]) % m
                run = np.concatenate([np.arange(ends[v], ends[v + 1]) % n for v in vertices])
                if done[run].any():
                    continue
                anchor[run], reach[run], done[run] = points[k], 0.0, True

    def _arc_between(self, i, j, forward_only: bool = False):
        """Centerline arc length from point i to point j: forward, or the shorter way round."""
        forward = np.mod(self.s[j] - self.s[i], self.length)
        return forward if forward_only else np.minimum(forward, self.length - forward)

    def _input_index(self, i: int) -> int:
        """The input point (file row) just before resampled point i."""
        return int(np.searchsorted(self._input_u, self._resampled_u[i], side="right") - 1)

    def edge(self, side: int, offset: float = 0.0) -> np.ndarray:
        """(n, 2) points of the left (side 0) or right (1) edge, pushed outward by `offset` metres."""
        anchor, outward, reach = self._edges[side]
        return anchor + outward * (reach + offset)[:, None]

    def edge_cut(self, side: int) -> np.ndarray:
        """(n,) which points of the left (0) or right (1) edge were cut to a fold's corner."""
        return self._edges[side][2] == 0.0

    def edge_outward(self, side: int) -> np.ndarray:
        """(n, 2) unit directions in which the left (0) or right (1) edge faces away from the road."""
        return self._edges[side][1]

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
        """Both edges, pushed outward by `offset` metres, as (k, 4) segments [x0, y0, x1, y1]
        (a cut fold's repeated points give no segment)."""
        segments = np.vstack([ring_segments(self.edge(side, offset)) for side in (0, 1)])
        return segments[np.any(segments[:, :2] != segments[:, 2:], axis=1)]

    def reversed(self) -> "Track":
        """The same track driven the other way round (left and right swap)."""
        xy, w_right, w_left, lines = self._input
        lines = list(reversed(lines)) if lines is not None else None
        return Track(xy[::-1], w_left[::-1], w_right[::-1], name=self.name, source=self.source, lines=lines,
                     smoothing_m=self.smoothing_m)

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
