"""Shared pieces for the controller tests, as fixtures: hand-made tracks and their lines, the
car, a kinematic-bicycle plant loop and a simple lidar.

The tests build their own tracks so that they do not depend on the shipped files.
"""
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest

from racelab.control import centerline, kinematic_bicycle_step, minimum_curvature_line, to_action
from racelab.sim.track import Track

# The F1TENTH car of paper 001 (Table 3.4) and the plant's motor: what motor = +-1 does.
WHEELBASE = 0.33
MAX_STEER = 0.35
ACCEL_AT_FULL_MOTOR = 4.0
BRAKE_AT_FULL_MOTOR = 6.0
PLANT_DT = 0.01
MARGIN = 0.25  # half the car's width (0.295 / 2) plus 0.1 m


def ellipse_track(a=12.0, b=7.0, half_width=1.2, n=200) -> Track:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return Track(np.column_stack([a * np.cos(t), b * np.sin(t)]), np.full(n, half_width), np.full(n, half_width),
                 name="ellipse")


def wavy_track(radius=10.0, amplitude=0.2, waves=4, half_width=1.0, n=300) -> Track:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    r = radius * (1.0 + amplitude * np.sin(waves * t))
    return Track(np.column_stack([r * np.cos(t), r * np.sin(t)]), np.full(n, half_width), np.full(n, half_width),
                 name="wavy")


def random_loop_track(seed=3, n=300) -> Track:
    """A smooth random-ish loop: a circle with a few random low harmonics, uneven widths."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    r = 12.0 + sum(1.5 / k * rng.uniform(-1, 1) * np.cos(k * t + rng.uniform(0, 2 * np.pi)) for k in range(2, 6))
    w_right = 1.1 + 0.2 * np.sin(3 * t)
    w_left = 1.1 - 0.2 * np.cos(2 * t)
    return Track(np.column_stack([r * np.cos(t), r * np.sin(t)]), w_right, w_left, name="random_loop")


def rounded_rectangle_track(length=20.0, width=10.0, radius=2.5, half_width=1.0, step=0.25) -> Track:
    """Four straights joined by quarter circles, counter-clockwise."""
    centres = [(length / 2 - radius, width / 2 - radius), (-(length / 2 - radius), width / 2 - radius),
               (-(length / 2 - radius), -(width / 2 - radius)), (length / 2 - radius, -(width / 2 - radius))]
    pieces = []
    for k, (cx, cy) in enumerate(centres):
        arc = k * np.pi / 2 + np.arange(0.0, np.pi / 2, step / radius)
        pieces.append(np.column_stack([cx + radius * np.cos(arc), cy + radius * np.sin(arc)]))
        start = np.array([cx, cy]) + radius * np.array([np.cos((k + 1) * np.pi / 2), np.sin((k + 1) * np.pi / 2)])
        nx, ny = centres[(k + 1) % 4]
        end = np.array([nx, ny]) + radius * np.array([np.cos((k + 1) * np.pi / 2), np.sin((k + 1) * np.pi / 2)])
        count = max(int(np.linalg.norm(end - start) / step), 1)
        pieces.append(start + (end - start) * np.arange(count)[:, None] / count)
    xy = np.vstack(pieces)
    return Track(xy, np.full(len(xy), half_width), np.full(len(xy), half_width), name="rounded_rectangle")


TRACK_BUILDERS = {"ellipse": ellipse_track, "wavy": wavy_track, "random_loop": random_loop_track,
                  "rounded_rectangle": rounded_rectangle_track}


@pytest.fixture(scope="session")
def tracks():
    return {name: build() for name, build in TRACK_BUILDERS.items()}


@pytest.fixture(scope="session")
def lines(tracks):
    """Per track: {"centerline": RacingLine, "racing_line": RacingLine}."""
    return {name: {"centerline": centerline(track), "racing_line": minimum_curvature_line(track, MARGIN)}
            for name, track in tracks.items()}


# ----------------------------------------------------------------------------- closed loop

@dataclass
class Lap:
    lap_time: float | None          # None: the lap was not completed
    worst_offset_ratio: float       # max over the run of |d| / (width on that side); > 1 = off the track
    commands: list = field(default_factory=list)  # (target_speed, steering, steering_before) per control step


def drive_lap(track: Track, command, control_every: int = 1, time_limit: float = 60.0,
              speed_gain: float = 1.0) -> Lap:
    """Drive the kinematic bicycle (PLANT_DT) from the start line until one lap is done.

    `command(state, steering) -> (target_speed, steering_rad)` is called every `control_every`
    plant steps; its answer goes through `to_action` and the plant's motor. Stops early when
    the car leaves the track.
    """
    x, y, yaw = track.pose_at(0.0)
    state = np.array([x, y, yaw, 0.0])
    steering = 0.0
    s_previous, _, hint = track.project(x, y)
    progress, worst = 0.0, 0.0
    lap = Lap(None, 0.0)
    target = (0.0, 0.0)
    for step in range(int(time_limit / PLANT_DT)):
        if step % control_every == 0:
            target = command(state, steering)
            lap.commands.append((*target, steering))
        motor, steer = to_action(*target, state[3], MAX_STEER, gain=speed_gain)
        accel = motor * (ACCEL_AT_FULL_MOTOR if motor > 0 else BRAKE_AT_FULL_MOTOR)
        steering = float(steer) * MAX_STEER
        state = kinematic_bicycle_step(state, accel, steering, WHEELBASE, PLANT_DT)
        s, d, hint = track.project(state[0], state[1], hint)
        width = track.interpolate(track.w_left if d > 0 else track.w_right, s)
        worst = max(worst, abs(d) / width)
        if worst > 1.0:
            break
        progress += (s - s_previous + track.length / 2) % track.length - track.length / 2
        s_previous = s
        if progress >= track.length:
            lap.lap_time = (step + 1) * PLANT_DT
            break
    lap.worst_offset_ratio = worst
    return lap


# ----------------------------------------------------------------------------- a lidar

def lidar_scan(segments: np.ndarray, x: float, y: float, yaw: float, angles: np.ndarray,
               max_range: float) -> np.ndarray:
    """Ranges from (x, y) along yaw + angles to the nearest of the (m, 4) wall segments."""
    direction = np.stack([np.cos(yaw + angles), np.sin(yaw + angles)], axis=1)[:, None, :]  # (beams, 1, 2)
    start, edge = segments[None, :, :2], segments[None, :, 2:] - segments[None, :, :2]
    offset = start - np.array([x, y])
    cross = direction[..., 0] * edge[..., 1] - direction[..., 1] * edge[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        distance = (offset[..., 0] * edge[..., 1] - offset[..., 1] * edge[..., 0]) / cross
        along_edge = (offset[..., 0] * direction[..., 1] - offset[..., 1] * direction[..., 0]) / cross
    hit = (distance > 0) & (along_edge >= 0) & (along_edge <= 1)
    return np.minimum(np.where(hit, distance, np.inf).min(axis=1), max_range)


def wall_segments(track: Track, stride: int = 5) -> np.ndarray:
    """Both boundaries as (m, 4) segments, every `stride`-th point (chords of ~0.5 m)."""
    rings = (track.left[::stride], track.right[::stride])
    return np.vstack([np.hstack([ring, np.roll(ring, -1, axis=0)]) for ring in rings])


# ----------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="session")
def car():
    return SimpleNamespace(wheelbase=WHEELBASE, max_steer=MAX_STEER, margin=MARGIN, plant_dt=PLANT_DT)


@pytest.fixture(scope="session")
def drive():
    return drive_lap


@pytest.fixture(scope="session")
def lidar():
    return SimpleNamespace(scan=lidar_scan, walls=wall_segments)
