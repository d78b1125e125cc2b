import math

import numpy as np
import pytest

from racelab.control import ClosedPath, PurePursuit, pure_pursuit_steering


def test_goal_straight_ahead_gives_no_steering():
    assert pure_pursuit_steering(0.0, 2.0, 0.33) == 0.0


@pytest.mark.parametrize("radius", [1.5, 4.0, 20.0])
@pytest.mark.parametrize("arc_angle", [0.2, 0.7, 1.5])
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_goal_on_a_circle_gives_the_circles_steering(radius, arc_angle, side):
    """Car at the origin heading +x; goal on the circle of radius R tangent to the heading."""
    wheelbase = 0.33
    goal = np.array([radius * math.sin(arc_angle), side * radius * (1.0 - math.cos(arc_angle))])
    alpha = math.atan2(goal[1], goal[0])
    steering = pure_pursuit_steering(alpha, float(np.hypot(*goal)), wheelbase)
    assert steering == pytest.approx(side * math.atan(wheelbase / radius), rel=1e-9)


def circle_line(radius=5.0, n=400):
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.column_stack([radius * np.cos(t), radius * np.sin(t)])


def test_closed_path_local_search_matches_the_global_one_even_after_a_jump():
    path = ClosedPath(circle_line())
    rng = np.random.default_rng(1)
    hint = -1
    for x, y in rng.uniform(-6, 6, (50, 2)):  # random points: most are jumps
        local = path.project(x, y, hint)
        assert local[0] == pytest.approx(path.project(x, y)[0], abs=1e-9)
        hint = local[2]


def test_closed_path_interpolates_across_the_seam():
    path = ClosedPath(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
    assert path.length == 4.0
    np.testing.assert_allclose(path.point_at(3.5), [0.0, 0.5])
    np.testing.assert_allclose(path.point_at(4.25), [0.25, 0.0])
    assert path.interpolate(np.array([0.0, 1.0, 2.0, 3.0]), 3.5) == pytest.approx(1.5)


def test_on_the_line_and_aligned_the_car_follows_the_curvature():
    radius, wheelbase = 5.0, 0.33
    pp = PurePursuit(circle_line(radius), np.full(400, 2.0), wheelbase=wheelbase, max_steer=0.35)
    speed, steering = pp.action(radius, 0.0, math.pi / 2, 2.0)  # on the circle, heading counter-clockwise
    # (the line is a 400-point polygon, so the goal sits a hair inside the true circle)
    assert steering == pytest.approx(math.atan(wheelbase / radius), rel=5e-3)
    assert speed == pytest.approx(2.0)


def test_left_of_the_line_steers_right_and_the_speed_comes_from_the_profile():
    xs = np.linspace(0.0, 50.0, 500, endpoint=False)
    line = np.vstack([np.column_stack([xs, np.zeros_like(xs)]), np.column_stack([xs[::-1], np.full_like(xs, 20.0)])])
    speeds = np.where(line[:, 1] == 0.0, 3.0 + line[:, 0] / 50.0, 1.0)
    pp = PurePursuit(line, speeds, max_steer=0.35)
    speed, steering = pp.action(25.0, 0.5, 0.0, 1.0)
    assert -0.35 <= steering < 0.0
    assert speed == pytest.approx(3.5, abs=0.01)
    _, steering = pp.action(25.0, -0.5, 0.0, 1.0)
    assert 0.0 < steering <= 0.35


def test_steering_is_clipped():
    pp = PurePursuit(circle_line(), np.full(400, 2.0), max_steer=0.2)
    _, steering = pp.action(5.0, -3.0, math.pi, 2.0)  # line far to the right and behind
    assert abs(steering) == pytest.approx(0.2)


@pytest.mark.parametrize("track_name", ["ellipse", "wavy"])
@pytest.mark.parametrize("line_name", ["centerline", "racing_line"])
def test_closed_loop_lap_within_the_track(tracks, lines, drive, car, track_name, line_name):
    track, line = tracks[track_name], lines[track_name][line_name]
    pp = PurePursuit(line.xy, line.vx, wheelbase=car.wheelbase, max_steer=car.max_steer)
    lap = drive(track, lambda state, steering: pp.action(*state))
    assert lap.lap_time is not None, f"no lap: worst offset {lap.worst_offset_ratio:.2f} of the width"
    assert lap.worst_offset_ratio < 1.0
    # Starting from standstill costs a little over the profile's estimate, not a lot.
    assert line.lap_time < lap.lap_time < 1.3 * line.lap_time
