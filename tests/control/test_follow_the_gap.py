
import numpy as np
import pytest

from racelab.control import FollowTheGap, best_point, preprocess, safety_bubble, widest_gap

# (beams, field of view in degrees): paper 001, paper 000, paper 002.
LIDARS = [(1080, 270.0), (21, 200.0), (64, 360.0)]


def beam_angles(beams, fov_deg):
    half = np.radians(fov_deg) / 2.0
    return np.linspace(-half, half, beams, endpoint=fov_deg < 360.0)


def test_preprocess_clips_and_treats_no_return_as_max_range():
    ranges = preprocess(np.array([-1.0, 0.5, 20.0, np.inf, np.nan]), max_range=10.0)
    np.testing.assert_array_equal(ranges, [0.0, 0.5, 10.0, 10.0, 10.0])


def test_preprocess_moving_average_keeps_length_and_smooths_a_spike():
    scan = np.full(9, 2.0)
    scan[4] = 11.0
    ranges = preprocess(scan, max_range=10.0, window=3)
    assert ranges.shape == scan.shape
    np.testing.assert_allclose(ranges[3:6], [14 / 3, 14 / 3, 14 / 3])
    np.testing.assert_allclose(ranges[[0, 8]], [2.0, 2.0])  # edges average over real readings


def test_safety_bubble_zeroes_exactly_the_beams_passing_near_the_closest_point():
    angles = np.radians(np.arange(-90, 91, 1.0))
    ranges = np.full(angles.shape, 5.0)
    ranges[120] = 1.0  # closest point at +30 degrees, 1 m away
    bubbled = safety_bubble(ranges, angles, radius_m=0.5)
    # A ray passes within 0.5 m of it when |theta - 30 deg| <= asin(0.5 / 1) = 30 deg.
    expected_zero = np.abs(np.degrees(angles) - 30.0) <= 30.0 + 1e-9
    np.testing.assert_array_equal(bubbled == 0.0, expected_zero)
    np.testing.assert_array_equal(bubbled[~expected_zero], ranges[~expected_zero])
    assert ranges[120] == 1.0  # the input is left alone


def test_safety_bubble_inside_the_radius_blocks_the_whole_half_plane():
    angles = np.radians(np.arange(-90, 91, 1.0))
    ranges = np.full(angles.shape, 5.0)
    ranges[90] = 0.2  # straight ahead, closer than the bubble radius
    bubbled = safety_bubble(ranges, angles, radius_m=0.3)
    assert np.all(bubbled == 0.0)


@pytest.mark.parametrize("ranges, expected", [
    ([0, 1, 1, 0, 2, 2, 2, 0, 1], (4, 7)),
    ([3, 3, 0, 0, 1, 0, 1, 1], (0, 2)),   # first of two equal runs
    ([1, 0, 1, 1, 1, 1], (2, 6)),         # a run reaching the last beam
    ([1, 1, 1], (0, 3)),
    ([0, 0, 0], (0, 0)),
])
def test_widest_gap_on_crafted_scans(ranges, expected):
    assert widest_gap(np.asarray(ranges, dtype=float)) == expected


def test_best_point_is_the_furthest_and_the_middle_of_ties():
    ranges = np.array([0.0, 1.0, 4.0, 2.0, 0.0, 9.0])
    assert best_point(ranges, 1, 4) == 2
    ties = np.array([1.0, 8.0, 8.0, 8.0, 8.0, 8.0, 2.0])
    assert best_point(ties, 0, 7) == 3


def open_on_one_side(angles, open_side):
    """A scan with a wall 1 m away on one half and open space (8 m) on the other."""
    left = angles > 0
    return np.where(left == (open_side == "left"), 8.0, 1.0)


@pytest.mark.parametrize("beams, fov", LIDARS)
@pytest.mark.parametrize("open_side, sign", [("left", 1.0), ("right", -1.0)])
def test_steers_toward_the_open_side(beams, fov, open_side, sign):
    angles = beam_angles(beams, fov)
    ftg = FollowTheGap(angles, max_range=10.0, max_steer=0.35)
    speed, steering = ftg.action(open_on_one_side(angles, open_side))
    assert np.sign(steering) == sign
    assert abs(steering) <= 0.35


@pytest.mark.parametrize("beams, fov", LIDARS)
def test_aims_through_a_window_in_a_wall(beams, fov):
    angles = beam_angles(beams, fov)
    scan = np.full(beams, 1.5)
    window = (angles > np.radians(5.0)) & (angles < np.radians(25.0))
    scan[window] = 8.0
    speed, steering = FollowTheGap(angles, max_range=10.0, bubble_radius_m=0.3).action(scan)
    assert np.radians(5.0) < steering < np.radians(25.0)


@pytest.mark.parametrize("beams, fov", LIDARS)
def test_speed_grows_with_the_free_distance_ahead(beams, fov):
    angles = beam_angles(beams, fov)
    ftg = FollowTheGap(angles, max_range=10.0, v_min=1.0, v_max=4.0, speed_per_free_metre=1.0)
    open_speed, _ = ftg.action(np.full(beams, 10.0))
    wall_ahead = np.where(np.abs(angles) < 0.2, 2.0, 10.0)
    slow_speed, _ = ftg.action(wall_ahead)
    assert open_speed == pytest.approx(4.0)
    assert slow_speed == pytest.approx(2.0)


def test_no_gap_at_all_stops():
    angles = beam_angles(21, 200.0)
    assert FollowTheGap(angles, max_range=10.0).action(np.zeros(21)) == (0.0, 0.0)


def test_beams_behind_the_car_are_ignored():
    """On a 360 degree lidar the widest free space may be behind: it must not attract the car."""
    angles = beam_angles(64, 360.0)
    scan = np.where(np.abs(angles) > np.radians(100), 10.0, 3.0)
    scan[(angles > np.radians(20)) & (angles < np.radians(40))] = 6.0
    _, steering = FollowTheGap(angles, max_range=10.0).action(scan)
    assert 0.0 < steering <= 0.35


@pytest.mark.parametrize("beams, fov", [(21, 200.0), (64, 360.0)])
def test_drives_a_lap_of_the_ellipse_on_lidar_alone(tracks, drive, lidar, beams, fov):
    track = tracks["ellipse"]
    angles = beam_angles(beams, fov)
    ftg = FollowTheGap(angles, max_range=10.0)
    walls = lidar.walls(track)
    lap = drive(track, lambda state, steering: ftg.action(lidar.scan(walls, *state[:3], angles, 10.0)),
                control_every=4, time_limit=40.0)
    assert lap.lap_time is not None, f"no lap: worst offset {lap.worst_offset_ratio:.2f} of the width"
    assert lap.worst_offset_ratio < 1.0
