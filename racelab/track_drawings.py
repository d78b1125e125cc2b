"""The project's own drawings of the tracks used in the papers, written to data/tracks/NAME.csv.

Each track is a short closed polyline of hand-placed control points (metres, roughly at the final
scale), smoothed by Track's periodic cubic spline, then scaled uniformly so that the centerline has
the published length. The shapes are approximations drawn for this kit, not survey data; lengths
(within 0.1 %) and widths are the published figures. Regenerate the files with

    python -m racelab.track_drawings            # writes data/tracks/*.csv and prints a summary
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np

from racelab.paths import TRACKS_DIR
from racelab.track import Track
from racelab.track_generator import fit_length, random_track

SPACING_M = 0.5          # distance between the points written to a file
LENGTH_TOLERANCE = 1e-3  # written track length vs the published one


class Drawing(NamedTuple):
    points: Sequence[tuple[float, float]] | Callable[[], np.ndarray]  # closed loop, first point = start
    width: float | Sequence[tuple[float, float]]  # total width, or (fraction of the lap, width) knots
    length: float                                 # published centerline length (m)
    about: str                                    # what it is and where it comes from


TRACKS: dict[str, Drawing] = {
    "columbia": Drawing(
        [(0.0, 0.0), (-4.0, 0.0), (-8.0, 0.0),            # start straight (heading west: clockwise)
         (-10.5, 0.7), (-12.0, 2.5), (-12.5, 5.0),          # long wide right turn
         (-12.3, 8.0), (-11.0, 10.5), (-8.5, 11.8),         # ... sweeping on to the back straight
         (-5.5, 12.0), (-3.0, 11.2), (0.0, 10.6),           # back straight, a gentle bend inwards
         (3.0, 11.2), (6.0, 12.0), (9.0, 11.6),
         (11.2, 10.0), (12.3, 7.5), (12.2, 4.5),            # long wide right turn at the east end
         (11.0, 2.0), (8.5, 0.4), (4.0, 0.0)],
        3.55, 61.20, "Columbia, F1TENTH race track: long wide turns, clockwise (paper 001, Fig. 6.1)"),
    "austria": Drawing(
        [(0.0, 0.0), (3.12, -0.83),                          # pit straight
         (3.92, -0.88), (4.68, -0.61), (5.27, -0.05),        # T1, sharp left
         (8.33, 4.32), (11.39, 8.69), (14.45, 13.06),        # long uphill straight
         (14.73, 13.77), (14.68, 14.53), (14.3, 15.19), (13.66, 15.62), (12.91, 15.73),  # T3 hairpin
         (8.26, 15.32), (3.61, 14.91), (-1.04, 14.5),        # second long straight
         (-1.79, 14.25), (-2.35, 13.69), (-2.59, 12.93), (-2.46, 12.15), (-1.98, 11.51),  # T4
         (-0.83, 10.54), (-0.15, 10.17), (0.63, 10.08), (2.62, 10.26),                    # down to T5
         (3.39, 10.16), (4.05, 9.74), (4.47, 9.08), (4.57, 8.31), (4.33, 7.57),          # T5-T6, right
         (3.33, 5.83), (2.84, 5.28), (2.16, 4.98), (1.42, 4.97), (0.74, 5.26),            # right
         (-0.08, 5.83), (-0.76, 6.17), (-1.51, 6.28), (-2.8, 6.28),                       # short straight
         (-3.7, 6.04), (-4.36, 5.38), (-4.6, 4.48), (-4.6, 2.77),                         # T7, left
         (-4.41, 1.92), (-3.88, 1.23), (-3.12, 0.83)],                                    # T9 onto the pit straight
        1.9, 79.45, "Austria: a scaled Red Bull Ring (mirrored: counter-clockwise), F1TENTH (paper 001, Fig. 6.2)"),
    "treitlstrasse": Drawing(
        [(0.0, 0.0), (3.5, 0.0), (7.0, 0.0),                 # start straight, widest (1.35 m)
         (7.65, 0.17), (8.13, 0.65), (8.3, 1.3), (8.3, 4.8), (8.13, 5.45), (7.65, 5.93), (7.0, 6.1),
         (3.5, 6.1), (2.9, 5.94), (2.46, 5.5), (2.3, 4.9),   # left, then down into the notch
         (2.3, 3.9), (2.14, 3.3), (1.7, 2.86), (1.1, 2.7),   # right, onto the narrow corridor
         (-0.4, 2.7), (-0.76, 2.76), (-1.09, 2.92), (-1.46, 3.08), (-1.86, 3.08), (-2.24, 2.92),
         (-2.56, 2.76), (-2.92, 2.7),                        # narrow chicane (0.90 m)
         (-4.34, 2.7), (-4.99, 2.53), (-5.47, 2.05), (-5.64, 1.35), (-5.47, 0.65), (-4.99, 0.17), (-4.34, 0.0)],
        [(0.0, 1.35), (0.35, 1.20), (0.62, 0.90), (0.70, 0.90), (0.88, 1.20)], 51.65,
        "Treitlstrasse, TU Wien corridor track, width 1.35 m at the start to 0.90 m (paper 001, Fig. 6.3)"),
    "ciirc": Drawing(
        [(0.0, 0.0), (4.5, 0.0), (9.0, 0.0), (13.5, 0.0),   # the 15 m start straight
         (14.98, 0.62), (15.6, 2.1), (14.98, 3.58), (13.5, 4.2),  # wide 180 degree left turn
         (8.1, 4.2), (2.7, 4.2),                             # back straight
         (2.02, 4.05), (1.47, 3.63), (1.28, 3.40),           # chicane: left ...
         (0.73, 2.98), (0.05, 2.83),                         # ... right, straight into
         (-0.98, 2.43), (-1.40, 1.40), (-0.98, 0.37)],       # the tight left hairpin
        1.9, 38.20, "CIIRC, CTU Prague F1TENTH track (paper 001, Fig. 6.4)"),
    "reinvent2019_wide": Drawing(
        [(0.0, 0.0), (2.0, -0.1), (3.6, 0.2), (4.6, 1.0), (4.9, 2.2), (4.4, 3.3), (3.2, 3.9),
         (1.5, 4.0), (0.0, 3.6), (-1.5, 3.9), (-3.0, 4.0), (-4.2, 3.4), (-4.7, 2.2), (-4.3, 0.9), (-2.5, 0.1)],
        1.07, 16.64, "AWS DeepRacer A-Z Speedway (reInvent2019_wide), a wide loop (paper 002)"),
    "reinvent2019_track": Drawing(
        [(0.0, 0.0), (1.5, 0.0), (4.0, 0.67), (5.83, 2.5), (5.97, 2.95), (5.91, 3.43), (5.66, 3.83), (5.25, 4.08),
         (4.5, 4.36), (4.17, 4.45), (3.82, 4.48), (3.12, 4.67), (2.61, 5.18), (2.29, 5.55), (1.87, 5.79),
         (-1.94, 7.18), (-5.75, 8.57), (-9.57, 9.96), (-10.15, 10.02), (-10.68, 9.8), (-11.06, 9.36),
         (-11.18, 8.79), (-11.02, 8.23), (-9.36, 5.36), (-7.71, 2.5), (-5.88, 0.67), (-3.38, 0.0)],
        1.07, 23.12, "AWS DeepRacer re:Invent 2019 Smile Speedway (reInvent2019_track) (paper 002)"),
    "new_york": Drawing(
        [(0.0, 0.0), (1.54, 0.0), (1.94, 0.11), (2.23, 0.4), (2.34, 0.8), (2.34, 2.0), (2.26, 2.34),
         (2.05, 2.61), (1.84, 2.89), (1.76, 3.23), (1.76, 3.83), (1.66, 4.23), (1.36, 4.52), (0.96, 4.63),
         (-0.24, 4.63), (-0.59, 4.72), (-0.84, 4.98), (-0.94, 5.33), (-0.94, 5.83), (-1.03, 6.18),
         (-1.29, 6.43), (-1.64, 6.53), (-1.99, 6.43), (-2.24, 6.18), (-2.34, 5.83), (-2.34, 0.8),
         (-2.23, 0.4), (-1.94, 0.11), (-1.54, 0.0)],
        0.76, 21.88, "AWS DeepRacer Empire City (New_York_Track), tighter turns (paper 002)"),
    "silverstone1967": Drawing(
        [(0, 0), (3.88, 1.89), (7.76, 3.79),  # pit straight (start line after Woodcote)
         (9.82, 4.25), (11.02, 3.96), (11.96, 3.16), (12.79, 1.22),  # Copse
         (13.71, -4.01), (14.64, -9.25),  # run down to Maggotts
         (14.78, -9.88), (15.05, -10.6), (15.37, -11.17), (16.69, -13.29),  # Maggotts, left
         (17.19, -14.62), (17.16, -15.46), (16.8, -16.22), (15.73, -17.16),  # Becketts, one right sweep
         (15.11, -17.59), (14.5, -18.23), (14.12, -18.89),  # Chapel, left
         (12.07, -23.1), (10.01, -27.32), (7.96, -31.53), (5.9, -35.74),  # Hangar Straight
         (4.63, -37.25), (3.56, -37.69), (2.4, -37.57), (0.76, -36.46),  # Stowe
         (-2.7, -32.61), (-6.16, -28.77),  # down to Club
         (-6.98, -27.49), (-7.19, -26.63), (-7.1, -25.74), (-6.47, -24.36),  # Club
         (-3.79, -20.39),  # to Abbey
         (-2.93, -18.75), (-2.59, -16.61), (-2.9, -14.79),  # Abbey, a fast left
         (-4.13, -10.49), (-5.36, -6.2),  # past Bridge to Woodcote
         (-5.54, -4.59), (-5.32, -3.67), (-4.81, -2.87), (-3.53, -1.89)],  # Woodcote
        1.8, 117.78, "Silverstone 1967 GP circuit (4.711 km) scaled 1:40, clockwise (paper 000, Fig. 3)"),
    "monza": Drawing(
        [(0, 0), (0.7, 7.5), (1.25, 14),  # main straight (start line)
         (1.46, 14.85), (1.73, 15.29), (2.12, 15.63), (2.93, 15.98), (3.22, 16.06), (4.13, 16.48),  # Rettifilo chicane, right-left
         (4.55, 16.89), (4.81, 17.43), (4.9, 18.43),
         (4.6, 21), (4.5, 23),
         (4.7, 25), (5.3, 26.6), (6.3, 27.9), (7.7, 29), (9.2, 29.7), (11, 30.2),  # Curva Grande, a long right sweep
         (15, 30.75), (18.6, 31.1),
         (19.34, 31.27), (20.05, 31.78), (20.45, 32.42), (20.58, 32.69), (20.9, 33.23), (21.46, 33.71),  # Roggia chicane, left-right
         (22.05, 33.94),
         (25.3, 34.4),
         (26.77, 34.47), (27.57, 34.15), (28.16, 33.51), (28.61, 32.11),  # first Lesmo, right
         (28.83, 29.82),
         (28.92, 28.82), (28.88, 27.96), (28.72, 27.48), (28.42, 27.06), (27.75, 26.52),  # second Lesmo, right
         (24, 23.7), (19.5, 19.9), (14.5, 15.6), (10, 11.3),  # Serraglio straight
         (9.54, 10.78), (9.25, 10.03), (9.25, 9.34), (9.28, 9.04), (9.28, 8.41), (9.05, 7.71),  # Ascari esses, left-right-left
         (8.67, 7.21), (8.46, 6.99), (8.08, 6.52), (7.77, 5.87), (7.64, 5.27),
         (7.5, 2), (6.4, -6.5), (5.2, -16),  # back straight
         (4.9, -17.8), (4.2, -19), (3.1, -19.6), (1.8, -19.5), (0.6, -18.7), (-0.3, -17.3),  # Parabolica, 180 degrees right
         (-0.75, -15.5), (-0.9, -13.2),
         (-0.88, -11), (-0.45, -5.5)],  # back to the line
        1.8, 144.83, "Monza GP circuit (5.793 km) scaled 1:40, clockwise (paper 000, Fig. 3)"),
    "default": Drawing(
        [(0.0, 0.0), (3.22, 0.0)],
        2.0, 60.0, "the kit's default track: a straight, a fast sweeper, a hairpin and an S-bend"),
    "carracing": Drawing(
        lambda: random_track(seed=2024, length_m=150.0, width_m=1.7).xy,
        1.7, 150.0, "a CarRacing-style random loop (track_generator seed 2024), CarRacing scaled ~1:8 (paper 003)"),
}


def _widths(spec, fraction: np.ndarray) -> np.ndarray:
    """Total width at lap fractions: constant, or smooth (cosine) between periodic knots."""
    if np.isscalar(spec):
        return np.full(len(fraction), float(spec))
    knots = np.array(spec, dtype=np.float64)
    f = np.append(knots[:, 0], knots[0, 0] + 1.0)
    w = np.append(knots[:, 1], knots[0, 1])
    i = np.clip(np.searchsorted(f, fraction, side="right") - 1, 0, len(knots) - 1)
    t = (fraction - f[i]) / (f[i + 1] - f[i])
    return w[i] + (w[i + 1] - w[i]) * (1.0 - np.cos(np.pi * t)) / 2.0


def draw(name: str) -> Track:
    """The drawn track `name`: spline through the control points, scaled to the published length,
    resampled every ~SPACING_M metres and rounded as written to a file (4 decimals)."""
    points, width, length, _ = TRACKS[name]
    shape = fit_length(points() if callable(points) else points, length, 1e-3, 1e-3, name=name)
    n = round(length / SPACING_M)
    s = np.arange(n) * (shape.length / n)
    closed_s = np.append(shape.s, shape.length)
    xy = np.stack([np.interp(s, closed_s, np.append(c, c[0])) for c in shape.xy.T], axis=1)
    half = _widths(width, s / shape.length) / 2.0
    half = np.round(half, 4)
    track = Track(np.round(xy, 4), half, half, name=name)
    xy = xy * (length / track.length)  # the spline of scaled points is the scaled spline: exact
    track = Track(np.round(xy, 4), half, half, name=name)
    if abs(track.length / length - 1.0) > LENGTH_TOLERANCE:
        raise RuntimeError(f"{name}: drawn length {track.length:.3f} m, published {length} m")
    return track


def write_tracks(out_dir: str | Path = TRACKS_DIR, names: Sequence[str] | None = None) -> list[Path]:
    """Draw the tracks and write them as out_dir/NAME.csv; returns the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in names or TRACKS:
        path = out_dir / f"{name}.csv"
        draw(name).to_csv(path)
        check = Track.from_csv(path)  # what a user gets back from the file
        if abs(check.length / TRACKS[name].length - 1.0) > LENGTH_TOLERANCE:
            raise RuntimeError(f"{path}: reloads with length {check.length:.3f} m")
        paths.append(path)
    return paths


def main() -> None:
    for path in write_tracks():
        t = Track.from_csv(path)
        inner = np.where(t.curvature > 0, t.w_left, t.w_right)
        radius = 1.0 / np.maximum(np.abs(t.curvature), 1e-12)
        print(f"{t.name:20s} {t.length:8.2f} m  width {t.min_width:.2f}-{t.max_width:.2f} m  "
              f"{'clockwise' if t.clockwise else 'counter-clockwise':17s}  min radius {radius.min():5.2f} m "
              f"(inner edge {np.min(radius - inner):5.2f} m)  {len(t._input[0])} points", file=sys.stdout)


if __name__ == "__main__":
    main()
