"""The shipped tracks, the random-track generator and the track-file checks."""
from __future__ import annotations

import numpy as np
import pytest

from racelab.sim import track_drawings
from racelab.sim.track import Track, TrackFileError, load_track, track_names
from racelab.sim.track_generator import drivability_problem, main as generator_main, random_track

# The published figures, kept here independently of track_drawings' own table:
# name: (centerline length m, min width m, max width m, clockwise, where the figures come from)
PUBLISHED = {
    "columbia": (61.20, 3.55, 3.55, True, "paper 001, Fig. 6.1"),
    "austria": (79.45, 1.90, 1.90, False, "paper 001, Fig. 6.2"),
    "treitlstrasse": (51.65, 0.90, 1.35, False, "paper 001, Fig. 6.3: 1.35 m at s = 0, 0.90 m narrowest"),
    "ciirc": (38.20, 1.90, 1.90, False, "paper 001, Fig. 6.4"),
    "reinvent2019_wide": (16.64, 1.07, 1.07, False, "paper 002 (DeepRacer A-Z Speedway)"),
    "reinvent2019_track": (23.12, 1.07, 1.07, False, "paper 002 (DeepRacer Smile Speedway)"),
    "new_york": (21.88, 0.76, 0.76, False, "paper 002 (DeepRacer Empire City)"),
    "silverstone1967": (4711.0 / 40, 1.80, 1.80, True, "paper 000, Fig. 3: 4.711 km at 1:40, 6 car widths"),
    "monza": (5793.0 / 40, 1.80, 1.80, True, "paper 000, Fig. 3: 5.793 km at 1:40, 6 car widths"),
    "default": (60.0, 2.00, 2.00, False, "the kit's quickstart track, ~60 m x 2 m"),
    "carracing": (150.0, 1.70, 1.70, False, "paper 003: CarRacing (~1.2 km x 13 m) scaled ~1:8"),
}
NAMES = sorted(PUBLISHED)


@pytest.fixture(scope="module")
def shipped() -> dict[str, Track]:
    return {name: load_track(name) for name in NAMES}


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory) -> dict[str, Track]:
    out = tmp_path_factory.mktemp("tracks")
    return {p.stem: Track.from_csv(p) for p in track_drawings.write_tracks(out)}


# ----------------------------------------------------------------------------- shipped tracks

def test_every_published_track_is_shipped():
    assert track_names() == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_length_widths_direction(shipped, name):
    length, min_width, max_width, clockwise, _ = PUBLISHED[name]
    track = shipped[name]
    assert track.length == pytest.approx(length, rel=0.01)
    assert track.min_width == pytest.approx(min_width, abs=0.005)
    assert track.max_width == pytest.approx(max_width, abs=0.005)
    assert track.clockwise is clockwise


def test_treitlstrasse_is_widest_at_the_start(shipped):
    track = shipped["treitlstrasse"]
    assert track.w_left[0] + track.w_right[0] == pytest.approx(1.35, abs=0.005)


@pytest.mark.parametrize("name", NAMES)
def test_no_boundary_folds_over(shipped, name):
    track = shipped[name]
    inner = np.where(track.curvature > 0, track.w_left, track.w_right)
    assert np.min(1.0 / np.abs(track.curvature) - inner) > 0.15  # metres of inner edge left


@pytest.mark.parametrize("name", NAMES)
def test_round_trip(shipped, tmp_path, name):
    track = shipped[name]
    track.to_csv(tmp_path / "copy.csv")
    again = Track.from_csv(tmp_path / "copy.csv")
    assert again.length == pytest.approx(track.length, rel=1e-3)
    assert again.min_width == pytest.approx(track.min_width, abs=1e-4)


@pytest.mark.parametrize("name", NAMES)
def test_file_is_what_the_drawing_produces(shipped, regenerated, name):
    on_disk, drawn = shipped[name], regenerated[name]
    assert drawn.length == pytest.approx(on_disk.length, rel=1e-6)
    assert drawn.xy.shape == on_disk.xy.shape
    assert np.allclose(drawn.xy, on_disk.xy, atol=1e-3)


# ----------------------------------------------------------------------------- generator

def test_generator_same_seed_same_track():
    a, b = random_track(11), random_track(11)
    assert np.array_equal(a.xy, b.xy)
    assert np.array_equal(a.w_left, b.w_left)


def test_generator_different_seeds_differ():
    a, b = random_track(11), random_track(12)
    n = min(len(a.xy), len(b.xy))
    assert np.abs(a.xy[:n] - b.xy[:n]).max() > 1.0


def test_generator_thirty_seeds_valid(tmp_path):
    for seed in range(30):
        track = random_track(seed)
        assert track.length == pytest.approx(60.0, rel=0.01), seed
        assert track.min_width == pytest.approx(2.0) and track.max_width == pytest.approx(2.0), seed
        assert drivability_problem(track, 1.0) is None, seed
    track.to_csv(tmp_path / "last.csv")
    assert Track.from_csv(tmp_path / "last.csv").length == pytest.approx(60.0, rel=0.01)


def test_generator_full_size_f1tenth_track():
    track = random_track(3, length_m=400.0, width_m=2.2)
    assert track.length == pytest.approx(400.0, rel=0.01)
    assert track.min_width == pytest.approx(2.2)
    assert drivability_problem(track, 1.1) is None


def test_generator_command_line(tmp_path):
    path = tmp_path / "random.csv"
    generator_main(["--seed", "7", "--length", "120", "--width", "2.2", "--out", str(path)])
    track = Track.from_csv(path)
    assert track.length == pytest.approx(120.0, rel=0.01)
    assert track.min_width == pytest.approx(2.2, abs=1e-3)


# ----------------------------------------------------------------------------- broken files

HEADER = "# x_m, y_m, w_tr_right_m, w_tr_left_m\n"


def _circle(n=40, radius=5.0):
    t = 2 * np.pi * np.arange(n) / n
    return np.stack([radius * np.cos(t), radius * np.sin(t)], axis=1)


def _rows(xy, w_right=1.0, w_left=1.0):
    return [[f"{x:.4f}", f"{y:.4f}", str(w_right), str(w_left)] for x, y in xy]


def _write(tmp_path, rows, sep=", ", name="track.csv"):
    """Header on line 1, row k on line k + 2."""
    path = tmp_path / name
    path.write_text(HEADER + "".join(sep.join(row) + "\n" for row in rows))
    return path


def _error(path) -> TrackFileError:
    with pytest.raises(TrackFileError) as caught:
        Track.from_csv(path)
    return caught.value


def test_empty_file(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text("")
    err = _error(path)
    assert "empty file" in str(err) and err.line is None


def test_only_comments(tmp_path):
    path = tmp_path / "comments.csv"
    path.write_text(HEADER + "# no points here\n\n")
    assert "empty file" in str(_error(path))


def test_wrong_column_count(tmp_path):
    rows = _rows(_circle())
    rows[7] = rows[7][:3]
    err = _error(_write(tmp_path, rows))
    assert err.line == 9 and "expected 4 columns" in str(err) and "found 3" in str(err)


def test_comment_lines_count_in_line_numbers(tmp_path):
    rows = _rows(_circle())
    rows[7] = rows[7][:3]
    path = tmp_path / "commented.csv"
    text = "".join(", ".join(r) + "\n" for r in rows)
    path.write_text(HEADER + "# a comment\n\n" + text)
    assert _error(path).line == 11


def test_non_numeric_value(tmp_path):
    rows = _rows(_circle())
    rows[7][1] = "abc"
    err = _error(_write(tmp_path, rows))
    assert err.line == 9 and "'abc' is not a number" in str(err)


@pytest.mark.parametrize("column, text", [(0, "nan"), (1, "inf"), (2, "-inf")])
def test_non_finite_value(tmp_path, column, text):
    rows = _rows(_circle())
    rows[12][column] = text
    err = _error(_write(tmp_path, rows))
    assert err.line == 14 and "must be a finite number" in str(err)


@pytest.mark.parametrize("column, value", [(2, "0"), (3, "-0.5")])
def test_width_not_positive(tmp_path, column, value):
    rows = _rows(_circle())
    rows[7][column] = value
    err = _error(_write(tmp_path, rows))
    assert err.line == 9 and "widths must be positive" in str(err)


def test_too_few_points(tmp_path):
    err = _error(_write(tmp_path, _rows(_circle(4))))
    assert "too few points: 4" in str(err)


def test_not_closed(tmp_path):
    arc = np.linspace(0, np.pi, 30)
    u_shape = np.vstack([np.stack([np.full(10, 5.0), np.linspace(10, 0.5, 10)], axis=1),
                         np.stack([5 * np.cos(arc), -5 * np.sin(arc)], axis=1),
                         np.stack([np.full(10, -5.0), np.linspace(0.5, 10, 10)], axis=1)])
    err = _error(_write(tmp_path, _rows(u_shape)))
    assert "not closed" in str(err) and err.line == 51  # the last of 50 points


def test_self_crossing_centerline(tmp_path):
    t = 2 * np.pi * np.arange(60) / 60
    eight = np.stack([10 * np.sin(t), 10 * np.sin(t) * np.cos(t)], axis=1)
    err = _error(_write(tmp_path, _rows(eight, 0.3, 0.3)))
    assert "centerline crosses itself" in str(err)
    assert err.line in (2, 32)  # the two passes through the crossing at (0, 0)


def test_boundary_fold_over_another_part_of_the_road(tmp_path):
    rows = _rows(_circle())  # radius 5 m, counter-clockwise: the left edge is inside
    for k in range(10, 15):
        rows[k][3] = "9.5"  # reaches across the infield onto the road on the far side
    err = _error(_write(tmp_path, rows))
    assert "the road overlaps another part of the track" in str(err) and "narrow the track" in str(err)
    assert 11 <= err.line <= 17


def test_semicolon_separated_file(tmp_path):
    commas = Track.from_csv(_write(tmp_path, _rows(_circle()), name="commas.csv"))
    semis = Track.from_csv(_write(tmp_path, _rows(_circle()), sep="; ", name="semis.csv"))
    assert semis.length == pytest.approx(commas.length, rel=1e-12)
    assert semis.length == pytest.approx(2 * np.pi * 5.0, rel=1e-3)


def test_trailing_duplicate_closing_point(tmp_path):
    plain = Track.from_csv(_write(tmp_path, _rows(_circle()), name="plain.csv"))
    closed = Track.from_csv(_write(tmp_path, _rows(np.vstack([_circle(), _circle()[:1]])), name="closed.csv"))
    assert closed.length == pytest.approx(plain.length, rel=1e-12)


def test_unknown_track_name_lists_known_names():
    with pytest.raises(ValueError) as caught:
        load_track("no_such_track")
    assert "no_such_track" in str(caught.value)
    assert all(name in str(caught.value) for name in NAMES)


def test_missing_file(tmp_path):
    with pytest.raises(TrackFileError) as caught:
        load_track(tmp_path / "missing.csv")
    assert "no such file" in str(caught.value)
    assert "cannot read file" in str(_error(tmp_path / "missing.csv"))


def test_drive_alls_workers_end_with_a_killed_parent(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    parent = ("import sys, time\nfrom concurrent.futures import ProcessPoolExecutor\n"
              "from racelab.experiments.racetracks import _end_with_parent\n"
              "def report(path):\n    import os\n    open(path, 'w').write(str(os.getpid()))\n    time.sleep(60)\n"
              "with ProcessPoolExecutor(1, initializer=_end_with_parent) as pool:\n"
              "    pool.submit(report, sys.argv[1]).result()\n")
    pid_file = tmp_path / "worker.pid"
    process = subprocess.Popen([sys.executable, "-c", parent, str(pid_file)])
    for _ in range(200):
        if pid_file.exists() and pid_file.read_text():
            break
        time.sleep(0.05)
    worker = int(pid_file.read_text())
    process.send_signal(signal.SIGKILL)
    process.wait()
    for _ in range(100):  # the worker gets SIGTERM as its parent dies
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    os.kill(worker, signal.SIGKILL)
    raise AssertionError(f"worker {worker} outlived its killed parent")


def test_an_edge_closer_than_its_width_to_its_own_corner_is_that_corner_not_an_overlap(tmp_path):
    """Issue 33: at a corner sharper than the road is wide, the cut inner edge passes closer than its width
    to the centerline a few points on (Shanghai, Sochi and Spa of the TUM racetrack database were refused
    naming two consecutive lines). Only a part of the track far along the lap overlaps."""
    from scipy.spatial import cKDTree

    from racelab.sim.track import OVERLAP_TOLERANCE_M

    turns = [1.2, 0.9216, 1.2855, 0.7352, 1.2957, 0.4511]  # a heptagon of 60 m sides, sharp corners
    turns.append(2 * np.pi - sum(turns))
    corners, heading = [np.zeros(2)], 0.0
    for turn in turns[:-1]:
        corners.append(corners[-1] + 60.0 * np.array([np.cos(heading), np.sin(heading)]))
        heading += turn
    points = [a + (b - a) * t for a, b in zip(corners, corners[1:] + corners[:1])
              for t in np.linspace(0, 1, int(np.linalg.norm(b - a) / 2.807), endpoint=False)]
    track = Track.from_csv(_write(tmp_path, _rows(np.array(points), 7.812, 7.812)))
    distance, _ = cKDTree(track.xy).query(np.vstack([track.left, track.right]))
    assert (np.concatenate([track.w_left, track.w_right]) - distance - OVERLAP_TOLERANCE_M).max() > 0
