"""Exact 2D lidar: distances along evenly spaced beams to the nearest wall segment.

Maths
-----
Beam ``i`` starts at the sensor origin ``p = (x, y)`` and points along the unit vector

    u_i = R(heading) · (cos α_i, sin α_i),    α_i = ``Lidar.angles[i]`` (body frame),

i.e. world angle ``heading + α_i``. A wall is a segment ``a + s·e`` with ``e = b − a``.
Writing ``w = a − p`` and ``v × q = v_x q_y − v_y q_x``, the ray ``p + t·u`` meets the
segment's line where ``t·u − s·e = w``, i.e.

    d = u × e,    t = (w × e) / d,    s = (w × u) / d.

It is a hit when ``d ≠ 0``, ``t ≥ 0`` and ``0 ≤ s ≤ 1`` (tested without dividing:
``0 ≤ w×u ≤ d`` for ``d > 0``, mirrored for ``d < 0``). Parallel segments (``d = 0``,
which includes zero-length and collinear ones) are never hit. A reading is the smallest
hit ``t`` clipped to ``[min_range, max_range]``: nothing within ``max_range`` reads
``max_range`` and a hit nearer than ``min_range`` (e.g. a sensor exactly on a wall, ``t = 0``)
reads ``min_range`` -- the beam is blocked, it does not see through the close wall.

``brute_force_scan`` evaluates exactly these expressions for every (beam, segment) pair.
``Lidar.scan`` evaluates the same expressions in the same order, so readings agree bit for
bit; it only decides, conservatively, which pairs can be skipped.

Speed: a per-scan angular sweep
-------------------------------
``SegmentIndex`` buckets each segment by the grid cell of its midpoint. A scan

1. takes the cells that can hold a segment within ``max_range`` (each grid row is one
   contiguous run of segments), so cost follows what is in range, not the track length;
2. for a block of segments (a SIMD-friendly loop) computes the angles of both end points
   with a polynomial ``atan2`` (error < 1.7e-6 rad) and turns the angular interval the
   segment covers, widened by ``ANGLE_SLACK``, into a range of beam indices; segments that
   provably only yield readings beyond ``max_range`` get an empty range;
3. runs the exact test for just those beams.

Segments the interval reasoning cannot vouch for -- the sensor on or very near the
segment's line, or next to an end point -- are tested against every beam. Segments longer
than ``HOME_MAX_CELLS`` cells skip the grid and are considered on every scan. Dynamic
segments (e.g. other cars, re-sent every call) go through steps 2-3 as well.
"""

import math

import numba
import numpy as np

# Widening of every segment's angular interval: covers the atan2 approximation error
# (< 1.7e-6 rad) plus rounding, including the end-point guard in `_beam_ranges` (< 1e-7 rad).
ANGLE_SLACK = 4e-6
# Segments longer than this many cells are not bucketed (they would inflate the query box).
HOME_MAX_CELLS = 4.0
# Upper bound on grid cells; cell_size is doubled until the grid fits (memory guard).
MAX_CELLS = 1 << 22
# Segments handled per vectorised block; also the width of the per-Lidar scratch buffer.
BLOCK = 256

_NO_SEGMENTS = np.zeros((0, 4))


class SegmentIndex:
    """Static wall segments, indexed once for fast ray casts.

    ``segments`` is an (M, 4) array of ``[x0, y0, x1, y1]`` rows; zero-length rows are
    kept in ``segments`` but ignored. ``cell_size`` (m) is the bucketing grid pitch; it is
    doubled if the grid would exceed ``MAX_CELLS`` cells (the value used is ``cell_size``).
    """

    def __init__(self, segments: np.ndarray, cell_size: float = 1.0):
        segments = np.array(segments, dtype=np.float64)
        if segments.ndim != 2 or segments.shape[1] != 4:
            raise ValueError(f"segments must have shape (M, 4), got {segments.shape}")
        bad_rows = np.flatnonzero(~np.isfinite(segments).all(axis=1))
        if bad_rows.size:
            raise ValueError(f"segments must be finite; row {bad_rows[0]} is {segments[bad_rows[0]]}")
        cell_size = float(cell_size)
        if not (math.isfinite(cell_size) and cell_size > 0.0):
            raise ValueError(f"cell_size must be finite and > 0, got {cell_size}")
        segments.flags.writeable = False
        self.segments = segments

        # Same expressions as brute_force_scan, so the kernel sees identical numbers.
        x0, y0 = segments[:, 0], segments[:, 1]
        ex, ey = segments[:, 2] - x0, segments[:, 3] - y0
        nonzero = (ex != 0.0) | (ey != 0.0)
        half_length = 0.5 * np.hypot(ex, ey)
        home = nonzero & (half_length <= 0.5 * HOME_MAX_CELLS * cell_size)
        far_reaching = nonzero & ~home

        mid_x = x0[home] + 0.5 * ex[home]
        mid_y = y0[home] + 0.5 * ey[home]
        origin_x = float(mid_x.min()) if mid_x.size else 0.0
        origin_y = float(mid_y.min()) if mid_y.size else 0.0
        width = float(mid_x.max()) - origin_x if mid_x.size else 0.0
        height = float(mid_y.max()) - origin_y if mid_y.size else 0.0
        while True:
            nx = int(width // cell_size) + 1
            ny = int(height // cell_size) + 1
            if nx * ny <= MAX_CELLS:
                break
            cell_size *= 2.0
        self.cell_size = cell_size

        cell_x = np.clip(np.floor((mid_x - origin_x) / cell_size), 0, nx - 1).astype(np.int64)
        cell_y = np.clip(np.floor((mid_y - origin_y) / cell_size), 0, ny - 1).astype(np.int64)
        cell = cell_y * nx + cell_x
        order = np.argsort(cell, kind="stable")
        cell_start = np.zeros(nx * ny + 1, dtype=np.int64)
        np.cumsum(np.bincount(cell, minlength=nx * ny), out=cell_start[1:])

        # Rows x0, y0, ex, ey: bucketed segments in cell order, then the far-reaching ones.
        rows = np.stack([x0, y0, ex, ey])
        columns = np.ascontiguousarray(
            np.concatenate([rows[:, home][:, order], rows[:, far_reaching]], axis=1))
        home_pad = float(half_length[home].max()) if mid_x.size else 0.0
        self._kernel_args = (origin_x, origin_y, cell_size, nx, ny, cell_start, columns,
                             int(home.sum()), home_pad)


class Lidar:
    """``n_rays`` beams evenly spread over ``fov_rad`` around the heading.

    ``angles`` runs from ``-fov/2`` to ``+fov/2`` inclusive; a full circle
    (``fov_rad >= 2*pi``) leaves out ``+pi`` so that no direction is duplicated, and a
    single beam points straight ahead (angle 0).
    """

    def __init__(self, n_rays: int, fov_rad: float, min_range: float, max_range: float):
        if isinstance(n_rays, bool) or not isinstance(n_rays, (int, np.integer)) or n_rays < 1:
            raise ValueError(f"n_rays must be an integer >= 1, got {n_rays!r}")
        fov_rad, min_range, max_range = float(fov_rad), float(min_range), float(max_range)
        for name, value in (("fov_rad", fov_rad), ("min_range", min_range), ("max_range", max_range)):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
        if not 0.0 < fov_rad <= 2.0 * math.pi:
            raise ValueError(f"fov_rad must be in (0, 2*pi], got {fov_rad}")
        if min_range < 0.0:
            raise ValueError(f"min_range must be >= 0, got {min_range}")
        if not min_range < max_range:
            raise ValueError(f"max_range must exceed min_range, got max_range={max_range}, "
                             f"min_range={min_range}")
        self.n_rays, self.fov_rad = int(n_rays), fov_rad
        self.min_range, self.max_range = min_range, max_range

        # step: angle between neighbours; period: beam positions per full turn.
        if self.n_rays == 1:
            angles, step = np.zeros(1), 2.0 * math.pi
        elif fov_rad >= 2.0 * math.pi:
            angles = np.linspace(-math.pi, math.pi, self.n_rays, endpoint=False)
            step = 2.0 * math.pi / self.n_rays
        else:
            angles = np.linspace(-0.5 * fov_rad, 0.5 * fov_rad, self.n_rays)
            step = fov_rad / (self.n_rays - 1)
        angles.flags.writeable = False
        self.angles = angles
        period = 2.0 * math.pi / step
        # Beam-index positions are wrapped into [cut - period, cut), cut mid-way in the blind gap.
        cut = 0.5 * (self.n_rays - 1 + period) if self.n_rays > 1 else period
        # np.cos/np.sin exactly as brute_force_scan computes them, for identical beams.
        beam_cos_sin = np.stack([np.cos(angles), np.sin(angles)])
        scratch = np.empty((8, BLOCK))
        self._kernel_args = (beam_cos_sin, step, period, cut, min_range, max_range, scratch)

    def scan(self, x: float, y: float, heading: float, walls: SegmentIndex,
             dynamic_segments: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """Distances (n_rays,) from (x, y) along world angles ``heading + angles``.

        ``dynamic_segments`` is a (K, 4) float64 array of extra ``[x0, y0, x1, y1]``
        segments for this call only. ``out`` (float64, shape (n_rays,)) is filled and
        returned instead of allocating a new array.
        """
        if out is None:
            out = np.empty(self.n_rays)
        if dynamic_segments is None:
            dynamic_segments = _NO_SEGMENTS
        _scan(float(x), float(y), float(heading), *self._kernel_args, *walls._kernel_args,
              dynamic_segments, out)
        return out


def brute_force_scan(x, y, heading, angles, segments, min_range, max_range) -> np.ndarray:
    """Reference scan: every beam against every ``[x0, y0, x1, y1]`` segment, plain numpy."""
    angles = np.asarray(angles, dtype=np.float64)
    segments = np.asarray(segments, dtype=np.float64)
    if segments.ndim != 2 or segments.shape[1] != 4:
        raise ValueError(f"segments must have shape (M, 4), got {segments.shape}")
    cos_h, sin_h = math.cos(heading), math.sin(heading)
    cos_a, sin_a = np.cos(angles), np.sin(angles)
    ux = (cos_h * cos_a - sin_h * sin_a)[:, None]
    uy = (sin_h * cos_a + cos_h * sin_a)[:, None]
    nearest = np.full(angles.shape, np.inf)
    for block in np.split(segments, range(1024, len(segments), 1024)):  # bounds memory
        ax, ay = block[:, 0] - x, block[:, 1] - y
        ex, ey = block[:, 2] - block[:, 0], block[:, 3] - block[:, 1]
        t_num = ax * ey - ay * ex
        denom = ux * ey - uy * ex
        s_num = ax * uy - ay * ux
        hit = (((denom > 0.0) & (t_num >= 0.0) & (s_num >= 0.0) & (s_num <= denom))
               | ((denom < 0.0) & (t_num <= 0.0) & (s_num <= 0.0) & (s_num >= denom)))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(hit, t_num / denom, np.inf)
        nearest = np.minimum(nearest, t.min(axis=1, initial=np.inf))
    return np.clip(nearest, min_range, max_range)


# error_model="numpy": no ZeroDivisionError checks, which would stop LLVM vectorising loops.
_jit = numba.njit(cache=True, error_model="numpy")


@numba.njit(cache=True, error_model="numpy", inline="always")
def _approx_atan2(y, x):
    """atan2 within 1.7e-6 rad via a minimax polynomial on [0, 1] (branch-free, SIMD-able)."""
    abs_x, abs_y = abs(x), abs(y)
    steep = abs_y > abs_x
    num, den = abs_y, abs_x
    if steep:
        num, den = abs_x, abs_y
    z = num / den
    z2 = z * z
    r = z * (0.9999772190219016 + z2 * (-0.3326228255612417 + z2 * (0.19354035850395482 + z2 * (
        -0.11642643292712905 + z2 * (0.05264729432258826 + z2 * -0.01171911217113289)))))
    if steep:
        r = 0.5 * math.pi - r
    if x < 0.0:
        r = math.pi - r
    return math.copysign(r, y)


@_jit
def _beam_ranges(x0, y0, ex, ey, px, py, phi0, step, period, cut, n_beams, reach2,
                 k0s, k1s, w0s, w1s):
    """For each segment, the beam-index ranges [k0, k1] and [w0, w1] that may hit it.

    Beam k points at angle phi0 + k*step. Empty ranges have k1 < k0 (w1 < w0).
    """
    per_radian = 1.0 / step
    slack = ANGLE_SLACK * per_radian
    last = n_beams - 1.0
    for j in range(x0.shape[0]):
        ax = x0[j] - px
        ay = y0[j] - py
        bx = ax + ex[j]
        by = ay + ey[j]
        mx = ax + 0.5 * ex[j]
        my = ay + 0.5 * ey[j]
        t_num = ax * ey[j] - ay * ex[j]
        size_a = abs(ax) + abs(ay)
        size_b = abs(bx) + abs(by)
        size_e = abs(ex[j]) + abs(ey[j])
        # Seen from p, each end lies within angle alpha of the midpoint direction, where
        # tan(alpha) = |m x a| / (m . a) = |t_num| / 2 / (m . a); alpha <= tan(alpha).
        centre = _approx_atan2(my, mx)
        nearer_dot = min(mx * ax + my * ay, mx * bx + my * by)
        half_width = 0.5 * abs(t_num) / nearer_dot
        first = (centre - half_width - phi0) * per_radian
        if first < cut - period:
            first += period
        if first >= cut:
            first -= period
        lo = first - slack
        hi = first + 2.0 * half_width * per_radian + slack
        k0 = max(np.ceil(lo), 0.0)
        k1 = min(np.floor(hi), last)
        # Beams reached by wrapping once around the circle, either way.
        w0, w1 = 0.0, -1.0
        if hi >= period:
            w1 = min(np.floor(hi - period), last)
        elif lo < 0.0:
            w0, w1 = max(np.ceil(lo + period), 0.0), last
        # All beams when the bound does not apply (segment spans >= 90 deg either side of
        # its midpoint) or rounding could flip hits: sensor on/near the line or an end point.
        if (nearer_dot <= 0.0 or abs(t_num) <= 1e-12 * size_a * size_e
                or min(size_a, size_b) <= 1e-8 * (size_a + size_e)):
            k0, k1, w0, w1 = 0.0, last, 0.0, -1.0
        # Provably only hits beyond max_range: nearest point farther (squared distances,
        # no division), and every hit t is well conditioned (relative rounding < 1e-9)
        # because the segment's line stays clear of the sensor.
        ee = ex[j] * ex[j] + ey[j] * ey[j]
        along = -(ax * ex[j] + ay * ey[j])
        beyond = t_num * t_num > reach2 * ee
        if along <= 0.0:
            beyond = ax * ax + ay * ay > reach2
        if along >= ee:
            beyond = bx * bx + by * by > reach2
        if ee == 0.0 or (beyond and abs(t_num) > 1e-6 * (size_a + size_e) * size_e):
            k1, w1 = -1.0, -1.0
        k0s[j] = k0
        k1s[j] = k1
        w0s[j] = w0
        w1s[j] = w1


@_jit
def _hit_beams(x0, y0, ex, ey, px, py, cos_h, sin_h, beam_cos_sin, k0s, k1s, w0s, w1s, nearest):
    """Exact ray-segment test for the beams in `ranges`; keeps the nearest t per beam."""
    for j in range(x0.shape[0]):
        if k1s[j] < k0s[j] and w1s[j] < w0s[j]:
            continue
        k0, k1, w0, w1 = int(k0s[j]), int(k1s[j]), int(w0s[j]), int(w1s[j])
        ax = x0[j] - px
        ay = y0[j] - py
        t_num = ax * ey[j] - ay * ex[j]
        for lo, hi in ((k0, k1), (w0, w1)):
            for k in range(lo, hi + 1):
                ux = cos_h * beam_cos_sin[0, k] - sin_h * beam_cos_sin[1, k]
                uy = sin_h * beam_cos_sin[0, k] + cos_h * beam_cos_sin[1, k]
                denom = ux * ey[j] - uy * ex[j]
                s_num = ax * uy - ay * ux
                if denom > 0.0:
                    hit = t_num >= 0.0 and s_num >= 0.0 and s_num <= denom
                else:
                    hit = denom < 0.0 and t_num <= 0.0 and s_num <= 0.0 and s_num >= denom
                if hit:
                    t = t_num / denom
                    if t < nearest[k]:
                        nearest[k] = t


@_jit
def _sweep(columns, start, stop, px, py, cos_h, sin_h, phi0, step, period, cut,
           beam_cos_sin, reach2, scratch, nearest):
    """Splat segments columns[:, start:stop] onto the beams, one block at a time."""
    n_beams = beam_cos_sin.shape[1]
    k0s, k1s, w0s, w1s = scratch[4], scratch[5], scratch[6], scratch[7]
    for lo in range(start, stop, BLOCK):
        hi = min(lo + BLOCK, stop)
        x0, y0 = columns[0, lo:hi], columns[1, lo:hi]
        ex, ey = columns[2, lo:hi], columns[3, lo:hi]
        _beam_ranges(x0, y0, ex, ey, px, py, phi0, step, period, cut, n_beams, reach2,
                     k0s, k1s, w0s, w1s)
        _hit_beams(x0, y0, ex, ey, px, py, cos_h, sin_h, beam_cos_sin, k0s, k1s, w0s, w1s, nearest)


@_jit
def _scan(x, y, heading, beam_cos_sin, step, period, cut, min_range, max_range, scratch,
          origin_x, origin_y, cell_size, nx, ny, cell_start, columns, n_home, home_pad,
          dynamic, out):
    n_beams = beam_cos_sin.shape[1]
    if out.shape[0] != n_beams:
        raise ValueError("out must have shape (n_rays,)")
    if dynamic.shape[1] != 4:
        raise ValueError("dynamic_segments must have shape (K, 4)")
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(heading)):
        raise ValueError("x, y and heading must be finite")
    cos_h = math.cos(heading)
    sin_h = math.sin(heading)
    # Angle of beam 0 taken from its actual direction vector, so indices match the beams.
    phi0 = math.atan2(sin_h * beam_cos_sin[0, 0] + cos_h * beam_cos_sin[1, 0],
                      cos_h * beam_cos_sin[0, 0] - sin_h * beam_cos_sin[1, 0])
    reach = max_range * (1.0 + 1e-8)
    reach2 = reach * reach
    out[:] = np.inf

    # Cells whose segments (midpoint within home_pad of every point) can come within reach.
    box = (reach + home_pad) * (1.0 + 1e-8) + 1e-9 * (cell_size + abs(x) + abs(y))
    cx0 = int(max(np.floor((x - box - origin_x) / cell_size), 0.0))
    cx1 = int(min(np.floor((x + box - origin_x) / cell_size), nx - 1.0))
    cy0 = int(max(np.floor((y - box - origin_y) / cell_size), 0.0))
    cy1 = int(min(np.floor((y + box - origin_y) / cell_size), ny - 1.0))
    if cx0 <= cx1:
        for cy in range(cy0, cy1 + 1):
            _sweep(columns, cell_start[cy * nx + cx0], cell_start[cy * nx + cx1 + 1],
                   x, y, cos_h, sin_h, phi0, step, period, cut, beam_cos_sin, reach2, scratch, out)
    _sweep(columns, n_home, columns.shape[1], x, y, cos_h, sin_h, phi0, step, period, cut,
           beam_cos_sin, reach2, scratch, out)

    # Dynamic segments, converted block-wise to the same x0, y0, ex, ey layout.
    for lo in range(0, dynamic.shape[0], BLOCK):
        count = min(BLOCK, dynamic.shape[0] - lo)
        for i in range(count):
            segment = dynamic[lo + i]
            if not (math.isfinite(segment[0]) and math.isfinite(segment[1])
                    and math.isfinite(segment[2]) and math.isfinite(segment[3])):
                raise ValueError("dynamic_segments must be finite")
            scratch[0, i] = segment[0]
            scratch[1, i] = segment[1]
            scratch[2, i] = segment[2] - segment[0]
            scratch[3, i] = segment[3] - segment[1]
        _sweep(scratch[:4], 0, count, x, y, cos_h, sin_h, phi0, step, period, cut,
               beam_cos_sin, reach2, scratch, out)

    for k in range(n_beams):
        out[k] = min(max(out[k], min_range), max_range)
    return out
