"""The project's own drawings of the tracks used in the papers, written to data/tracks/NAME.csv.

Each track is a short closed polyline of hand-placed control points (metres, roughly at the final
scale), smoothed by Track's periodic cubic spline, then scaled uniformly so that the centerline has
the published length. The shapes are approximations drawn for this kit, not survey data; lengths
(within 0.1 %) and widths are the published figures. Regenerate the files with

    python -m racelab.sim.track_drawings            # writes data/tracks/*.csv and prints a summary
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np

from racelab.paths import TRACKS_DIR
from racelab.sim.track import Track
from racelab.sim.track_generator import fit_length, random_track, resample

SPACING_M = 0.5          # distance between the points written to a file
LENGTH_TOLERANCE = 1e-3  # written track length vs the published one


class Drawing(NamedTuple):
    points: Sequence[tuple[float, float]] | Callable[[], np.ndarray]  # closed loop, first point = start
    width: float | Sequence[tuple[float, float]]  # total width, or (fraction of the lap, width) knots
    length: float                                 # published centerline length (m)
    about: str                                    # what it is and where it comes from


TRACKS: dict[str, Drawing] = {
    "columbia": Drawing(
        [
            # start straight (clockwise)
            (0, 0), (5.51, 0), (11.01, 0),
            # long wide right turn
            (14.84, -1.02), (16.48, -2.67), (17.09, -4.92), (16.06, -8.75), (15.74, -9.31),
            # second wide right
            (14.25, -11.25), (11.78, -12.67), (9.36, -12.99), (6.36, -12.99),
            # gentle S-bend on the back straight
            (5.25, -13.06), (3.99, -13.4), (2.99, -13.89), (1.99, -14.38), (0.73, -14.72),
            (-0.38, -14.79), (-1.37, -14.79),
            # long right turn
            (-4.24, -14.15), (-5.62, -13.1), (-6.42, -11.56), (-6.54, -8.62), (-5.89, -4.93),
            # last wide right onto the start straight
            (-4.98, -2.44), (-3.98, -1.24), (-2.62, -0.46),
        ],
        3.55, 61.20, "Columbia (F1TENTH): long wide turns, clockwise (paper 001, Fig. 6.1)"),
    "austria": Drawing(
        [
            # pit straight
            (0, 0), (4.33, -1.16),
            # T1, sharp left
            (5.36, -1.27), (5.96, -1.16), (6.49, -0.86), (7.21, -0.12),
            # long uphill straight
            (10.27, 4.25), (13.33, 8.62), (16.39, 12.99),
            # T3 hairpin
            (16.78, 13.76), (16.94, 14.61), (16.84, 15.28), (16.5, 15.86), (15.97, 16.28),
            (15.15, 16.57), (14.29, 16.62),
            # second long straight
            (9.64, 16.21), (4.99, 15.81), (0.34, 15.4),
            # T4
            (-0.48, 15.2), (-1.21, 14.77), (-1.64, 14.27), (-1.84, 13.63), (-1.78, 12.97),
            (-1.43, 12.2), (-0.86, 11.57), (0.29, 10.61),
            # down to T5
            (0.84, 10.23), (1.58, 9.99), (2.25, 9.99), (4.24, 10.16),
            # T5, right
            (5.07, 10.12), (5.86, 9.86), (6.38, 9.47), (6.73, 8.92), (6.87, 8.29), (6.77, 7.46),
            (6.46, 6.69), (5.9, 5.72),
            # T6, right
            (5.06, 4.78), (4.39, 4.48), (3.65, 4.47), (2.49, 4.97), (1.67, 5.54),
            # left onto a short straight
            (1.11, 5.87), (0.39, 6.1), (-0.26, 6.15), (-1.98, 6.15),
            # T7, left
            (-3.15, 5.92), (-3.74, 5.53), (-4.13, 4.94), (-4.36, 3.77), (-4.36, 3.22),
            # T9, left onto the pit straight
            (-4.18, 2.13), (-3.87, 1.55), (-3.4, 1.11), (-2.39, 0.65),
        ],
        1.9, 79.45, "Austria: a scaled, mirrored (counter-clockwise) Red Bull Ring (paper 001, Fig. 6.2)"),
    "treitlstrasse": Drawing(
        [
            # start straight (widest)
            (0, 0), (4.75, 0), (9.5, 0),
            # left
            (10.54, 0.21), (11.06, 0.55), (11.41, 1.07), (11.61, 2.11), (11.61, 7.61),
            # left
            (11.4, 8.65), (11.06, 9.17), (10.54, 9.52), (9.5, 9.72), (5, 9.72),
            # left into the side corridor
            (4.02, 9.53), (3.54, 9.2), (3.21, 8.71), (3.02, 7.74), (3.02, 7.47),
            # right
            (2.83, 6.5), (2.5, 6.01), (2.01, 5.68), (1.04, 5.49), (-0.96, 5.49),
            # narrow chicane (0.90 m)
            (-1.32, 5.52), (-1.73, 5.65), (-2.04, 5.83), (-2.6, 6.1), (-2.96, 6.16), (-3.32, 6.1),
            (-3.88, 5.83), (-4.19, 5.65), (-4.6, 5.52), (-4.96, 5.49), (-5.48, 5.49),
            # left
            (-6.52, 5.28), (-7.04, 4.94), (-7.39, 4.42), (-7.59, 3.38), (-7.59, 2.11),
            # left back onto the start straight
            (-7.38, 1.07), (-7.04, 0.55), (-6.52, 0.2), (-5.48, 0),
        ],
        [(0.0, 1.35), (0.60, 0.90), (0.74, 0.90)], 51.65,
        "Treitlstrasse: 1.35 m wide at the start, 0.90 m in the narrow chicane (paper 001, Fig. 6.3)"),
    "ciirc": Drawing(
        [
            # the start straight
            (0, 0), (4.15, 0), (8.29, 0), (12.44, 0),
            # wide 180 degree left turn
            (13.37, 0.15), (14.21, 0.57), (14.86, 1.34), (15.09, 2.31), (14.86, 3.29),
            (14.21, 4.05), (13.37, 4.48), (12.44, 4.63),
            # back straight
            (7.66, 4.63), (2.88, 4.63),
            # chicane: left, right ...
            (2.51, 4.6), (1.77, 4.3), (1.47, 4.03), (1.17, 3.77), (0.44, 3.47), (0.07, 3.44),
            # ... straight into the tight left hairpin
            (-0.62, 3.33), (-1.25, 3.01), (-1.73, 2.44), (-1.91, 1.72), (-1.73, 0.99),
            (-1.25, 0.42), (-0.62, 0.11),
        ],
        1.9, 38.20, "CIIRC, CTU Prague F1TENTH track (paper 001, Fig. 6.4)"),
    "reinvent2019_wide": Drawing(
        [
            # an ellipse, 6.4 m x 4.0 m: the gentlest loop (start mid-straight)
            (0, 0), (1.19, 0.14), (2.19, 0.56), (2.86, 1.17), (3.1, 1.9), (2.86, 2.63),
            (2.19, 3.24), (1.19, 3.66), (0, 3.8), (-1.19, 3.66), (-2.19, 3.24), (-2.86, 2.63),
            (-3.1, 1.9), (-2.86, 1.17), (-2.19, 0.56), (-1.19, 0.14),
        ],
        1.07, 16.64, "AWS DeepRacer A-Z Speedway (reInvent2019_wide), a wide loop (paper 002)"),
    "reinvent2019_track": Drawing(
        [
            # start, on the smile
            (0, 0), (0.35, 0),
            # the smile: a long gentle left
            (1.53, 0.1), (2.84, 0.58), (3.81, 1.26),
            # tight left at the east end
            (4.13, 1.63), (4.33, 2.08), (4.35, 2.46), (4.22, 2.82), (3.96, 3.1), (3.52, 3.32),
            (3.03, 3.4), (2.63, 3.4),
            # the nose: left, right, left
            (2.41, 3.39), (2.15, 3.34), (1.94, 3.28), (1.46, 3.17), (0.9, 3.27), (0.49, 3.54),
            (0.22, 3.73), (-0.14, 3.86), (-0.46, 3.89),
            # back straight
            (-3.61, 3.89),
            # left at the west end
            (-4.09, 3.82), (-4.53, 3.6), (-4.8, 3.32), (-4.93, 2.96), (-4.91, 2.57), (-4.71, 2.12),
            (-4.38, 1.75), (-3.81, 1.27),
            # the smile
            (-2.84, 0.59), (-1.53, 0.12), (-0.35, 0.01),
        ],
        1.07, 23.12, "AWS DeepRacer re:Invent 2019 Smile Speedway (reInvent2019_track) (paper 002)"),
    "new_york": Drawing(
        [
            # start straight
            (0, 0), (1.76, 0),
            # left
            (2.28, 0.1), (2.54, 0.28), (2.72, 0.54), (2.82, 1.06), (2.82, 1.86),
            # S-bend
            (2.79, 2.15), (2.64, 2.47), (2.44, 2.68), (2.24, 2.89), (2.09, 3.21), (2.06, 3.5),
            (2.06, 3.9),
            # left
            (1.96, 4.42), (1.78, 4.68), (1.52, 4.85), (1, 4.96), (0.1, 4.96),
            # right
            (-0.39, 5.06), (-0.63, 5.22), (-0.79, 5.46), (-0.89, 5.95), (-0.89, 6.25),
            # hairpin
            (-0.99, 6.77), (-1.29, 7.21), (-1.65, 7.42), (-2.06, 7.42), (-2.42, 7.21),
            (-2.71, 6.77), (-2.82, 6.25), (-2.82, 1.06),
            # left back onto the start straight
            (-2.72, 0.54), (-2.54, 0.28), (-2.28, 0.1), (-1.76, 0),
        ],
        0.76, 21.88, "AWS DeepRacer Empire City (New_York_Track), tighter turns (paper 002)"),
    "silverstone1967": Drawing(
        [
            # pit straight (start line after Woodcote)
            (0, 0), (3.88, 1.89), (7.76, 3.79),
            # Copse
            (9.82, 4.25), (11.02, 3.96), (11.96, 3.16), (12.79, 1.22),
            # run down to Maggotts
            (13.71, -4.01), (14.64, -9.25),
            # Maggotts, left
            (14.78, -9.88), (15.05, -10.6), (15.37, -11.17), (16.69, -13.29),
            # Becketts, one right sweep
            (17.19, -14.62), (17.16, -15.46), (16.8, -16.22), (15.73, -17.16),
            # Chapel, left
            (15.11, -17.59), (14.5, -18.23), (14.12, -18.89),
            # Hangar Straight
            (12.07, -23.1), (10.01, -27.32), (7.96, -31.53), (5.9, -35.74),
            # Stowe
            (4.63, -37.25), (3.56, -37.69), (2.4, -37.57), (0.76, -36.46),
            # down to Club
            (-2.7, -32.61), (-6.16, -28.77),
            # Club
            (-6.98, -27.49), (-7.19, -26.63), (-7.1, -25.74), (-6.47, -24.36),
            # to Abbey
            (-3.79, -20.39),
            # Abbey, a fast left
            (-2.93, -18.75), (-2.59, -16.61), (-2.9, -14.79),
            # past Bridge to Woodcote
            (-4.13, -10.49), (-5.36, -6.2),
            # Woodcote
            (-5.54, -4.59), (-5.32, -3.67), (-4.81, -2.87), (-3.53, -1.89),
        ],
        1.8, 117.78, "Silverstone 1967 GP circuit (4.711 km) scaled 1:40, clockwise (paper 000, Fig. 3)"),
    "monza": Drawing(
        [
            # main straight (start line)
            (0, 0), (0.7, 7.5), (1.25, 14),
            # Rettifilo chicane, right-left
            (1.46, 14.85), (1.73, 15.29), (2.12, 15.63), (2.93, 15.98), (3.22, 16.06),
            (4.13, 16.48), (4.55, 16.89), (4.81, 17.43), (4.9, 18.43), (4.6, 21), (4.5, 23),
            # Curva Grande, a long right sweep
            (4.7, 25), (5.3, 26.6), (6.3, 27.9), (7.7, 29), (9.2, 29.7), (11, 30.2), (15, 30.75),
            (18.6, 31.1),
            # Roggia chicane, left-right
            (19.34, 31.27), (20.05, 31.78), (20.45, 32.42), (20.58, 32.69), (20.9, 33.23),
            (21.46, 33.71), (22.05, 33.94), (25.3, 34.4),
            # first Lesmo, right
            (26.77, 34.47), (27.57, 34.15), (28.16, 33.51), (28.61, 32.11), (28.83, 29.82),
            # second Lesmo, right
            (28.92, 28.82), (28.88, 27.96), (28.72, 27.48), (28.42, 27.06), (27.75, 26.52),
            # Serraglio straight
            (24, 23.7), (19.5, 19.9), (14.5, 15.6), (10, 11.3),
            # Ascari esses, left-right-left
            (9.54, 10.78), (9.25, 10.03), (9.25, 9.34), (9.28, 9.04), (9.28, 8.41), (9.05, 7.71),
            (8.67, 7.21), (8.46, 6.99), (8.08, 6.52), (7.77, 5.87), (7.64, 5.27),
            # back straight
            (7.5, 2), (6.4, -6.5), (5.2, -16),
            # Parabolica, 180 degrees right
            (4.9, -17.8), (4.2, -19), (3.1, -19.6), (1.8, -19.5), (0.6, -18.7), (-0.3, -17.3),
            (-0.75, -15.5), (-0.9, -13.2),
            # back to the line
            (-0.88, -11), (-0.45, -5.5),
        ],
        1.8, 144.83, "Monza GP circuit (5.793 km) scaled 1:40, clockwise (paper 000, Fig. 3)"),
    "default": Drawing(
        [
            # start straight
            (0, 0), (5.01, 0), (10.02, 0),
            # fast left sweeper
            (13.92, 0.78), (15.87, 2.08), (17.17, 4.02), (17.94, 7.93), (17.94, 13.17),
            # hairpin
            (17.7, 14.38), (17.02, 15.4), (16.19, 15.87), (15.23, 15.87), (14.4, 15.4),
            (13.72, 14.38), (13.48, 13.17), (13.48, 12.41),
            # right
            (13.16, 10.79), (12.61, 9.97), (11.8, 9.43), (10.18, 9.11), (8.68, 9.11),
            # S-bend
            (7.69, 9.01), (6.6, 8.56), (5.83, 7.93), (5.06, 7.3), (3.98, 6.85), (2.98, 6.75),
            (0, 6.75),
            # wide left back to the line
            (-1.83, 6.39), (-3.37, 5.36), (-4.09, 4.1), (-4.09, 2.65), (-3.37, 1.4), (-1.83, 0.36),
        ],
        2.0, 60.0, "the kit's default track: a straight, a fast sweeper, a hairpin and an S-bend"),
    "carracing": Drawing(
        lambda: random_track(seed=3, length_m=150.0, width_m=1.7).xy,
        1.7, 150.0, "CarRacing-style random loop (generator seed 3), CarRacing ~1:8 (paper 003)"),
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
    xy, _, _, s = resample(shape, SPACING_M)
    half = np.round(_widths(width, s / shape.length) / 2.0, 4)
    track = Track(xy, half, half, name=name)
    # The spline of scaled points is the scaled spline, so one correction fixes the resampling's
    # and the rounding's small loss of length.
    track = Track(np.round(xy * (length / track.length), 4), half, half, name=name)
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
              f"(inner edge {np.min(radius - inner):5.2f} m)")


if __name__ == "__main__":
    main()
