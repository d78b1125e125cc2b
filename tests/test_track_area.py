"""Tracks as traced maps give them: a hairpin tighter than the half width, centimetres of point
noise, figure eights and overlapping roads; and track files from strangers.

Made by racelab.sim.track_generator.belt_points (a hairpin of radius r at the origin, a wide turn,
two straight legs), never from the F1TENTH database's (GPL) files."""
from __future__ import annotations

import os
import threading

import numpy as np
import pytest
import shapely

from racelab.cli import main as cli_main
from racelab.sim.camera import TrackRaster
from racelab.sim.track import (SMOOTHING_TOLERANCE_M, Track, TrackFileError, load_track, raceline_points,
                               read_raceline_csv, track_names)
from racelab.sim.track_generator import belt_points
from racelab.sim.world import World

HALF_WIDTH = 1.1  # the database's width: 2.2 m
HEADER = "# x_m, y_m, w_tr_right_m, w_tr_left_m\n"


def write_track(path, xy, half_width=HALF_WIDTH):
    path.write_text(HEADER + "".join(f"{x:.4f}, {y:.4f}, {half_width}, {half_width}\n" for x, y in xy))
    return path


@pytest.fixture(scope="module")
def hairpin_points():
    """A 0.5 m hairpin (half the half width) with 2 cm point noise."""
    return belt_points(0.5, 6.0, 25.0, noise_m=0.02, seed=1)


@pytest.fixture(scope="module")
def hairpin(hairpin_points, tmp_path_factory):
    return Track.from_csv(write_track(tmp_path_factory.mktemp("hairpin") / "hairpin.csv", hairpin_points))


def road_area(track: Track) -> shapely.Polygon:
    """The road between the cut edges: the larger ring's polygon less the smaller one's."""
    outer, inner = sorted((shapely.Polygon(ring) for ring in (track.left, track.right)), key=lambda p: -p.area)
    return outer.difference(inner)


def quad_union(track: Track):
    """The union of the per-segment road quads, built from the raw (uncut) normal offsets."""
    left = track.xy + track.normal * track.w_left[:, None]
    right = track.xy - track.normal * track.w_right[:, None]
    quads = np.stack([left, np.roll(left, -1, 0), np.roll(right, -1, 0), right], axis=1)
    return shapely.union_all(shapely.make_valid(shapely.polygons(quads)))


# ----------------------------------------------------------------------------- hairpins and noise

def test_a_hairpin_tighter_than_the_half_width_loads(hairpin):
    inner = np.where(hairpin.curvature > 0, hairpin.w_left, hairpin.w_right)
    assert np.max(inner * np.abs(hairpin.curvature)) > 1.5  # the constant-width offset folds here
    for ring in (hairpin.left, hairpin.right):
        assert shapely.LinearRing(ring).is_simple


def test_cut_edges_bound_the_union_of_the_road_quads(hairpin):
    area, union = road_area(hairpin), quad_union(hairpin)
    assert area.is_valid and len(union.interiors) == 1
    assert area.symmetric_difference(union).area < 0.005 * union.area


def test_smoothing_stays_within_its_tolerance_of_the_file(hairpin, hairpin_points):
    assert 0.0 < hairpin.smoothing_shift_m <= SMOOTHING_TOLERANCE_M + 1e-9
    distance = shapely.LinearRing(hairpin.xy).distance(shapely.points(hairpin_points))
    assert distance.max() <= SMOOTHING_TOLERANCE_M + 0.002


def test_smoothing_removes_the_curvature_spikes_of_point_noise(tmp_path):
    t = 2 * np.pi * np.arange(160) / 160  # a 10 m circle, points 0.4 m apart, 2 cm radial noise
    radius = 10.0 + np.random.default_rng(0).normal(0.0, 0.02, len(t))
    xy = np.stack([radius * np.cos(t), radius * np.sin(t)], axis=1)
    exact = Track(xy, np.ones(len(t)), np.ones(len(t)))  # an interpolating spline
    smooth = Track.from_csv(write_track(tmp_path / "noisy.csv", xy, 1.0))
    spike = np.abs(exact.curvature - 0.1).max()
    assert spike > 0.1  # the noise doubles the curvature somewhere
    assert np.abs(smooth.curvature - 0.1).max() < 0.5 * spike


def test_shipped_tracks_move_by_millimetres():
    assert max(load_track(name).smoothing_shift_m for name in track_names()) < 0.01


def test_off_track_detection_agrees_with_the_road_area(hairpin):
    area = road_area(hairpin)
    boundary = area.boundary
    low, high = hairpin.xy.min(axis=0) - 1.5, hairpin.xy.max(axis=0) + 1.5
    points = np.random.default_rng(2).uniform(low, high, (4000, 2))
    clear = shapely.distance(boundary, shapely.points(points)) > 0.03  # the 0.1 m resampling
    inside = shapely.contains_xy(area, points[:, 0], points[:, 1])
    origin = np.zeros((1, 2))
    outside = np.array([hairpin.count_outside(x, y, 0.0, origin, -1) for x, y in points])
    assert np.array_equal(outside[clear] == 1, ~inside[clear])


def test_camera_raster_draws_the_road_area_without_loops(hairpin):
    raster = TrackRaster(hairpin.left, hairpin.right, 0.05, road_shade=100, grass_shade=50, line_shade=200)
    rows, cols = np.indices(raster.image.shape)
    x = raster.x_min + (cols + 0.5) * 0.05
    y = raster.y_max - (rows + 0.5) * 0.05
    area = road_area(hairpin)
    clear = shapely.distance(area.boundary, shapely.points(x.ravel(), y.ravel())) > 0.15  # painted lines
    inside = shapely.contains_xy(area, x.ravel(), y.ravel())
    paved = raster.image.ravel() != 50  # road or painted line
    assert np.array_equal(paved[clear], inside[clear])
    assert np.all(raster.image.ravel()[clear & inside] == 100)  # no line drawn across the road


@pytest.mark.parametrize("runoff", [0.0, 1.0])
def test_no_wall_on_the_road_of_a_hairpin(hairpin, runoff):
    """Walls stand off the road; at a cut fold's sharp corner a wall may poke a sliver (under
    1 cm^2) out of the narrow infield tip."""
    world = World(hairpin, runoff)
    area = road_area(hairpin).buffer(-0.02)
    walls = [shapely.Polygon([tuple(shape.body.local_to_world(v)) for v in shape.get_vertices()])
             for shape in world.space.shapes]
    assert max(wall.intersection(area).area for wall in walls) < 1e-4


def test_pure_pursuit_laps_a_noisy_hairpin(hairpin):
    from racelab.experiments.drive import drive

    run = drive("pure_pursuit", hairpin, line="race")[0]
    assert run.completed and not run.crashed


# ----------------------------------------------------------------------------- refused shapes

def test_figure_eight_is_refused_as_a_figure_eight(tmp_path):
    t = 2 * np.pi * np.arange(200) / 200
    eight = np.stack([20 * np.sin(t), 20 * np.sin(t) * np.cos(t)], axis=1)
    with pytest.raises(TrackFileError, match="a figure eight or a bridge") as caught:
        Track.from_csv(write_track(tmp_path / "eight.csv", eight, 0.5))
    assert caught.value.line in (2, 102)  # the two passes through the crossing at (0, 0)


def test_parallel_legs_closer_than_their_widths_are_refused(tmp_path):
    legs = belt_points(0.5, 0.5, 30.0)  # a hairpin whose legs run 1 m apart for 30 m
    with pytest.raises(TrackFileError, match="overlaps another part of the track") as caught:
        Track.from_csv(write_track(tmp_path / "legs.csv", legs))
    assert caught.value.line is not None and "line" in str(caught.value)


# ----------------------------------------------------------------------------- strangers' files

def error_of(path) -> TrackFileError:
    with pytest.raises(TrackFileError) as caught:
        Track.from_csv(path)
    assert str(path) in str(caught.value)
    return caught.value


def test_binary_file_names_the_file(tmp_path):
    path = tmp_path / "image.csv"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    assert "binary file" in str(error_of(path))


def test_non_utf8_file_names_the_file_and_line(tmp_path):
    path = write_track(tmp_path / "latin1.csv", belt_points(2.0, 6.0, 25.0))
    lines = path.read_bytes().splitlines(keepends=True)
    lines[3] = b"# caf\xe9\n"
    path.write_bytes(b"".join(lines))
    err = error_of(path)
    assert "not UTF-8" in str(err) and err.line == 4


def test_utf8_byte_order_mark_is_accepted(tmp_path):
    path = write_track(tmp_path / "bom.csv", belt_points(2.0, 6.0, 25.0))
    plain = Track.from_csv(path)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert Track.from_csv(path).length == pytest.approx(plain.length, rel=1e-12)


def test_overflowing_coordinate_names_the_line(tmp_path):
    path = write_track(tmp_path / "huge.csv", belt_points(2.0, 6.0, 25.0))
    lines = path.read_text().splitlines(keepends=True)
    lines[5] = "1e300, 0.0, 1.1, 1.1\n"
    path.write_text("".join(lines))
    err = error_of(path)
    assert err.line == 6 and "x_m is 1e+300" in str(err)


def test_directory_is_refused(tmp_path):
    assert "is a directory" in str(error_of(tmp_path))


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no named pipes here")
def test_named_pipe_is_refused_without_waiting(tmp_path):
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    outcome = []
    reader = threading.Thread(target=lambda: outcome.append(str(error_of(fifo))), daemon=True)
    reader.start()
    reader.join(timeout=10)
    if reader.is_alive():  # unblock the reader before failing
        with open(fifo, "w"):
            pass
        pytest.fail("reading a named pipe waited for a writer")
    assert "not a regular file" in outcome[0]


def test_track_too_small_for_the_car_is_refused(tmp_path):
    t = 2 * np.pi * np.arange(20) / 20
    loop = np.stack([0.01 * np.cos(t), 0.01 * np.sin(t)], axis=1)  # a 6 cm loop
    path = tmp_path / "tiny.csv"
    path.write_text(HEADER + "".join(f"{x:.5f}, {y:.5f}, 0.002, 0.002\n" for x, y in loop))
    err = error_of(path)
    assert "too narrow for the f1tenth car (0.295 m wide)" in str(err) and "0.004 m wide" in str(err)


def test_tracks_check_reports_every_file(tmp_path, capsys):
    good = write_track(tmp_path / "good.csv", belt_points(2.0, 6.0, 25.0))
    bad = tmp_path / "bad.csv"
    bad.write_bytes(b"\xf0\x28\x8c\x28")
    also_good = write_track(tmp_path / "also_good.csv", belt_points(2.5, 6.0, 25.0))
    assert cli_main(["tracks", "--check", str(good), str(bad), str(also_good)]) == 1
    out, err = capsys.readouterr()
    assert f"ok: {good}" in out and f"ok: {also_good}" in out
    assert str(bad) in err and "not UTF-8" in err


# ----------------------------------------------------------------------------- raceline files

RACELINE_HEADER = "# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2\n"


def write_raceline(path, xy, vx=3.0):
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    path.write_text(RACELINE_HEADER + "".join(f"{si:.4f}; {x:.4f}; {y:.4f}; 0.0; 0.0; {vx}; 0.0\n"
                                              for si, (x, y) in zip(s, xy)))
    return path


def test_raceline_file_is_a_reference_line(hairpin, tmp_path):
    from racelab.experiments.drive import drive

    offset = hairpin.xy + hairpin.normal * 0.1  # 10 cm left of the centerline
    path = write_raceline(tmp_path / "hairpin_raceline.csv", offset[::4])
    np.testing.assert_allclose(raceline_points(path), np.round(offset[::4], 4))
    run = drive("pure_pursuit", hairpin, line=str(path))[0]
    assert run.completed


def test_raceline_with_a_stopped_car_names_the_line(tmp_path):
    xy = belt_points(2.0, 6.0, 25.0)
    path = write_raceline(tmp_path / "bad_raceline.csv", xy)
    lines = path.read_text().splitlines(keepends=True)
    lines[7] = lines[7].replace("; 3.0;", "; 0.0;")
    path.write_text("".join(lines))
    with pytest.raises(TrackFileError, match="vx_mps is 0") as caught:
        read_raceline_csv(path)
    assert caught.value.line == 8


def test_drive_all_tabulates_every_track_of_a_database_folder(tmp_path):
    from racelab.experiments.racetracks import drive_all

    loop = belt_points(1.0, 3.0, 10.0, noise_m=0.01)
    (tmp_path / "Small").mkdir()  # f1tenth_racetracks keeps each track in a folder of its own
    write_track(tmp_path / "Small" / "Small_centerline.csv", loop)
    write_raceline(tmp_path / "Small" / "Small_raceline.csv", loop, vx=2.0)
    (tmp_path / "Broken_centerline.csv").write_bytes(b"\x00\x01")
    out = tmp_path / "table.md"
    rows = drive_all(tmp_path, out)
    assert [r["track"] for r in rows] == ["Broken_centerline.csv", "Small"]
    small = rows[1]
    assert small["database_s"] == pytest.approx(Track.from_csv(tmp_path / "Small" / "Small_centerline.csv").length
                                                / 2.0, rel=0.02)
    # every controller laps, pure pursuit on both lines
    assert all(float(small[c]) > 0 for c in ("pure_pursuit", "ftg", "mpc", "database_line"))
    text = out.read_text()
    assert "| Small |" in text and "refused: " in text and "binary file" in text and "2 of 2 tracks" in text
