"""The classical controllers on every shipped track: what the baseline promises."""
import pytest

import numpy as np

from racelab.control.racing_line import minimum_curvature_line
from racelab.experiments.drive import drive, line_margin, reference_line
from racelab.sim.track import Track, TrackFileError, track_names
from racelab.sim.track_generator import random_track
from racelab.sim.vehicle import F1TENTH


@pytest.mark.parametrize("name", track_names())
def test_pure_pursuit_laps_every_track_faster_on_the_racing_line(name):
    center = drive("pure_pursuit", name, line="center")[0]
    race = drive("pure_pursuit", name, line="race")[0]
    assert center.completed and race.completed
    assert race.lap_time < center.lap_time


@pytest.mark.parametrize("name", track_names())
def test_mpc_laps_every_track(name):
    assert drive("mpc", name, line="center")[0].completed


@pytest.mark.parametrize("name", ["columbia", "ciirc"])
def test_follow_the_gap_laps_paper001s_easy_tracks(name):
    runs = drive("ftg", name, episodes=3, spawn="random")
    assert all(r.completed and not r.crashed for r in runs)


def test_follow_the_gap_reads_a_pooled_normalised_scan_at_its_beams_mean_angles():
    pooled, = drive("ftg", "ciirc", env_kwargs={"lidar_pool": 10, "lidar_normalize": True})
    assert pooled.completed and not pooled.crashed


def test_under_a_speed_limit_follow_the_gap_drives_up_to_it_and_no_faster():
    free, = drive("ftg", "ciirc")
    limited, = drive("ftg", "ciirc", env_kwargs={"speed_limit_mps": 2.5})
    assert free.speed.max() > 3.5  # its own top speed is 4 m/s
    assert limited.completed and 2.3 < limited.speed.max() <= 2.5 + 0.1 and limited.lap_time > free.lap_time
    with pytest.raises(ValueError, match="env arguments car have their own options"):
        drive("ftg", "ciirc", env_kwargs={"car": "deepracer"})


def test_a_real_scale_track_file_is_driven_with_no_tuning(tmp_path):
    """Hundreds of metres, ~2.2 m wide, points ~1 m apart, written as a F1TENTH centerline file."""
    path = tmp_path / "long.csv"
    random_track(seed=11, length_m=420.0, width_m=2.2, n_corners=16).to_csv(path)
    track = Track.from_csv(path)
    assert 415 < track.length < 425
    lap = drive("pure_pursuit", track, line="race")[0]
    assert lap.completed and not lap.crashed


def test_a_raceline_file_that_hugs_the_edges_is_kept_clear_of_them_and_lapped(tmp_path):
    """As the F1TENTH database's racelines do: pass 0.17 m from the edge, 0.02 m beyond the car's half width."""
    random_track(seed=11, length_m=150.0, width_m=2.2, n_corners=8).to_csv(tmp_path / "X_centerline.csv")
    track = Track.from_csv(tmp_path / "X_centerline.csv")
    minimum_curvature_line(track, margin=0.5 * F1TENTH.width + 0.02).to_csv(tmp_path / "X_raceline.csv")
    line = reference_line(track, F1TENTH, str(tmp_path / "X_raceline.csv"))
    offsets = np.array([track.project(x, y)[1] for x, y in line.xy])
    room = np.array([track.interpolate(track.w_left, track.project(x, y)[0]) for x, y in line.xy])
    assert np.abs(offsets).max() <= room.max() - line_margin(track, F1TENTH) + 0.01  # the margin is kept...
    assert np.abs(offsets).max() > 0.5 * room.max()  # ...and the line still swings wide
    lap, = drive("pure_pursuit", tmp_path / "X_centerline.csv", line=str(tmp_path / "X_raceline.csv"))
    assert lap.completed and not lap.crashed


def test_a_raceline_of_another_track_is_refused_naming_its_file_and_row_one_a_little_off_is_drawn_in(tmp_path):
    random_track(seed=11, length_m=150.0, width_m=2.2, n_corners=8).to_csv(tmp_path / "X_centerline.csv")
    track = Track.from_csv(tmp_path / "X_centerline.csv")
    line = minimum_curvature_line(track, margin=0.1)
    xy = line.xy.copy()
    line.xy = xy + [0.0, 50.0]  # the same shape, elsewhere
    line.to_csv(tmp_path / "other_raceline.csv")
    with pytest.raises(TrackFileError, match=r"other_raceline.csv:\d+: point .* m outside the edges of track"):
        reference_line(track, F1TENTH, str(tmp_path / "other_raceline.csv"))
    line.xy = xy + [0.0, 0.15]  # a little off, as the database's YasMarina line is: drawn in like the rest
    line.to_csv(tmp_path / "near_raceline.csv")
    offsets = [track.project(x, y)[1] for x, y in line.xy]
    assert max(abs(d) for d in offsets) > 1.1  # outside the 1.1 m half width somewhere
    drawn = reference_line(track, F1TENTH, str(tmp_path / "near_raceline.csv"))
    assert max(abs(track.project(x, y)[1]) for x, y in drawn.xy) <= 1.1 - line_margin(track, F1TENTH) + 0.01
