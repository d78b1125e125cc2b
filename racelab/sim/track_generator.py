"""Seeded random closed tracks, CarRacing-style, for evaluation on tracks a policy has never seen.

Method (after Gymnasium's CarRacing track generator): ``n_corners`` control points are placed
around a circle, point k at the jittered angle ``2*pi*(k + U(-0.3, 0.3)) / n_corners`` and a
random radius ``U(0.35, 1)`` (``np.random.default_rng(seed)``). Track's periodic cubic spline
smooths the polygon, the loop is scaled uniformly so its centerline is ``length_m`` long, and it
gets the constant width ``width_m``. A draw is kept only if it passes every Track check (no
self-crossing, no boundary fold) and is comfortably drivable: a centerline radius of at least 1.5
half widths everywhere, and parts of the loop that are not neighbours along it at least ~2 such
radii apart. Otherwise the next draw is taken from the same generator, so a seed always gives the
same track, bit for bit. The loops run counter-clockwise and start at the control point at angle ~0.

`checkpoint_track` is CarRacing-v3's own method instead (TileRace-v1's tracks, at its 0.107 m per
unit): 12 checkpoints around a circle, then a path that steers towards the next one with a
limited turn per step, traced until it closes on itself (see its docstring).

    python -m racelab.sim.track_generator --seed 7 --length 120 --width 2.2 --out /tmp/random7.csv
"""
from __future__ import annotations

import argparse
import math

import numpy as np
from scipy.spatial import cKDTree

from racelab.sim.track import Track, TrackFileError

MAX_DRAWS = 1000
MIN_RADIUS_HALF_WIDTHS = 1.5   # tightest centerline radius, in half widths
CLEARANCE = 0.95               # non-neighbouring parts keep >= this * 2 * min radius apart


def fit_length(xy, length_m: float, w_right, w_left, name: str = "track") -> Track:
    """A Track of the closed centerline `xy` scaled uniformly (about its first point) to `length_m`.

    The spline of a uniformly scaled polygon is the scaled spline, so its length scales linearly:
    a first measurement (with negligible widths, so only the shape is checked) gives the scale, a
    second one at the final size (Track measures its 0.1 m resampling) corrects the last 1e-4.
    """
    xy = np.asarray(xy, dtype=np.float64)
    xy = xy - xy[0]
    tiny = np.full(len(xy), 1e-6 * float(np.ptp(xy, axis=0).max()))
    xy = xy * (length_m / Track(xy, tiny, tiny, name=name).length)
    w_right = np.broadcast_to(np.asarray(w_right, dtype=np.float64), (len(xy),))
    w_left = np.broadcast_to(np.asarray(w_left, dtype=np.float64), (len(xy),))
    xy = xy * (length_m / Track(xy, w_right, w_left, name=name).length)
    return Track(xy, w_right, w_left, name=name)


def resample(track: Track, spacing_m: float = 0.5):
    """(xy, w_right, w_left, s): the track every ~spacing_m metres, rounded to 0.1 mm as in a file."""
    n = max(20, round(track.length / spacing_m))
    s = np.arange(n) * (track.length / n)
    closed_s = np.append(track.s, track.length)

    def at(values):
        return np.interp(s, closed_s, np.append(values, values[0]))

    xy = np.stack([at(track.xy[:, 0]), at(track.xy[:, 1])], axis=1)
    return np.round(xy, 4), np.round(at(track.w_right), 4), np.round(at(track.w_left), 4), s


def drivability_problem(track: Track, half_width: float) -> str | None:
    """Why a track is not comfortably drivable (tight radius, parts too close), or None."""
    r_min = MIN_RADIUS_HALF_WIDTHS * half_width
    radius = 1.0 / max(float(np.abs(track.curvature).max()), 1e-12)
    if radius < r_min:
        return f"centerline radius {radius:.2f} m is below {r_min:.2f} m"
    pairs = cKDTree(track.xy).query_pairs(CLEARANCE * 2.0 * r_min, output_type="ndarray")
    if len(pairs):
        gap = np.abs(track.s[pairs[:, 0]] - track.s[pairs[:, 1]])
        arc = np.minimum(gap, track.length - gap)
        if np.any(arc > math.pi * r_min):
            return "two parts of the loop come too close to each other"
    return None


def random_track(seed: int, length_m: float = 60.0, width_m: float = 2.0, n_corners: int = 12,
                 name: str | None = None) -> Track:
    """A random closed track of `length_m` metres and constant width `width_m`; same seed, same track."""
    rng = np.random.default_rng(seed)
    name = name or f"random_{seed}"
    k = np.arange(n_corners)
    r_min = MIN_RADIUS_HALF_WIDTHS * width_m / 2
    for _ in range(MAX_DRAWS):
        angles = 2.0 * np.pi * (k + rng.uniform(-0.3, 0.3, n_corners)) / n_corners
        radii = rng.uniform(0.35, 1.0, n_corners)
        xy = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
        try:
            shape = Track(xy, np.full(n_corners, 1e-6), np.full(n_corners, 1e-6), name=name)
            if length_m / shape.length < r_min * np.abs(shape.curvature).max():
                continue  # too tight once scaled: skip the full-size checks
            track = fit_length(xy, length_m, width_m / 2, width_m / 2, name=name)
        except TrackFileError:
            continue
        if drivability_problem(track, width_m / 2) is None:
            return track
    raise RuntimeError(f"no drivable track in {MAX_DRAWS} draws for seed {seed} "
                       f"(length {length_m} m, width {width_m} m, {n_corners} corners)")


# CarRacing-v3's track constants at 0.107 m per unit (`racelab.sim.vehicle.CARRACING_M_PER_UNIT`).
CHECKPOINTS = 12
CHECKPOINT_RADIUS_M = 150.0 * 0.107     # its TRACK_RAD: 900 / 6 units
CHECKPOINT_STEP_M = 3.5 * 0.107         # its TRACK_DETAIL_STEP: 21 / 6 units, one tile each
CHECKPOINT_TURN_RAD = 0.31              # its TRACK_TURN_RATE: the most the heading turns per step
CHECKPOINT_TURN_PER_M = 0.006 / 0.107   # the turn per step per metre the next checkpoint lies to the side
CHECKPOINT_DEAD_BAND_M = 0.05 * 0.107   # no turn while it lies within this of straight ahead
CHECKPOINT_MAX_STEPS = 2500
CHECKPOINT_LAPS = 4                     # laps traced before the last complete one is cut out


def checkpoint_track(seed: int, width_m: float = 80 / 6 * 0.107, name: str | None = None) -> Track:
    """A CarRacing-v3 track, in metres: same seed, same track (though not CarRacing's own for
    that seed: the random streams differ).

    CarRacing's method: checkpoint k of `CHECKPOINTS` lies at angle ``2 pi k / 12 + U(0, 2 pi / 12)``
    and radius ``U(R / 3, R)`` (R = `CHECKPOINT_RADIUS_M`), except the first (angle 0) and the last
    (angle 2 pi 11/12), both at 1.5 R. A point starts at (1.5 R, 0) heading +y and moves
    `CHECKPOINT_STEP_M` per step; each step its heading turns towards the next checkpoint ahead
    (in angle around the centre) by ``min(CHECKPOINT_TURN_RAD, CHECKPOINT_TURN_PER_M |p|)``, p
    the checkpoint's offset to the side. After `CHECKPOINT_LAPS` laps the last full lap between
    two crossings of the angle -pi/12 is the track, kept if its ends meet within a step sideways
    and it passes Track's checks (no self-crossing); otherwise the next draw, as CarRacing's
    ``reset`` redraws. The road is `width_m` wide (CarRacing's 13.3 units)."""
    rng = np.random.default_rng(seed)
    for _ in range(MAX_DRAWS):
        xy = _checkpoint_loop(rng)
        if xy is None:
            continue
        half = np.full(len(xy), width_m / 2)
        try:
            return Track(xy, half, half, name=name or f"checkpoint_{seed}")
        except TrackFileError:
            continue
    raise RuntimeError(f"no checkpoint track in {MAX_DRAWS} draws for seed {seed}")


def _checkpoint_loop(rng: np.random.Generator) -> np.ndarray | None:
    """One draw of `checkpoint_track`'s method: the loop's points, or None if it does not close."""
    n, radius = CHECKPOINTS, CHECKPOINT_RADIUS_M
    k = np.arange(n)
    draws = rng.uniform(size=(n, 2))  # per checkpoint: its angle's jitter, its radius
    angles = 2 * math.pi * (k + draws[:, 0]) / n
    radii = radius / 3 + draws[:, 1] * (radius - radius / 3)
    angles[0], angles[-1] = 0.0, 2 * math.pi * (n - 1) / n
    radii[0] = radii[-1] = 1.5 * radius
    targets = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
    start_angle = -math.pi / n
    x, y, heading = 1.5 * radius, 0.0, 0.0  # heading: the normal to the motion (CarRacing's beta)
    target, laps, past_half = 0, 0, False
    points, around = [], []
    for _ in range(CHECKPOINT_MAX_STEPS):
        alpha = math.atan2(y, x)
        if past_half and alpha > 0:
            laps, past_half = laps + 1, False
        if alpha < 0:
            past_half, alpha = True, alpha + 2 * math.pi
        # the next checkpoint at or beyond alpha; past the last one, alpha counts from -2 pi
        while alpha > angles[target % n]:
            target += 1
            if target % n == 0:
                alpha -= 2 * math.pi
        side = (math.cos(heading) * (targets[target % n, 0] - x) + math.sin(heading) * (targets[target % n, 1] - y))
        while heading - alpha > 1.5 * math.pi:
            heading -= 2 * math.pi
        while heading - alpha < -1.5 * math.pi:
            heading += 2 * math.pi
        step = (-math.sin(heading) * CHECKPOINT_STEP_M, math.cos(heading) * CHECKPOINT_STEP_M)  # before the turn
        if abs(side) > CHECKPOINT_DEAD_BAND_M:
            heading -= math.copysign(min(CHECKPOINT_TURN_RAD, CHECKPOINT_TURN_PER_M * abs(side)), side)
        x, y = x + step[0], y + step[1]
        points.append((x, y))
        around.append(alpha)
        if laps > CHECKPOINT_LAPS:
            break
    around = np.array(around)
    crossings = np.flatnonzero((around[1:] > start_angle) & (around[:-1] <= start_angle)) + 1
    if len(crossings) < 2:
        return None
    loop = np.array(points[crossings[-2]:crossings[-1] - 1])
    if len(loop) < 3:
        return None
    ahead = loop[1] - loop[0]
    normal = np.array([-ahead[1], ahead[0]]) / np.hypot(*ahead)
    if abs(float(normal @ (loop[-1] - loop[0]))) > CHECKPOINT_STEP_M:
        return None  # the ends do not meet
    return loop


def belt_points(small_radius_m: float, large_radius_m: float, distance_m: float, spacing_m: float = 0.4,
                noise_m: float = 0.0, seed: int = 0) -> np.ndarray:
    """Points of a belt round two circles: a hairpin of radius `small_radius_m` at the origin, a
    wide turn of `large_radius_m` whose centre is `distance_m` along +x, and the two straight legs
    tangent to both (they diverge by 2 asin((R - r) / D)); counter-clockwise, about `spacing_m`
    apart, each moved along its normal by N(0, noise_m) noise (seeded), as a traced map gives them.

    With r < the half width the inner edge of the hairpin folds (a real hairpin); with R = r the
    legs run parallel, 2 r apart."""
    small, big = (np.zeros(2), small_radius_m), (np.array([distance_m, 0.0]), large_radius_m)
    alpha = math.asin((large_radius_m - small_radius_m) / distance_m)
    phi = math.pi / 2 + alpha  # both circles' tangent points lie at angles +-phi from their centres

    def at(circle, angle):
        return circle[0] + circle[1] * np.array([math.cos(angle), math.sin(angle)])

    # (circle, start angle, turn) for an arc, (start, end) for a leg; counter-clockwise.
    pieces = [(big, -phi, math.pi + 2 * alpha), (at(big, phi), at(small, phi)),
              (small, phi, math.pi - 2 * alpha), (at(small, -phi), at(big, -phi))]
    lengths = [p[0][1] * p[2] if len(p) == 3 else float(np.hypot(*(p[1] - p[0]))) for p in pieces]
    n = max(20, round(sum(lengths) / spacing_m))
    s = np.arange(n) * (sum(lengths) / n)
    xy, normal = np.empty((n, 2)), np.empty((n, 2))
    for piece, start, length in zip(pieces, np.cumsum([0.0] + lengths[:-1]), lengths):
        pick = (s >= start) & (s < start + length)
        t = s[pick] - start
        if len(piece) == 3:
            (centre, radius), phase, _ = piece
            radial = np.stack([np.cos(phase + t / radius), np.sin(phase + t / radius)], axis=1)
            xy[pick], normal[pick] = centre + radius * radial, -radial
        else:
            direction = (piece[1] - piece[0]) / length
            xy[pick], normal[pick] = piece[0] + t[:, None] * direction, (-direction[1], direction[0])
    noise = np.random.default_rng(seed).normal(0.0, noise_m, n) if noise_m > 0 else np.zeros(n)
    return xy + normal * noise[:, None]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Write a seeded random track as a centerline CSV.")
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--length", type=float, default=60.0, help="centerline length in metres")
    parser.add_argument("--width", type=float, default=2.0, help="track width in metres")
    parser.add_argument("--corners", type=int, default=12)
    parser.add_argument("--out", required=True, help="CSV path to write")
    args = parser.parse_args(argv)
    track = random_track(args.seed, args.length, args.width, args.corners)
    xy, w_right, w_left, _ = resample(track)
    Track(xy, w_right, w_left, name=track.name).to_csv(args.out)
    print(f"{args.out}: {Track.from_csv(args.out)!r}")


if __name__ == "__main__":
    main()
