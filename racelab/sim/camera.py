"""Pictures of the track: a top-down raster, an egocentric grayscale camera and an RGB frame.

Frames and maps used throughout (angles in radians, lengths in metres):

* World: x east, y north.
* Raster pixels (north up, ``res`` metres per pixel):
  ``col = (x - x_min) / res``, ``row = (y_max - y) / res``.
  Pixel ``[r, c]`` covers ``col in [c, c + 1)``, ``row in [r, r + 1)``; its centre is ``(c + 0.5, r + 0.5)``.
* Car frame: ``forward`` along the heading, ``left`` to the car's left, rotated into the world by
  ``world = (x, y) + R(heading) @ (forward, left)`` with ``R(h) = [[cos h, -sin h], [sin h, cos h]]``.
* Camera pixels (``m`` metres per pixel, heading up the image, the car at continuous
  ``(car_col, car_row)``): the point at continuous ``(col, row)`` is
  ``forward = (car_row - row) * m``, ``left = (car_col - col) * m``.

Polygons are filled by the pixel-centre rule: a pixel takes a polygon's shade when its centre lies inside.
"""

import math
import operator

import numba
import numpy as np
from PIL import Image, ImageDraw

BOX_SHADE = 10  # other cars and obstacles in the camera image: darker than any track shade
EGO_SHADE = 255  # the camera's own car: brighter than the painted lines
BOUNDARY_LINE_PX = 2
TRAIL_RGB = (255, 200, 0)
TRAIL_LINE_PX = 2
MAX_RASTER_PIXELS = 1 << 28  # 256 MB of uint8; a larger raster means resolution_m was mistyped


def _number(name, value, rule, holds):
    """``value`` as a float, or a ValueError naming ``name`` unless it is finite and ``holds(value)``."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number {rule}, got {value!r}") from None
    if not (math.isfinite(number) and holds(number)):
        raise ValueError(f"{name} must be a finite number {rule}, got {value!r}")
    return number


def _integer(name, value, low, high):
    """``value`` as an int, or a ValueError naming ``name`` unless it is an integer in ``[low, high]``."""
    try:
        number = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}") from None
    if not low <= number <= high:
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return number


def _finite_array(name, value, shape_text, shape_ok):
    """``value`` as a float64 array, or a ValueError naming ``name`` unless its shape fits and all is finite."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape {shape_text}") from None
    if not shape_ok(array.shape):
        raise ValueError(f"{name} must have shape {shape_text}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must contain only finite values")
    return array


def _rgb(color):
    """``color`` as an (r, g, b) tuple of ints in [0, 255], or a ValueError naming ``colors``."""
    try:
        rgb = tuple(operator.index(channel) for channel in color)
    except TypeError:
        rgb = ()
    if len(rgb) != 3 or not all(0 <= channel <= 255 for channel in rgb):
        raise ValueError(f"colors entries must be (r, g, b) integers in [0, 255], got {color!r}")
    return rgb


class TrackRaster:
    """The track drawn once onto a grayscale grid; every camera image is sampled from it.

    ``image`` is ``(H, W)`` uint8 (read-only, shared by all cameras) covering the boundary points'
    bounding box grown by ``margin_m``; world ``(x, y)`` maps to continuous pixel
    ``(col, row) = ((x - x_min) / resolution_m, (y_max - y) / resolution_m)``.

    ``left`` and ``right`` are ``(N, 2)`` boundary points of a closed track, point ``i`` of one facing
    point ``i`` of the other; the loop closes from ``N - 1`` back to ``0`` (no repeated point).
    The road is the union of the quads ``(left[i], left[i+1], right[i+1], right[i])``; both boundaries
    are painted in ``line_shade`` about 2 px wide, and ``tile_edges > 0`` adds that many 1 px
    transverse lines ``left[i] -> right[i]`` at evenly spaced ``i`` (CarRacing-style tiles; at most N).
    """

    def __init__(self, left, right, resolution_m: float, margin_m: float = 2.0,
                 tile_edges: int = 0, road_shade=105, grass_shade=60, line_shade=230):
        left = _finite_array("left", left, "(N, 2) with N >= 3", lambda s: len(s) == 2 and s[0] >= 3 and s[1] == 2)
        right = _finite_array("right", right, f"{left.shape} like left", lambda s: s == left.shape)
        self.resolution_m = _number("resolution_m", resolution_m, "> 0", lambda v: v > 0)
        margin_m = _number("margin_m", margin_m, ">= 0", lambda v: v >= 0)
        tile_edges = _integer("tile_edges", tile_edges, 0, len(left))
        self.road_shade = _integer("road_shade", road_shade, 0, 255)
        self.grass_shade = _integer("grass_shade", grass_shade, 0, 255)
        self.line_shade = _integer("line_shade", line_shade, 0, 255)

        points = np.concatenate([left, right])
        low = points.min(axis=0) - margin_m
        high = points.max(axis=0) + margin_m
        self.x_min = float(low[0])
        self.y_max = float(high[1])
        width, height = (max(1, math.ceil(n)) for n in (high - low) / self.resolution_m)
        if width * height > MAX_RASTER_PIXELS:
            raise ValueError(f"resolution_m={resolution_m!r} makes a {height} x {width} raster, "
                             f"more than {MAX_RASTER_PIXELS} pixels")

        canvas = Image.new("L", (width, height), self.grass_shade)
        draw = ImageDraw.Draw(canvas)
        # PIL puts pixel centres on integer coordinates, this module at +0.5.
        left_px = self.world_to_pixel(left) - 0.5
        right_px = self.world_to_pixel(right) - 0.5
        quads = np.hstack([left_px, np.roll(left_px, -1, axis=0), np.roll(right_px, -1, axis=0), right_px])
        for quad in quads.tolist():
            draw.polygon(quad, fill=self.road_shade)
        for i in np.arange(tile_edges) * len(left) // tile_edges:
            draw.line([*left_px[i], *right_px[i]], fill=self.line_shade, width=1)
        for boundary in (left_px, right_px):
            loop = np.vstack([boundary, boundary[:1]])
            draw.line(loop.ravel().tolist(), fill=self.line_shade, width=BOUNDARY_LINE_PX, joint="curve")
        self.image = np.asarray(canvas)

    def world_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """(K, 2) world points -> (K, 2) continuous (col, row); floor gives the pixel index."""
        xy = np.asarray(xy, dtype=np.float64)
        if xy.shape[-1:] != (2,):
            raise ValueError(f"xy must have shape (K, 2), got {xy.shape}")
        return np.stack([(xy[..., 0] - self.x_min) / self.resolution_m,
                         (self.y_max - xy[..., 1]) / self.resolution_m], axis=-1)


@numba.njit(cache=True)
def _camera_to_world(row, col, x, y, cos_h, sin_h, car_row, car_col, metres_per_px):
    forward = (car_row - row) * metres_per_px
    left = (car_col - col) * metres_per_px
    return x + forward * cos_h - left * sin_h, y + forward * sin_h + left * cos_h


@numba.njit(cache=True)
def _world_to_camera(wx, wy, x, y, cos_h, sin_h, car_row, car_col, metres_per_px):
    dx = wx - x
    dy = wy - y
    forward = dx * cos_h + dy * sin_h
    left = dy * cos_h - dx * sin_h
    return car_row - forward / metres_per_px, car_col - left / metres_per_px


@numba.njit(cache=True)
def _inside_convex(polygon, px, py):
    """True when (px, py) is inside or on the convex polygon, whichever way its corners turn."""
    turns_left = False
    turns_right = False
    n = polygon.shape[0]
    for i in range(n):
        ax, ay = polygon[i, 0], polygon[i, 1]
        bx, by = polygon[(i + 1) % n, 0], polygon[(i + 1) % n, 1]
        cross = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
        turns_left |= cross > 0.0
        turns_right |= cross < 0.0
    return not (turns_left and turns_right)


@numba.njit(cache=True)
def _capture(raster, grass_shade, view, ego_rect, x, y, heading, boxes, out):
    """Fill ``out`` with the camera image; ``view`` = (car_row, car_col, m, x_min, y_max, res),
    ``ego_rect`` = (row0, row1, col0, col1) of the ego car's fixed box."""
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(heading)):
        raise ValueError("capture: x, y and heading must be finite")
    car_row, car_col, metres_per_px, x_min, y_max, res = view[0], view[1], view[2], view[3], view[4], view[5]
    cos_h = math.cos(heading)
    sin_h = math.sin(heading)
    height, width = out.shape
    raster_height, raster_width = raster.shape

    # Camera -> raster is affine, so the raster (col, row) of camera pixel centres is a start plus steps.
    wx, wy = _camera_to_world(0.5, 0.5, x, y, cos_h, sin_h, car_row, car_col, metres_per_px)
    col_start = (wx - x_min) / res
    row_start = (y_max - wy) / res
    step = metres_per_px / res
    col_per_c, row_per_c = step * sin_h, step * cos_h  # one camera column right = toward the car's right
    col_per_r, row_per_r = -step * cos_h, step * sin_h  # one camera row down = backward
    for r in range(height):
        for c in range(width):
            col = col_start + c * col_per_c + r * col_per_r
            row = row_start + c * row_per_c + r * row_per_r
            if 0.0 <= col < raster_width and 0.0 <= row < raster_height:
                out[r, c] = raster[int(row), int(col)]
            else:
                out[r, c] = grass_shade

    for k in range(boxes.shape[0]):
        box = boxes[k]
        row_lo, row_hi, col_lo, col_hi = np.inf, -np.inf, np.inf, -np.inf
        for j in range(4):
            if not (math.isfinite(box[j, 0]) and math.isfinite(box[j, 1])):
                raise ValueError("capture: boxes must contain only finite values")
            row, col = _world_to_camera(box[j, 0], box[j, 1], x, y, cos_h, sin_h, car_row, car_col, metres_per_px)
            row_lo, row_hi = min(row_lo, row), max(row_hi, row)
            col_lo, col_hi = min(col_lo, col), max(col_hi, col)
        # Only pixel centres within the box's bounding range can be inside; clamp so int() cannot overflow.
        r0 = int(math.ceil(min(max(row_lo, 0.0), height) - 0.5))
        r1 = int(math.floor(min(max(row_hi, 0.0), height) - 0.5))
        c0 = int(math.ceil(min(max(col_lo, 0.0), width) - 0.5))
        c1 = int(math.floor(min(max(col_hi, 0.0), width) - 0.5))
        for r in range(r0, r1 + 1):
            for c in range(c0, c1 + 1):
                wx, wy = _camera_to_world(r + 0.5, c + 0.5, x, y, cos_h, sin_h, car_row, car_col, metres_per_px)
                if _inside_convex(box, wx, wy):
                    out[r, c] = BOX_SHADE

    out[ego_rect[0]:ego_rect[1], ego_rect[2]:ego_rect[3]] = EGO_SHADE
    return out


class EgoCamera:
    """Top-down grayscale view that moves and turns with the car (paper 003's 96x96 observation, CarRacing-like).

    The image is ``width_px`` x ``height_px`` at ``m = view_width_m / width_px`` metres per pixel; the car
    sits at continuous ``(car_col, car_row) = (width_px / 2, car_row_fraction * height_px)`` with its heading
    pointing up the image, so the camera pixel centre ``(c + 0.5, r + 0.5)`` sees the world point
    ``(x, y) + R(heading) @ ((car_row - r - 0.5) * m, (car_col - c - 0.5) * m)``.
    """

    def __init__(self, raster: TrackRaster, width_px=96, height_px=96, view_width_m=12.0,
                 car_row_fraction=0.75, ego_length_m=0.535, ego_width_m=0.295):
        if not isinstance(raster, TrackRaster):
            raise ValueError(f"raster must be a TrackRaster, got {type(raster).__name__}")
        self.raster = raster
        self.width_px = _integer("width_px", width_px, 1, 1 << 16)
        self.height_px = _integer("height_px", height_px, 1, 1 << 16)
        self.view_width_m = _number("view_width_m", view_width_m, "> 0", lambda v: v > 0)
        self.car_row_fraction = _number("car_row_fraction", car_row_fraction, "in [0, 1]", lambda v: 0 <= v <= 1)
        self.ego_length_m = _number("ego_length_m", ego_length_m, "> 0", lambda v: v > 0)
        self.ego_width_m = _number("ego_width_m", ego_width_m, "> 0", lambda v: v > 0)
        self.metres_per_px = self.view_width_m / self.width_px

        car_row = self.car_row_fraction * self.height_px
        car_col = self.width_px / 2
        self._view = np.array([car_row, car_col, self.metres_per_px,
                               raster.x_min, raster.y_max, raster.resolution_m])
        # The ego car never moves in the image: a fixed block of whole pixels, at least one each way.
        rows = max(1, round(self.ego_length_m / self.metres_per_px))
        cols = max(1, round(self.ego_width_m / self.metres_per_px))
        row0 = round(car_row - rows / 2)
        col0 = round(car_col - cols / 2)
        self._ego_rect = np.clip([row0, row0 + rows, col0, col0 + cols], 0,
                                 [self.height_px] * 2 + [self.width_px] * 2).astype(np.int64)
        self._no_boxes = np.empty((0, 4, 2))
        self._shape = (self.height_px, self.width_px)

    def capture(self, x, y, heading, boxes: np.ndarray | None = None, out=None) -> np.ndarray:
        """(height_px, width_px) uint8 view from pose (x, y, heading).

        Nearest-neighbour samples of the raster (grass outside it), then ``boxes`` ((K, 4, 2) world
        corners of convex polygons, in order) filled with BOX_SHADE, then the ego car in EGO_SHADE.
        Writes into ``out`` when given (no allocation) and returns it.
        """
        boxes = self._no_boxes if boxes is None else np.asarray(boxes, dtype=np.float64)
        if boxes.ndim != 3 or boxes.shape[1:] != (4, 2):
            raise ValueError(f"boxes must have shape (K, 4, 2), got {boxes.shape}")
        if out is None:
            out = np.empty(self._shape, dtype=np.uint8)
        elif out.shape != self._shape or out.dtype != np.uint8:
            raise ValueError(f"out must be a uint8 array of shape {self._shape}, got {out.dtype} {out.shape}")
        return _capture(self.raster.image, self.raster.grass_shade, self._view, self._ego_rect,
                        float(x), float(y), float(heading), boxes, out)


def render_frame(raster: TrackRaster, boxes: np.ndarray, colors: list[tuple[int, int, int]],
                 trail: np.ndarray | None = None, max_size_px: int = 800) -> np.ndarray:
    """(H, W, 3) uint8 top-down picture of the whole track for ``render_mode="rgb_array"``.

    The raster in gray, box-filtered down so the longest side is at most ``max_size_px`` (never
    enlarged), then the ``trail`` polyline ((K, 2) world points) in TRAIL_RGB and each box
    ((K, 4, 2) world corners) filled with its ``colors`` entry, drawn at the reduced scale.
    """
    boxes = _finite_array("boxes", boxes, "(K, 4, 2)", lambda s: len(s) == 3 and s[1:] == (4, 2))
    if len(colors) != len(boxes):
        raise ValueError(f"colors must give one (r, g, b) per box: {len(colors)} colors for {len(boxes)} boxes")
    colors = [_rgb(color) for color in colors]
    if trail is not None:
        trail = _finite_array("trail", trail, "(K, 2)", lambda s: len(s) == 2 and s[1] == 2)
    max_size_px = _integer("max_size_px", max_size_px, 1, 1 << 16)

    height, width = raster.image.shape
    scale = min(1.0, max_size_px / max(height, width))
    size = (min(max_size_px, max(1, round(width * scale))), min(max_size_px, max(1, round(height * scale))))
    frame = Image.fromarray(raster.image).resize(size, Image.Resampling.BOX).convert("RGB")
    draw = ImageDraw.Draw(frame)
    frame_per_raster_px = np.array([size[0] / width, size[1] / height])

    def to_frame(xy):
        # PIL puts pixel centres on integer coordinates, this module at +0.5.
        return (raster.world_to_pixel(xy) * frame_per_raster_px - 0.5).ravel().tolist()

    if trail is not None and len(trail) >= 2:
        draw.line(to_frame(trail), fill=TRAIL_RGB, width=TRAIL_LINE_PX, joint="curve")
    for box, color in zip(boxes, colors):
        draw.polygon(to_frame(box), fill=color)
    return np.array(frame)  # a writable copy the caller owns
