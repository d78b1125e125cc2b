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
