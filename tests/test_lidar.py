"""racelab.sim.lidar: the fast scan must equal brute_force_scan on every beam, under both strategies."""

import math

import numpy as np
import pytest

from racelab.sim import lidar as lidar_module
from racelab.sim.lidar import Lidar, SegmentIndex, brute_force_scan

TOLERANCE = 1e-9


@pytest.fixture(params=["sweep", "march"])
def make_lidar(request, monkeypatch):
    """Lidar factory forcing one strategy for static walls (both must be exact)."""
    cost = math.inf if request.param == "sweep" else 0.0
    monkeypatch.setattr(lidar_module, "MARCH_RAY_COST", cost)
    return Lidar


def polygon_segments(points):
    """Closed polyline through `points` (N, 2) as (N, 4) segments."""
    return np.concatenate([points, np.roll(points, -1, axis=0)], axis=1)


WOBBLE = 0.4  # radial wave of both walls (m), so the track is not a perfect circle


def ring_track(inner=8.0, outer=11.0, segment_length=0.1, centre=(0.0, 0.0)):
    """Closed track: two concentric wavy polygons, outer - inner apart."""
    walls = []
    for radius in (inner, outer):
        n = int(round(2 * math.pi * radius / segment_length))
        theta = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
        r = radius + WOBBLE * np.sin(3 * theta)
        walls.append(polygon_segments(np.column_stack([r * np.cos(theta), r * np.sin(theta)]) + centre))
    return np.concatenate(walls)


def poses_on_track(rng, count, inner=8.0, outer=11.0, centre=(0.0, 0.0)):
    """(count, 3) poses x, y, heading at least 0.3 m inside the track, roughly along it."""
    theta = rng.uniform(0.0, 2 * math.pi, count)
    r = rng.uniform(inner + 0.3, outer - 0.3, count) + WOBBLE * np.sin(3 * theta)
    headings = theta + math.pi / 2 + rng.uniform(-0.5, 0.5, count)
    return np.column_stack([r * np.cos(theta) + centre[0], r * np.sin(theta) + centre[1], headings])


def beam_nearest(lidar, angle):
    return int(np.argmin(np.abs(lidar.angles - angle)))


def assert_matches_brute_force(lidar, walls, x, y, heading, dynamic=None):
    fast = lidar.scan(x, y, heading, walls, dynamic)
    segments = walls.segments if dynamic is None else np.concatenate([walls.segments, dynamic])
    reference = brute_force_scan(x, y, heading, lidar.angles, segments,
                                 lidar.min_range, lidar.max_range)
    assert fast.shape == (lidar.n_rays,)
    np.testing.assert_allclose(fast, reference, rtol=0.0, atol=TOLERANCE,
                               err_msg=f"pose {(x, y, heading)}")
    return fast


def random_segments(rng, count, scale, offset=(0.0, 0.0)):
    start = rng.uniform(-scale, scale, (count, 2)) + offset
    length = scale * 10.0 ** rng.uniform(-3.0, 0.3, (count, 1))
    angle = rng.uniform(0.0, 2 * math.pi, (count, 1))
    return np.concatenate([start, start + length * np.hstack([np.cos(angle), np.sin(angle)])], axis=1)


# ---------------------------------------------------------------- equality with brute force

def test_random_segment_soups(make_lidar):
    rng = np.random.default_rng(1234)
    for trial in range(120):
        scale = 10.0 ** rng.uniform(-1.0, 2.5)
        offset = rng.uniform(-1e3, 1e3, 2) if trial % 3 == 0 else (0.0, 0.0)
        segments = random_segments(rng, int(rng.integers(1, 150)), scale, offset)
        walls = SegmentIndex(segments, cell_size=scale * 10.0 ** rng.uniform(-2.0, 0.3))
        max_range = scale * 10.0 ** rng.uniform(-1.0, 1.0)
        lidar = make_lidar(int(rng.choice([1, 2, 7, 64, 361])),
                           float(rng.choice([0.05, 1.0, math.pi, 6.0, 2 * math.pi])),
                           0.0 if trial % 2 else 0.01 * max_range, max_range)
        chosen = segments[rng.integers(len(segments))]
        x, y = chosen[:2] + rng.normal(0.0, 0.2 * scale, 2)
        if trial % 5 == 0:
            x, y = chosen[:2]  # exactly on an end point
        if trial % 7 == 0:
            x, y = chosen[:2] + 0.5 * (chosen[2:] - chosen[:2])  # on the segment
        assert_matches_brute_force(lidar, walls, x, y, rng.uniform(-10.0, 10.0))


@pytest.mark.parametrize("n_rays, fov_deg, max_range", [(1080, 270, 10.0), (21, 200, 100.0),
                                                        (64, 360, 10.0)])
def test_ring_track(make_lidar, n_rays, fov_deg, max_range):
    walls = SegmentIndex(ring_track())
    lidar = make_lidar(n_rays, math.radians(fov_deg), 0.05, max_range)
    rng = np.random.default_rng(n_rays)
    for x, y, heading in poses_on_track(rng, 12):
        readings = assert_matches_brute_force(lidar, walls, x, y, heading)
        assert readings.min() > 0.25  # the sensor is inside the track
        if max_range == 100.0:
            assert readings.max() < max_range  # closed track: every beam hits a wall


def test_dynamic_segments(make_lidar):
    walls = SegmentIndex(ring_track())
    lidar = make_lidar(360, 2 * math.pi, 0.0, 15.0)
    rng = np.random.default_rng(7)
    blocked = False
    for x, y, heading in poses_on_track(rng, 10):
        # Other cars: 4-edge boxes near the sensor, re-sent each call.
        centres = np.array([x, y]) + rng.uniform(-4.0, 4.0, (int(rng.integers(1, 10)), 2))
        corners = np.array([[-0.9, -0.4], [0.9, -0.4], [0.9, 0.4], [-0.9, 0.4]])
        boxes = np.concatenate([polygon_segments(c + corners) for c in centres])
        with_cars = assert_matches_brute_force(lidar, walls, x, y, heading, boxes)
        without = lidar.scan(x, y, heading, walls)
        assert np.all(with_cars <= without)
        blocked |= bool(np.any(with_cars < without))
    assert blocked  # the cars do hide some walls


def test_many_dynamic_segments_span_several_blocks(make_lidar):
    rng = np.random.default_rng(3)
    walls = SegmentIndex(ring_track())
    dynamic = random_segments(rng, 3 * lidar_module.BLOCK + 5, 10.0)
    lidar = make_lidar(90, 2 * math.pi, 0.0, 30.0)
    assert_matches_brute_force(lidar, walls, 9.5, 0.0, 0.3, dynamic)


# ---------------------------------------------------------------- edge cases

def test_beam_through_end_points_and_grid_corners(make_lidar):
    # The anchor fixes the grid origin, so a beam can run exactly along a row boundary.
    anchor = np.array([[-10.5, -10.0, -10.0, -10.0]])
    origin_y, cell_size = SegmentIndex(anchor, cell_size=0.5)._kernel_args[1:3]
    lidar = make_lidar(1, 0.1, 0.0, 20.0)
    for y in (0.25, origin_y + 21 * cell_size):  # inside a row; on a row boundary (corners)
        # Walls touching the beam line only with an end point, from below and from above.
        x = np.arange(2.0, 9.0)
        below = np.column_stack([x, np.full(7, y - 0.5), x, np.full(7, y)])
        above = np.column_stack([x + 0.5, np.full(7, y + 1.0), x + 0.5, np.full(7, y)])
        walls = SegmentIndex(np.concatenate([anchor, below, above]), cell_size=0.5)
        assert walls._kernel_args[1:3] == (origin_y, cell_size)
        reading = assert_matches_brute_force(lidar, walls, 0.0, y, 0.0)
        assert reading[0] == 2.0  # the first end point touched, exactly


def test_sensor_a_hair_from_an_end_point(make_lidar):
    # Rounding decides these hits; the fast scan must still test every beam that could hit.
    rng = np.random.default_rng(17)
    lidar = make_lidar(720, 2 * math.pi, 0.0, 10.0)
    for _ in range(40):
        start, direction = rng.uniform(-3.0, 3.0, 2), rng.uniform(0.0, 2 * math.pi)
        end = start + 10.0 ** rng.uniform(-1.0, 1.0) * np.array([math.cos(direction), math.sin(direction)])
        walls = SegmentIndex(np.array([np.concatenate([start, end])]))
        offset = direction + rng.normal(0.0, 0.3)  # roughly on the segment's extension
        x, y = end + 10.0 ** rng.uniform(-16.0, -12.0) * np.array([math.cos(offset), math.sin(offset)])
        assert_matches_brute_force(lidar, walls, x, y, rng.uniform(-math.pi, math.pi))


def test_nearly_full_circle_fov(make_lidar):
    # The last beam almost coincides with the first: index wrapping must still find it.
    rng = np.random.default_rng(23)
    lidar = make_lidar(16, 2 * math.pi * (1 - 1e-9), 0.0, 10.0)
    for _ in range(60):
        heading, distance = rng.uniform(-math.pi, math.pi), rng.uniform(1.0, 8.0)
        edge = heading + lidar.angles[-1]
        start = distance * np.array([math.cos(edge), math.sin(edge)])
        side = 1e-3 * distance * np.array([-math.sin(edge), math.cos(edge)])  # tiny, across
        for segment in ([*start, *(start + side)], [*(start - side), *start]):
            assert_matches_brute_force(lidar, SegmentIndex(np.array([segment])), 0.0, 0.0, heading)


def test_parallel_and_collinear_segments_are_not_hit(make_lidar):
    walls = SegmentIndex(np.array([[2.0, 0.0, 4.0, 0.0],     # collinear with the beam
                                   [1.0, 1.0, 6.0, 1.0],     # parallel, off the beam
                                   [-3.0, 0.0, -1.0, 0.0]]))  # collinear, behind
    lidar = make_lidar(1, 0.1, 0.0, 10.0)
    assert assert_matches_brute_force(lidar, walls, 0.0, 0.0, 0.0)[0] == 10.0


def test_sensor_on_a_segment_reads_min_range(make_lidar):
    walls = SegmentIndex(np.array([[-1.0, 0.0, 1.0, 0.0], [-5.0, -5.0, 5.0, -5.0]]))
    lidar = make_lidar(8, 2 * math.pi, 0.2, 10.0)
    up, down, ahead = (beam_nearest(lidar, a) for a in (math.pi / 2, -math.pi / 2, 0.0))
    for x in (0.0, -1.0, 1.0):  # interior point and both end points
        readings = assert_matches_brute_force(lidar, walls, x, 0.0, 0.0)
        assert readings[up] == 0.2 and readings[down] == 0.2  # t = 0 hit, not the floor at 5 m
        assert readings[ahead] == 10.0  # exactly parallel to the wall: no hit


def test_segments_spanning_many_cells(make_lidar):
    rng = np.random.default_rng(11)
    segments = random_segments(rng, 30, 20.0)
    segments[:, 2:] = segments[:, :2] + rng.uniform(-60.0, 60.0, (30, 2))  # long walls
    walls = SegmentIndex(segments, cell_size=0.25)
    lidar = make_lidar(181, math.pi, 0.0, 80.0)
    for x, y, heading in rng.uniform(-20.0, 20.0, (10, 3)):
        assert_matches_brute_force(lidar, walls, x, y, heading)


def test_rays_leaving_the_grid_and_sensor_outside_it(make_lidar):
    # A U-shaped wall open to +x: beams out of the opening leave the grid.
    walls = SegmentIndex(np.array([[0.0, 0.0, 0.0, 4.0], [0.0, 0.0, 4.0, 0.0], [0.0, 4.0, 4.0, 4.0]]))
    lidar = make_lidar(73, 2 * math.pi, 0.0, 50.0)
    inside = assert_matches_brute_force(lidar, walls, 2.0, 2.0, 0.0)
    assert inside[beam_nearest(lidar, 0.0)] == 50.0  # out through the opening
    assert inside[0] == pytest.approx(2.0, abs=1e-12)  # angle -pi: the back wall
    for x, y in ((30.0, 2.0), (-7.0, -9.0), (2.0, 100.0), (1e18, 2.0), (-1e300, 5.0)):
        assert_matches_brute_force(lidar, walls, x, y, 2.5)


def test_very_long_track_with_negative_coordinates(make_lidar):
    # ~30x the perimeter of the benchmark track, far out in the negative quadrant.
    centre = (-2000.0, -3500.0)
    walls = SegmentIndex(ring_track(inner=250.0, outer=253.0, segment_length=0.5, centre=centre))
    lidar = make_lidar(270, math.radians(270), 0.1, 30.0)
    rng = np.random.default_rng(5)
    for x, y, heading in poses_on_track(rng, 6, inner=250.0, outer=253.0, centre=centre):
        assert_matches_brute_force(lidar, walls, x, y, heading)


def test_huge_extent_grows_cell_size():
    segments = np.array([[0.0, 0.0, 0.001, 0.0], [5e4, 5e4, 5e4, 5e4 + 1.0]])
    walls = SegmentIndex(segments, cell_size=1e-3)
    assert walls.cell_size > 1e-3
    lidar = Lidar(64, 2 * math.pi, 0.0, 1e5)
    assert_matches_brute_force(lidar, walls, 10.0, 20.0, 0.0)


def test_zero_length_segments_are_ignored(make_lidar):
    walls_only = np.array([[3.0, -1.0, 3.0, 1.0]])
    dots = np.array([[1.0, 0.0, 1.0, 0.0], [2.0, 0.0, 2.0, 0.0]])  # on the beam, zero length
    walls = SegmentIndex(np.concatenate([dots, walls_only]))
    lidar = make_lidar(5, 0.2, 0.0, 10.0)
    readings = assert_matches_brute_force(lidar, walls, 0.0, 0.0, 0.0, dynamic=dots)
    np.testing.assert_array_equal(readings, lidar.scan(0.0, 0.0, 0.0, SegmentIndex(walls_only)))
    assert readings[beam_nearest(lidar, 0.0)] == pytest.approx(3.0, abs=1e-12)


def test_empty_index_reads_max_range(make_lidar):
    lidar = make_lidar(16, 2 * math.pi, 0.0, 7.0)
    np.testing.assert_array_equal(lidar.scan(1.0, 2.0, 0.0, SegmentIndex(np.zeros((0, 4)))), 7.0)


# ---------------------------------------------------------------- conventions

def test_angles_partial_fov_include_both_ends():
    lidar = Lidar(21, math.radians(200), 0.0, 1.0)
    np.testing.assert_allclose(lidar.angles, np.radians(np.linspace(-100.0, 100.0, 21)), atol=1e-15)
    assert lidar.angles[0] == -math.radians(200) / 2 and lidar.angles[-1] == math.radians(200) / 2


def test_angles_full_circle_has_no_duplicate():
    lidar = Lidar(64, 2 * math.pi, 0.0, 1.0)
    np.testing.assert_allclose(lidar.angles, -math.pi + np.arange(64) * 2 * math.pi / 64, atol=1e-15)
    assert lidar.angles[-1] < math.pi
    np.testing.assert_array_equal(Lidar(1, 1.0, 0.0, 1.0).angles, [0.0])  # single beam: ahead
    with pytest.raises(ValueError):
        lidar.angles[0] = 1.0  # read-only


def test_beams_point_along_heading_plus_angle():
    # Walls 3 m east, 4 m north, 5 m west, 6 m south of the sensor.
    walls = SegmentIndex(np.array([[3.0, -9.0, 3.0, 9.0], [-9.0, 4.0, 9.0, 4.0],
                                   [-5.0, -9.0, -5.0, 9.0], [-9.0, -6.0, 9.0, -6.0]]))
    readings = Lidar(4, 2 * math.pi, 0.0, 20.0).scan(0.0, 0.0, math.pi / 2, walls)
    # angles -pi, -pi/2, 0, pi/2 -> world headings -pi/2 (south), 0 (east), pi/2 (north), pi (west)
    np.testing.assert_allclose(readings, [6.0, 3.0, 4.0, 5.0], atol=1e-12)


def test_min_and_max_range_conventions(make_lidar):
    walls = SegmentIndex(np.array([[0.3, -1.0, 0.3, 1.0],       # east: nearer than min_range
                                   [-1.0, 2.5, 1.0, 2.5],       # north: in range
                                   [-40.0, -1.0, -40.0, 1.0]]))  # west: beyond max_range
    readings = make_lidar(4, 2 * math.pi, 0.5, 20.0).scan(0.0, 0.0, 0.0, walls)
    # angles -pi (west), -pi/2 (south: nothing), 0 (east), pi/2 (north)
    np.testing.assert_allclose(readings, [20.0, 20.0, 0.5, 2.5], atol=1e-12)


def test_out_buffer_is_reused():
    walls = SegmentIndex(ring_track())
    lidar = Lidar(100, math.pi, 0.0, 10.0)
    out = np.full(100, -1.0)
    result = lidar.scan(9.5, 0.0, 1.0, walls, out=out)
    assert result is out
    np.testing.assert_array_equal(out, lidar.scan(9.5, 0.0, 1.0, walls))
    assert lidar.scan(9.0, 1.0, 2.0, walls, out=out) is out
    np.testing.assert_array_equal(out, lidar.scan(9.0, 1.0, 2.0, walls))


def test_segments_are_a_read_only_copy():
    segments = np.array([[0.0, 0.0, 1.0, 1.0]])
    walls = SegmentIndex(segments)
    segments[0, 0] = 5.0
    assert walls.segments[0, 0] == 0.0 and walls.segments.dtype == np.float64
    with pytest.raises(ValueError):
        walls.segments[0, 0] = 2.0


def test_default_strategy_choice_is_exact():
    walls = SegmentIndex(ring_track())
    # With the whole track in range, 21 beams march and 1080 beams sweep.
    assert lidar_module.MARCH_RAY_COST * 21 < len(walls.segments) < lidar_module.MARCH_RAY_COST * 1080
    for n_rays in (21, 1080):
        lidar = Lidar(n_rays, math.radians(200), 0.0, 100.0)
        assert_matches_brute_force(lidar, walls, 9.5, 0.0, 1.6)


def test_approx_atan2_error_bound():
    # ANGLE_SLACK relies on this bound.
    angles = np.linspace(-math.pi, math.pi, 200_001)
    for radius in (1e-3, 1.0, 1e4):
        xs, ys = radius * np.cos(angles), radius * np.sin(angles)
        approx = np.array([lidar_module._approx_atan2(y, x) for x, y in zip(xs[::7], ys[::7])])
        error = np.abs(np.angle(np.exp(1j * (approx - np.arctan2(ys[::7], xs[::7])))))
        assert error.max() < 1.7e-6 < lidar_module.ANGLE_SLACK


# ---------------------------------------------------------------- bad input

@pytest.mark.parametrize("segments, message", [
    (np.zeros((3, 3)), "shape"), (np.zeros(4), "shape"), (np.zeros((2, 4, 1)), "shape"),
    (np.array([[0.0, 0.0, 1.0, 1.0], [0.0, np.nan, 1.0, 1.0]]), "row 1"),
    (np.array([[0.0, 0.0, np.inf, 1.0]]), "finite"),
])
def test_segment_index_rejects_bad_segments(segments, message):
    with pytest.raises(ValueError, match=message):
        SegmentIndex(segments)


@pytest.mark.parametrize("cell_size", [0.0, -1.0, math.nan, math.inf])
def test_segment_index_rejects_bad_cell_size(cell_size):
    with pytest.raises(ValueError, match="cell_size"):
        SegmentIndex(np.zeros((1, 4)), cell_size=cell_size)


@pytest.mark.parametrize("kwargs, message", [
    (dict(n_rays=0), "n_rays"), (dict(n_rays=-3), "n_rays"), (dict(n_rays=2.5), "n_rays"),
    (dict(n_rays=True), "n_rays"),
    (dict(fov_rad=0.0), "fov_rad"), (dict(fov_rad=-1.0), "fov_rad"), (dict(fov_rad=7.0), "fov_rad"),
    (dict(fov_rad=math.nan), "fov_rad"),
    (dict(min_range=-0.1), "min_range"), (dict(min_range=math.nan), "min_range"),
    (dict(max_range=0.5), "max_range"), (dict(max_range=1.0), "max_range"),
    (dict(max_range=math.inf), "max_range"),
])
def test_lidar_rejects_bad_parameters(kwargs, message):
    arguments = dict(n_rays=10, fov_rad=1.0, min_range=1.0, max_range=5.0) | kwargs
    with pytest.raises(ValueError, match=message):
        Lidar(**arguments)


def test_scan_rejects_bad_call_arguments():
    walls = SegmentIndex(ring_track())
    lidar = Lidar(8, 1.0, 0.0, 5.0)
    with pytest.raises(ValueError, match="dynamic_segments"):
        lidar.scan(0.0, 0.0, 0.0, walls, dynamic_segments=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="dynamic_segments"):
        lidar.scan(0.0, 0.0, 0.0, walls, dynamic_segments=np.array([[0.0, 0.0, np.nan, 1.0]]))
    with pytest.raises(ValueError, match="out"):
        lidar.scan(0.0, 0.0, 0.0, walls, out=np.empty(7))
    with pytest.raises(ValueError, match="finite"):
        lidar.scan(math.nan, 0.0, 0.0, walls)
    with pytest.raises(ValueError, match="shape"):
        brute_force_scan(0.0, 0.0, 0.0, lidar.angles, np.zeros((2, 5)), 0.0, 5.0)
