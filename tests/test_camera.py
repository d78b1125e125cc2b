"""Tests for racelab.sim.camera on a ring track: inner circle radius 10 m (left when driving
counter-clockwise), outer circle radius 16 m, so the road's middle is at radius 13 m."""

import math

import numpy as np
import pytest

from racelab.sim.camera import BOX_SHADE, EGO_SHADE, TRAIL_RGB, EgoCamera, TrackRaster, render_frame

INNER_M, OUTER_M, MIDDLE_M = 10.0, 16.0, 13.0
RESOLUTION_M = 0.05
SHADES = dict(road_shade=105, grass_shade=60, line_shade=230)


def ring(n=360):
    angle = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    unit = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return INNER_M * unit, OUTER_M * unit


def shade_at(raster, x, y):
    col, row = np.floor(raster.world_to_pixel(np.array([[x, y]]))[0]).astype(int)
    return raster.image[row, col]


def square(cx, cy, half_length, half_width):
    """Corners, counter-clockwise, of an axis-aligned box: length along x, width along y."""
    return np.array([[cx - half_length, cy - half_width], [cx + half_length, cy - half_width],
                     [cx + half_length, cy + half_width], [cx - half_length, cy + half_width]])


@pytest.fixture(scope="module")
def raster():
    return TrackRaster(*ring(), RESOLUTION_M, **SHADES)


@pytest.fixture(scope="module")
def camera(raster):
    return EgoCamera(raster)  # 96 x 96 px, 12 m wide: 0.125 m per px, car at (col 48, row 72)


# Driving counter-clockwise at (13, 0) the heading is +y, the inner circle is to the left.
POSE = (MIDDLE_M, 0.0, np.pi / 2)


def test_raster_size_and_frame(raster):
    margin_m = 2.0
    side_px = round((2 * OUTER_M + 2 * margin_m) / RESOLUTION_M)
    assert raster.image.shape == (side_px, side_px)
    assert raster.image.dtype == np.uint8
    assert raster.x_min == pytest.approx(-OUTER_M - margin_m)
    assert raster.y_max == pytest.approx(OUTER_M + margin_m)


def test_raster_road_grass_and_lines(raster):
    for angle in np.linspace(0.0, 2.0 * np.pi, 17):
        x, y = MIDDLE_M * math.cos(angle), MIDDLE_M * math.sin(angle)
        assert shade_at(raster, x, y) == SHADES["road_shade"], angle
    assert shade_at(raster, 0.0, 0.0) == SHADES["grass_shade"]
    assert shade_at(raster, 17.5, 17.5) == SHADES["grass_shade"]
    assert shade_at(raster, -OUTER_M - 1.5, 0.0) == SHADES["grass_shade"]
    for radius in (INNER_M, OUTER_M):
        x = y = radius / math.sqrt(2.0)
        assert shade_at(raster, x, y) == SHADES["line_shade"], radius


def test_raster_tile_edges_are_painted_across_the_road():
    left, right = ring()
    plain = TrackRaster(left, right, RESOLUTION_M, **SHADES)
    tiled = TrackRaster(left, right, RESOLUTION_M, tile_edges=4, **SHADES)
    changed = plain.image != tiled.image
    assert np.all(tiled.image[changed] == SHADES["line_shade"])
    # tiles at indices 0, 90, 180, 270: the +x, +y, -x, -y axes; each line ~1 px by 6 m
    assert 4 * 0.9 * (OUTER_M - INNER_M) / RESOLUTION_M < changed.sum() < 4 * 2.5 * (OUTER_M - INNER_M) / RESOLUTION_M
    cols, rows = np.floor(tiled.world_to_pixel([[0.0, MIDDLE_M], [MIDDLE_M, 0.0]]) - 0.5).astype(int).T
    for col, row in zip(cols, rows):
        assert (tiled.image[row:row + 2, col:col + 2] == SHADES["line_shade"]).any()


def test_world_to_pixel_matches_the_affine_map_and_inverts(raster):
    res = raster.resolution_m
    corners = np.array([[raster.x_min, raster.y_max], [raster.x_min + 3 * res, raster.y_max - 7 * res]])
    np.testing.assert_allclose(raster.world_to_pixel(corners), [[0.0, 0.0], [3.0, 7.0]], atol=1e-9)
    points = np.random.default_rng(1).uniform(-18.0, 18.0, size=(50, 2))
    pixels = raster.world_to_pixel(points)
    assert pixels.shape == (50, 2)
    back = np.stack([raster.x_min + pixels[:, 0] * res, raster.y_max - pixels[:, 1] * res], axis=1)
    np.testing.assert_allclose(back, points, atol=1e-9)


def test_capture_sees_road_ahead_and_grass_to_the_sides(camera, raster):
    image = camera.capture(*POSE)
    assert image.shape == (96, 96) and image.dtype == np.uint8
    assert image[72 - 8, 48] == raster.road_shade  # 1 m ahead
    assert image[72, 1] == raster.grass_shade  # ~6 m to the left: inside the inner circle
    assert image[72, 94] == raster.grass_shade  # ~6 m to the right: outside the outer circle
    # just behind the car the road runs from the inner line 3 m (24 px) left to the outer 3 m right
    assert (image[74, 48 - 22:48 + 22] == raster.road_shade).all()
    assert not (image[74, :48 - 25] == raster.road_shade).any()
    assert not (image[74, 48 + 25:] == raster.road_shade).any()


def test_capture_from_far_outside_the_raster_is_all_grass(camera, raster):
    image = camera.capture(500.0, -300.0, 0.4)
    body = np.ones(image.shape, dtype=bool)
    body[image == EGO_SHADE] = False
    assert (image[body] == raster.grass_shade).all()


def test_turning_left_by_a_right_angle_rotates_the_picture_clockwise(raster):
    centred = EgoCamera(raster, car_row_fraction=0.5)  # car at the image centre: rotations map the grid on itself
    x, y, heading = POSE
    marker = square(x - 1.5, y, 0.3, 0.3)[None]  # 1.5 m to the left of the car
    before = centred.capture(x, y, heading, boxes=marker)
    after = centred.capture(x, y, heading + np.pi / 2, boxes=marker)
    assert before[48, 48 - 12] == BOX_SHADE  # marker to the left...
    assert after[48 - 12, 48] == BOX_SHADE  # ...is now straight ahead
    same = after == np.rot90(before, k=-1)
    ego = (after == EGO_SHADE) | (np.rot90(before, k=-1) == EGO_SHADE)
    assert same[~ego].mean() > 0.99
    assert not np.array_equal(after, before)


def test_boxes_are_dark_where_they_are(camera):
    x, y, heading = POSE
    box = square(x, y + 2.0, 0.3, 0.5)[None]  # 2 m ahead; 0.6 m across the road (x), 1 m along it (y)
    image = camera.capture(x, y, heading, boxes=box)
    dark = image == BOX_SHADE
    rows, cols = np.nonzero(dark)
    assert image[72 - 16, 48] == BOX_SHADE
    assert (rows.min(), rows.max()) == (72 - 16 - 4, 72 - 16 + 3)  # 1 m along = 8 px
    assert cols.min() >= 48 - 3 and cols.max() <= 48 + 2  # 0.6 m across = 4.8 px
    assert 8 * 4 <= dark.sum() <= 8 * 5
    clockwise = camera.capture(x, y, heading, boxes=box[:, ::-1].copy())
    np.testing.assert_array_equal(clockwise, image)
    elsewhere = camera.capture(x, y, heading, boxes=square(x + 100.0, y, 0.3, 0.5)[None])
    np.testing.assert_array_equal(elsewhere, camera.capture(x, y, heading))


def test_ego_car_is_a_bright_box_at_its_fixed_place(camera):
    image = camera.capture(*POSE)
    rows, cols = np.nonzero(image == EGO_SHADE)
    # 0.535 m x 0.295 m at 0.125 m/px -> 4 rows x 2 columns around (row 72, col 48)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (70, 73, 47, 48)
    np.testing.assert_array_equal(camera.capture(-3.0, 7.0, 2.0) == EGO_SHADE, image == EGO_SHADE)


def test_same_inputs_give_identical_bytes(camera):
    boxes = np.stack([square(13.0, 2.0, 0.3, 0.2), square(12.0, 4.0, 0.2, 0.2)])
    first = camera.capture(13.1, 0.2, 1.4, boxes).tobytes()
    assert camera.capture(13.1, 0.2, 1.4, boxes).tobytes() == first
    assert camera.capture(13.1, 0.2, 1.5, boxes).tobytes() != first
    left, right = ring()
    assert TrackRaster(left, right, 0.1).image.tobytes() == TrackRaster(left, right, 0.1).image.tobytes()


def test_out_buffer_is_filled_and_returned(camera):
    out = np.full((96, 96), 7, dtype=np.uint8)
    result = camera.capture(*POSE, out=out)
    assert result is out
    np.testing.assert_array_equal(out, camera.capture(*POSE))
    assert camera.capture(0.0, 0.0, 0.0, out=out) is out
    np.testing.assert_array_equal(out, camera.capture(0.0, 0.0, 0.0))


def test_render_frame_downscales_and_colours_boxes(raster):
    box = square(MIDDLE_M, 0.0, 1.0, 1.0)  # 2 m square on the road at (13, 0)
    trail = np.array([[-MIDDLE_M, -3.0], [-MIDDLE_M, 3.0]])
    frame = render_frame(raster, box[None], [(255, 0, 0)], trail=trail, max_size_px=200)
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert max(frame.shape[:2]) <= 200 and max(frame.shape[:2]) >= 199
    scale = frame.shape[1] / raster.image.shape[1]
    col, row = np.floor(raster.world_to_pixel([[MIDDLE_M, 0.0]])[0] * scale).astype(int)
    assert tuple(frame[row, col]) == (255, 0, 0)
    col, row = np.floor(raster.world_to_pixel([[-MIDDLE_M, 0.0]])[0] * scale).astype(int)
    assert (frame[row - 1:row + 2, col - 1:col + 2] == TRAIL_RGB).all(axis=-1).any()
    col, row = np.floor(raster.world_to_pixel([[0.0, MIDDLE_M]])[0] * scale).astype(int)
    assert frame[row, col, 0] == frame[row, col, 1] == frame[row, col, 2]  # plain road is gray


def test_render_frame_keeps_the_aspect_ratio():
    left, right = ring()
    wide = TrackRaster(left * [2.0, 1.0], right * [2.0, 1.0], 0.1)
    frame = render_frame(wide, np.empty((0, 4, 2)), [], max_size_px=100)
    assert frame.shape[1] == 100
    assert frame.shape[0] == pytest.approx(100 * wide.image.shape[0] / wide.image.shape[1], abs=1)


def test_render_frame_keeps_a_small_raster_at_full_size():
    small = TrackRaster(*ring(), 0.5)
    frame = render_frame(small, np.empty((0, 4, 2)), [], max_size_px=800)
    assert frame.shape == small.image.shape + (3,)
    np.testing.assert_array_equal(frame[..., 1], small.image)


@pytest.mark.parametrize("kwargs, field", [
    (dict(resolution_m=0.0), "resolution_m"),
    (dict(resolution_m=-0.1), "resolution_m"),
    (dict(resolution_m=float("nan")), "resolution_m"),
    (dict(margin_m=-1.0), "margin_m"),
    (dict(tile_edges=-1), "tile_edges"),
    (dict(road_shade=256), "road_shade"),
    (dict(right=ring(359)[1]), "right"),
    (dict(left=np.zeros((360, 3))), "left"),
    (dict(left=np.where(np.arange(720).reshape(360, 2) == 5, np.nan, ring()[0])), "left"),
    (dict(right=np.where(np.arange(720).reshape(360, 2) == 9, np.inf, ring()[1])), "right"),
])
def test_invalid_raster_arguments_name_the_field(kwargs, field):
    left, right = ring()
    args = dict(left=left, right=right, resolution_m=RESOLUTION_M) | kwargs
    with pytest.raises(ValueError, match=field):
        TrackRaster(**args)


@pytest.mark.parametrize("kwargs, field", [
    (dict(width_px=0), "width_px"),
    (dict(view_width_m=float("nan")), "view_width_m"),
    (dict(car_row_fraction=1.5), "car_row_fraction"),
    (dict(ego_length_m=0.0), "ego_length_m"),
])
def test_invalid_camera_arguments_name_the_field(raster, kwargs, field):
    with pytest.raises(ValueError, match=field):
        EgoCamera(raster, **kwargs)


def test_invalid_capture_arguments_raise(camera):
    with pytest.raises(ValueError, match="heading"):
        camera.capture(0.0, 0.0, float("nan"))
    with pytest.raises(ValueError, match="boxes"):
        camera.capture(0.0, 0.0, 0.0, boxes=np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match="boxes"):
        camera.capture(0.0, 0.0, 0.0, boxes=np.full((1, 4, 2), np.nan))
    with pytest.raises(ValueError, match="out"):
        camera.capture(0.0, 0.0, 0.0, out=np.empty((96, 95), dtype=np.uint8))
    with pytest.raises(ValueError, match="out"):
        camera.capture(0.0, 0.0, 0.0, out=np.empty((96, 96), dtype=np.float64))


def test_invalid_render_arguments_name_the_field(raster):
    box = square(0.0, 0.0, 1.0, 1.0)[None]
    with pytest.raises(ValueError, match="colors"):
        render_frame(raster, box, [])
    with pytest.raises(ValueError, match="colors"):
        render_frame(raster, box, [(255, 0)])
    with pytest.raises(ValueError, match="boxes"):
        render_frame(raster, box[:, :3], [(255, 0, 0)])
    with pytest.raises(ValueError, match="trail"):
        render_frame(raster, box, [(255, 0, 0)], trail=np.array([[0.0, np.nan], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="max_size_px"):
        render_frame(raster, box, [(255, 0, 0)], max_size_px=0)
