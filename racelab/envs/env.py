"""`RaceEnv`: the Gymnasium environment that every racelab setup is built from (see its docstring),
and `validate_env_kwargs`: the allowed range of every one of its arguments, in one place.
"""
from __future__ import annotations

import inspect
import math
import numbers
import os
from dataclasses import fields, replace
from typing import NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from racelab.envs.real_car import ActionDelay, delay_steps, episode_value
from racelab.envs.rewards import Reward, StepFacts
from racelab.envs.rules import (Rule, choice, convert_arguments, flag, integer, mapping, names, optional, pair, real,
                                value_or_range)
from racelab.envs.sensors import SENSORS
from racelab.sim.camera import EgoCamera, TrackRaster, render_frame
from racelab.sim.laps import LapCounter
from racelab.sim.lidar import Lidar, SegmentIndex
from racelab.sim.path import ClosedPath
from racelab.sim.track import Track, load_track
from racelab.sim.vehicle import G, VehicleParams, vehicle_preset
from racelab.sim.world import WALL_THICKNESS_M, World

TERMINATIONS = ("crash", "off_track", "laps", "standstill", "out_of_bounds", "reversed")
SPAWNS = ("start", "random")
DIRECTIONS = ("forward", "reverse", "random")
RENDER_MODES = ("rgb_array",)
# The farthest the car may travel in one physics step: half a wall, so a car that reaches a wall
# within a step is less than half-way into it, and the contact pushes it back onto the road.
MAX_STEP_TRAVEL_M = 0.5 * WALL_THICKNESS_M
# The longest physics step in any case: the explicit tire step and pymunk's contacts are tested up
# to it (tests/test_env.py); at 0.1 s a slow car can end up stuck inside a wall.
MAX_PHYSICS_DT_S = 0.02


class RaceEnv(gym.Env):
    """A car on a closed track: race it for laps with the sensors, reward and rules you choose.

    ## Description

    A pymunk 2D world: the car is a rigid box driven by a dynamic single-track tire model
    (`racelab.sim.vehicle`), the track (`racelab.sim.track`) is a centerline with a width on
    each side, bounded by walls (0.5 m thick convex quads `runoff_m` beyond the boundary lines)
    and/or by painted lines (``boundary="lines"``: leaving is counted per tire). Obstacles
    (static boxes) and bots (kinematic cars driving the centerline) are optional. The papers'
    setups are presets of this class (`racelab.envs.setups`, ids ``racelab/...-v0``).

    ## Action space

    ``Box(-1, 1, (2,), float32)``: ``[motor, steering]``.

    - ``motor > 0`` drives (four-wheel drive, constant force then constant power, no force above
      the car's ``v_max``); ``motor < 0`` brakes while the car rolls forward (the brake stops the
      car, never reverses it within a physics step) and, once it is stopped (``vx <= 0.05 m/s``),
      drives it backwards, up to ``v_reverse``. With the ``deepracer`` car the motor is a target
      speed ``motor * v_max`` instead (so ``motor < 0`` also reverses).
    - ``steering``: the commanded wheel angle as a share of the car's ``max_steer``, positive to
      the left; the servo follows it at most ``max_steer_rate``.

    Actions outside the box are clipped to it. An action that is not two real numbers (wrong
    shape, strings, complex numbers, NaN or infinity) raises ``ValueError``.

    ## Observation space

    The sensors named in ``sensors`` (`racelab.envs.sensors.SENSORS`; each sensor's space is
    built from the arguments below), as a ``Dict`` space, or with ``obs_format="flat"`` one
    float32 ``Box`` in the order given (a single sensor keeps its own space, e.g. the uint8
    camera image):

    | sensor | shape | meaning |
    | --- | --- | --- |
    | lidar | (lidar_rays / lidar_pool,) | ranges (m, or a share of lidar_range[1] when lidar_normalize) over lidar_fov_deg; each the nearest of lidar_pool adjacent beams |
    | velocity | (3,) | body-frame vx, vy (m/s), yaw rate (rad/s) |
    | acceleration | (3,) | body-frame ax, ay (m/s^2), yaw acceleration (rad/s^2) over the last step |
    | yaw_error | (1,) | heading minus the centerline tangent (rad), in (-pi, pi] |
    | contact | (1,) | 1 if the car touched a wall, obstacle or car during the last step |
    | curvature_preview | (preview_points,) | centerline curvature (1/m) ahead, preview_spacing_m apart |
    | previous_action | (2,) | the last [motor, steering] applied |
    | previous_steering | (1,) | the last steering command |
    | camera | camera_size | top-down grayscale uint8 image around the car |

    ## Rewards

    ``r_t = sum_i w_i * term_i``: a preset name or a dict of weights (`racelab.envs.rewards`):
    ``"progress"`` (paper 001: metres along the centerline, -0.001 per step, -1 per step standing
    still), ``"progress_crash"`` (the same, -5 for a crash), ``"sparse"`` (paper 000: 3 per checkpoint, ``t_standard - t`` at lap end, -5 with more
    than ``max_tires_off`` tires off), ``"dense"`` (paper 000's ``|v| (1 - beta e_y)``, e_y from
    ``reference_line``), ``"deepracer"`` (paper 002), ``"tiles"`` (paper 003: +1000/N per new tile,
    -0.1 per step). ``info["reward_terms"]`` holds each weighted term.

    ## Starting state

    ``spawn="start"``: on the centerline at the start line (s = 0), pointing along the track;
    ``spawn="random"``: a uniform random s, a lateral offset uniform in ``spawn_lateral`` of the
    free half-width, the speed uniform in ``rolling_start_mps``. ``reset(seed=..., options={"s":
    m, "d": m, "speed": m/s})`` pins any of the three; ``d`` must lie on the road and ``|speed|``
    at most the car's top speed (the `validate_env_kwargs` bound). Obstacles are spread over the
    lap beyond 15 % after the spawn, bots evenly around it. ``direction="random"``: each reset
    first draws the lap direction, forward or reverse with probability 1/2 each, from the same
    generator (so ``reset(seed=...)`` replays it); the spawn is then drawn on that track.

    ## Episode end

    ``terminated`` when an event in ``terminate_on`` happens: ``"crash"`` (any contact),
    ``"off_track"`` (more than ``max_tires_off`` tires outside the boundary lines), ``"laps"``
    (``n_laps`` laps done), ``"standstill"`` (slower than ``standstill_mps`` for longer than
    ``standstill_s``), ``"out_of_bounds"`` (the car's centre outside the square of half side
    ``playfield_m`` around the centre of the track's bounding box: CarRacing's playfield),
    ``"reversed"`` (progress fell in each of the last ``reverse_steps`` control steps: driving the
    wrong way, or circling; AWS DeepRacer's "reversed" episode end). ``truncated`` after ``max_time_s`` of simulated time. Stepping an ended
    episode raises ``RuntimeError`` until ``reset()`` (Gymnasium's vector envs and SB3's
    ``VecEnv`` reset ended episodes themselves).

    ``info``: progress (laps since the spawn, fractional), lap_count, lap_times, checkpoint,
    contact, off_track, tires_off, out_of_bounds, speed, velocity, pose (x, y, yaw), steering, s, d,
    time, direction (the episode's: "forward" or "reverse"), reward_terms.

    ## State

    What the sensors (`racelab.envs.sensors`) and a wrapper may read after ``reset`` and each
    ``step``: ``car`` (pose, velocities), ``frenet_s`` and ``frenet_d`` (arc length and signed
    lateral offset of the nearest centerline point, m), ``track_index`` (its centerline segment),
    ``velocity`` (body frame vx, vy, yaw rate) and ``acceleration`` (its change over the last
    step), ``contact`` (the last step touched something), ``last_action`` (``[motor, steering]``
    as applied), ``dynamic_segments()`` (the other cars' and the obstacles' edges the lidar sees)
    and ``scan_buffer`` (the lidar's output array, reused every step).

    ## Arguments

    Every argument is checked at construction by `validate_env_kwargs` (an error names the
    argument, the value and the allowed range).

    | name | type | unit | default | meaning |
    | --- | --- | --- | --- | --- |
    | track | str, path or Track | - | "default" | a shipped track name (``racelab tracks``) or a CSV file |
    | car | str or VehicleParams | - | "f1tenth" | car preset: "f1tenth", "deepracer" or "carracing" (CarRacing-v3's, `racelab.sim.vehicle.CARRACING`) |
    | speed_limit_mps | float or None | m/s | None | cap the car's top speed (no motor force above it); None: the car's own |
    | friction_scale | float | - | 1.0 | multiplies the car's tyre-road friction mu (a real floor's lower grip) |
    | reverse | bool | - | True | a negative motor command reverses the car once stopped; False: it only brakes (CarRacing's brake) |
    | direction | str | - | "forward" | "forward", "reverse" (drive the track the other way) or "random" (either, drawn at each reset) |
    | sensors | tuple of str | - | ("lidar", "velocity") | the observation's sensors, see above |
    | obs_format | str | - | "dict" | "dict" or "flat" (one vector; not the camera with others) |
    | lidar_rays | int | - | 1080 | lidar beams, >= 1 |
    | lidar_fov_deg | float | deg | 270.0 | lidar field of view, (0, 360], centred ahead |
    | lidar_range | (float, float) | m | (0.06, 10.0) | (min, max) reading, 0 <= min < max |
    | lidar_normalize | bool | - | False | divide readings by the max range |
    | lidar_pool | int | - | 1 | min-pool groups of this many adjacent beams into one (divides lidar_rays) |
    | lidar_noise_std | float or (float, float) | m | 0.0 | std of Gaussian noise added to each reading (then clipped); a (low, high) range: drawn at every reset |
    | lidar_sees | str | - | "walls" | "walls" (wall faces) or "lines" (the boundary lines) |
    | camera_size | (int, int) | px | (96, 96) | camera image (height, width) |
    | camera_view_m | float | m | 8.0 | width of the ground the camera sees |
    | camera_car_row | float | - | 0.75 | the car's row as a share of the image height (0 top, 1 bottom) |
    | preview_points | int | - | 30 | curvature preview points |
    | preview_spacing_m | float | m | 2.0 | spacing of the preview points along the centerline |
    | reward | str or dict | - | "progress" | reward preset or {term: weight} |
    | reward_params | dict or None | - | None | reward parameters (t_standard, beta, d_safe, ...) |
    | physics_dt | float | s | 0.01 | physics step, at most the car's wall bound (see below) |
    | action_repeat | int | - | 1 | physics steps per action (control step = physics_dt * action_repeat) |
    | action_delay_s | float or (float, float) | s | 0.0 | actuation latency, in [0, 1]: the car executes the action of round(delay / control step) steps ago (no motor, wheels straight before); a (low, high) range: drawn at every reset |
    | boundary | str | - | "walls" | "walls" (contact) or "lines" (tires off counted) |
    | runoff_m | float or None | m | 0.0 | walls this far beyond the lines; None: no walls (boundary "lines") |
    | off_road_grip | float | - | 1.0 | share of a tire's grip off the road, in (0, 1] (CarRacing's grass: 0.6) |
    | playfield_m | float or None | m | None | half side of the square playfield around the track's centre, for "out_of_bounds" |
    | spawn | str | - | "start" | "start" or "random" |
    | spawn_lateral | float | - | 0.5 | share of the free half-width a random spawn may use, [0, 1] |
    | rolling_start_mps | (float, float) | m/s | (0.0, 0.0) | spawn speed range (low, high), 0 <= low <= high <= top speed |
    | terminate_on | tuple of str | - | ("crash", "laps") | events that end the episode, see above |
    | n_laps | int | - | 1 | laps for "laps", >= 1 |
    | max_time_s | float | s | 120.0 | simulated time before truncation |
    | standstill_s | float | s | 1.0 | how long the car may stand still |
    | standstill_mps | float | m/s | 0.1 | below this speed the car stands still |
    | reverse_steps | int | - | 15 | control steps in a row of falling progress for "reversed" (AWS DeepRacer's NUMBER_OF_REVERSE_COUNTS) |
    | max_tires_off | int | - | 2 | tires (0-3) allowed off the track before "off_track" |
    | n_checkpoints | int | - | 10 | checkpoints per lap (lap counting, sparse reward), >= 1 |
    | n_tiles | int | - | 0 | reward tiles per lap (0: none) |
    | obstacles | int | - | 0 | static boxes on the track |
    | obstacle_size_m | (float, float) | m | (0.3, 0.2) | obstacle (length, width) |
    | bots | int | - | 0 | scripted cars on the centerline |
    | bot_speed_mps | float | m/s | 0.5 | the bots' speed, at most the car's top speed |
    | domain_randomization | dict or None | - | None | {car parameter: (low, high) factor}, drawn at every reset |
    | reference_line | (n, 2) array or None | m | None | the line the dense reward's e_y is measured from |
    | render_mode | str or None | - | None | "rgb_array" or None |

    **No tunnelling.** The car's top speed ``v_top`` is its ``v_max`` (``v_reverse`` if larger)
    at the highest ``domain_randomization`` factor: above it the motor gives no force, and
    brakes, drag and rolling resistance only slow the car. In one physics step the tires'
    friction circles (at most ``mu m g`` in all) and the motor (at most ``m max_accel``) add at
    most ``(max_accel + mu g) physics_dt`` to the speed, and contacts are inelastic. So with
    ``(v_top + (max_accel + mu g) physics_dt) physics_dt <= MAX_STEP_TRAVEL_M`` (half the
    0.5 m wall) the car enters a wall less than half-way within a step and is pushed back
    onto the road. The spawn speed (``rolling_start_mps``, ``options["speed"]``) and the bots'
    speed are at most ``v_top``. That bounds ``physics_dt`` to 0.0123 s for the f1tenth car
    (v_max 20 m/s) and 0.103 s for the deepracer car (1 m/s); in any case it is at most
    ``MAX_PHYSICS_DT_S`` = 0.02 s, the longest step the explicit tire model and pymunk's
    contacts are tested with (at 0.1 s the deepracer car can get stuck inside a wall).
    `max_physics_dt` computes the bound. (Where two sections of road run close together a wall
    is thinner; crossing it lands on the other section, not outside the track.)

    ## Version history

    - v0 (``racelab/Race-v0``, ``F1Tenth-v0``, ``SparseRace-v0``, ``DeepRacer-v0``,
      ``TileRace-v0``): the first version. Changed within v0: the lateral tire force is
      multiplied by mu as in the F1TENTH gym model (about 5 % stiffer tires with the f1tenth
      car, mu = 1.0489), so episodes of the four ids that drive it differ from those recorded
      before (data/results/determinism_traces.json; DeepRacer-v0, mu = 1, is unchanged); every
      argument is validated; stepping an ended episode raises. Added within v0: ``lidar_pool``
      (default 1) and ``speed_limit_mps`` (default None), so earlier episodes are unchanged;
      ``direction="random"`` (a direction drawn at every reset; "forward" and "reverse" draw
      nothing, so their episodes are unchanged) and ``info["direction"]``. Added within v0 for the
      sim-to-real proxy (`racelab.envs.real_car`, ``racelab/F1TenthReal-v0``): ``friction_scale``
      (default 1), ``action_delay_s`` (default 0) and ``(low, high)`` ranges of it and of
      ``lidar_noise_std``, drawn at every reset after the spawn (fixed values draw nothing, so
      earlier episodes are unchanged). Added within v0: ``reverse`` (default True, unchanged);
      changed within v0: ``TileRace-v0`` sets it False, so its brake no longer reverses the car
      (chapter 04's first DQN, trained where it did, scored by driving backwards at the 5 m/s
      reverse top speed; `data/runs/chapter04_pilots/`).
    - v1 (``racelab/TileRace-v1``, `racelab.envs.setups.make_tiles_v1`): TileRace as CarRacing-v3
      plays it (chapter 04). ``TileRace-v0`` stays as it was, for its recorded runs. What v1 needs
      was added within v0, its defaults leaving every earlier episode unchanged
      (data/results/determinism_traces.json): ``off_road_grip`` (default 1: grip off the road),
      ``playfield_m`` (default None) with the termination ``"out_of_bounds"`` and
      ``info["out_of_bounds"]``, the reward term ``out_of_bounds`` (preset ``"carracing"``), and the
      car ``"carracing"`` (`VehicleParams.power_throttle`, default False).
    - v1 (``racelab/DeepRacer-v1``, `racelab.envs.setups.make_deepracer_v1`): DeepRacer-v0 and AWS
      DeepRacer's "reversed" episode end (chapter 05: v0 pays a car that turns round). ``DeepRacer-v0``
      stays as it was. Added within v0: the termination ``"reversed"``, ``reverse_steps`` (default 15) and
      ``info["reversed"]``; no v0 id ends on it, so their episodes are unchanged.
    """
    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 25}

    def __init__(
        self,
        track="default",
        car="f1tenth",
        speed_limit_mps: float | None = None,
        friction_scale: float = 1.0,
        reverse: bool = True,
        direction: str = "forward",
        sensors=("lidar", "velocity"),
        obs_format: str = "dict",
        lidar_rays: int = 1080,
        lidar_fov_deg: float = 270.0,
        lidar_range: tuple[float, float] = (0.06, 10.0),
        lidar_normalize: bool = False,
        lidar_pool: int = 1,
        lidar_noise_std: float | tuple[float, float] = 0.0,
        lidar_sees: str = "walls",
        camera_size: tuple[int, int] = (96, 96),
        camera_view_m: float = 8.0,
        camera_car_row: float = 0.75,
        preview_points: int = 30,
        preview_spacing_m: float = 2.0,
        reward="progress",
        reward_params: dict | None = None,
        physics_dt: float = 0.01,
        action_repeat: int = 1,
        action_delay_s: float | tuple[float, float] = 0.0,
        boundary: str = "walls",
        runoff_m: float | None = 0.0,
        off_road_grip: float = 1.0,
        playfield_m: float | None = None,
        spawn: str = "start",
        spawn_lateral: float = 0.5,
        rolling_start_mps: tuple[float, float] = (0.0, 0.0),
        terminate_on=("crash", "laps"),
        n_laps: int = 1,
        max_time_s: float = 120.0,
        standstill_s: float = 1.0,
        standstill_mps: float = 0.1,
        reverse_steps: int = 15,
        max_tires_off: int = 2,
        n_checkpoints: int = 10,
        n_tiles: int = 0,
        obstacles: int = 0,
        obstacle_size_m: tuple[float, float] = (0.3, 0.2),
        bots: int = 0,
        bot_speed_mps: float = 0.5,
        domain_randomization: dict | None = None,
        reference_line=None,
        render_mode: str | None = None,
    ):
        # Every argument, checked and in its normal form (tuples, floats, ints).
        c = validate_env_kwargs({k: v for k, v in locals().items() if k not in ("self", "__class__")})
        self.config = c
        self.car_params = car_params(c)
        self.sensors = c["sensors"]
        self.obs_format, self.boundary, self.spawn = c["obs_format"], c["boundary"], c["spawn"]
        self.spawn_lateral = c["spawn_lateral"]
        self.physics_dt, self.action_repeat = c["physics_dt"], c["action_repeat"]
        self.dt = self.physics_dt * self.action_repeat
        self.rolling_start_mps = c["rolling_start_mps"]
        self.terminate_on = frozenset(c["terminate_on"])
        self.n_laps, self.max_time_s = c["n_laps"], c["max_time_s"]
        self.reverse_steps = c["reverse_steps"]
        self.standstill_s, self.standstill_mps, self.max_tires_off = (c["standstill_s"], c["standstill_mps"],
                                                                      c["max_tires_off"])
        self.n_checkpoints, self.n_tiles = c["n_checkpoints"], c["n_tiles"]
        self.n_obstacles, self.obstacle_size_m = c["obstacles"], c["obstacle_size_m"]
        self.n_bots, self.bot_speed_mps = c["bots"], c["bot_speed_mps"]
        self.off_road_grip, self.playfield_m = c["off_road_grip"], c["playfield_m"]
        self.domain_randomization = c["domain_randomization"]
        self.top_speed = top_speed(self.car_params, self.domain_randomization)
        self.reward_fn = Reward(c["reward"], {"max_tires_off": self.max_tires_off, **c["reward_params"]})
        # The line the dense reward's e_y is measured from (paper 000's SAC-d): (n, 2) points, e.g. a
        # racing line from racelab.control; the centerline when None.
        self.reference = None if c["reference_line"] is None else ClosedPath(c["reference_line"])
        self.render_mode = c["render_mode"]

        self.lidar = Lidar(c["lidar_rays"], math.radians(c["lidar_fov_deg"]), *c["lidar_range"])
        self.lidar_normalize = c["lidar_normalize"]
        # This episode's lidar noise std (m) and actuation delay: set at every reset (`_draw_real_car`).
        self.lidar_noise_std, self.action_delay = 0.0, ActionDelay(0)
        self.lidar_pool = c["lidar_pool"]
        self.preview_offsets = c["preview_spacing_m"] * np.arange(1, c["preview_points"] + 1)
        self.camera_size = c["camera_size"]
        self.lay_track(c["track"])

        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._spaces = {name: SENSORS[name].space(self) for name in self.sensors}
        self._readers = [(name, SENSORS[name].read) for name in self.sensors]
        if self.obs_format == "dict":
            self.observation_space = spaces.Dict(self._spaces)
        elif len(self.sensors) == 1:
            self.observation_space = self._spaces[self.sensors[0]]
        else:
            parts = [self._spaces[k] for k in self.sensors]
            self.observation_space = spaces.Box(np.concatenate([p.low for p in parts]),
                                                np.concatenate([p.high for p in parts]), dtype=np.float32)
            ends = np.cumsum([p.shape[0] for p in parts])
            self._flat_slices = [(read, slice(e - p.shape[0], e)) for (_, read), p, e in zip(self._readers, parts, ends)]
            self._flat_buffer = np.zeros(ends[-1], dtype=np.float32)
        self._ended = None  # why the last episode ended ("terminated"/"truncated"), None while it runs

    def lay_track(self, track) -> None:
        """Put the world on `track` (a name, a CSV path or a Track; driven in ``direction``): its
        walls, the lidar's segments and the camera's raster. `__init__` calls it; an env that
        changes its track between episodes (`racelab.envs.generated_tracks`) calls it before
        `reset`. The spaces do not depend on the track. With ``direction="random"`` the env
        stands on the forward track until a reset draws the episode's direction."""
        self._source_track = load_track(track)
        self._layouts: dict[str, _Layout] = {}  # per direction, built when first driven
        self._use_layout("reverse" if self.config["direction"] == "reverse" else "forward")

    def _use_layout(self, direction: str) -> None:
        """Switch to the world on the track driven in `direction` ("forward" or "reverse"), built
        once: a random direction then costs no rebuild of the reversed track, its walls or raster."""
        if direction not in self._layouts:
            self._layouts[direction] = self._build_layout(direction)
        self.track, self.world, self.lidar_index, self._raster, self.camera = self._layouts[direction]
        self.direction = direction
        self._playfield_centre = playfield_centre(self.track, self.playfield_m)
        self.car = None

    def _build_layout(self, direction: str) -> "_Layout":
        c = self.config
        track = self._source_track.reversed() if direction == "reverse" else self._source_track
        runoff_m = c["runoff_m"]
        world = World(track, runoff_m)
        line_segments = track.boundary_segments(0.0)
        seen = world.wall_segments if (c["lidar_sees"] == "walls" and runoff_m is not None) else line_segments
        raster = camera = None
        if "camera" in self.sensors:
            height, width = self.camera_size
            # Raster pixels as large as camera pixels, so the painted lines never fall between samples.
            raster = TrackRaster(track.left, track.right, c["camera_view_m"] / width, tile_edges=self.n_tiles)
            camera = EgoCamera(raster, width, height, c["camera_view_m"], c["camera_car_row"],
                               ego_length_m=self.car_params.length, ego_width_m=self.car_params.width)
        return _Layout(track, world, SegmentIndex(seen), raster, camera)

    # ------------------------------------------------------------------ sensors

    def _sense(self):
        if self.obs_format == "dict":
            return {name: np.asarray(read(self), dtype=self._spaces[name].dtype) for name, read in self._readers}
        if len(self.sensors) == 1:
            return np.asarray(self._readers[0][1](self), dtype=self.observation_space.dtype)
        buffer = self._flat_buffer  # filled in place: one small write per sensor, one copy out
        for read, part in self._flat_slices:
            buffer[part] = read(self)
        return buffer.copy()

    def dynamic_segments(self):
        boxes = self.world.other_boxes(exclude=self.car)
        if boxes is None:
            return None
        return np.concatenate([boxes, np.roll(boxes, -1, axis=1)], axis=2).reshape(-1, 4)

    # ------------------------------------------------------------------ episode

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        if self.config["direction"] == "random":  # drawn first; the fixed directions draw nothing
            self._use_layout("reverse" if rng.random() < 0.5 else "forward")
        world = self.world
        # A fresh car body each episode: no contact state carries over, so a seed replays exactly.
        for car in world.cars:
            world.space.remove(car.body, car.shape)
        world.cars.clear()
        world.clear_bodies()
        params = self.car_params
        if self.domain_randomization:
            params = params.scaled(**{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in self.domain_randomization.items()})
        self.car = world.add_car(params)
        track = self.track
        if self.spawn == "random":
            s0 = float(rng.uniform(0.0, track.length))
            i = int(track.index_at(s0))
            room = min(track.w_left[i], track.w_right[i]) - 0.5 * params.width
            d0 = float(rng.uniform(-1.0, 1.0)) * max(room, 0.0) * self.spawn_lateral
        else:
            s0, d0 = 0.0, 0.0
        lo, hi = self.rolling_start_mps
        speed = float(rng.uniform(lo, hi)) if hi > 0 else 0.0
        # options may pin the spawn: {"s": progress m, "d": lateral offset m, "speed": m/s}
        options = dict(options or {})
        unknown = sorted(set(options) - {"s", "d", "speed"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; known: 's', 'd', 'speed'")
        s0, d0, speed = (_reset_option(k, options.get(k, v)) for k, v in (("s", s0), ("d", d0), ("speed", speed)))
        i = int(track.index_at(s0))
        if not -track.w_right[i] < d0 < track.w_left[i]:
            raise ValueError(f"reset option d={d0} puts the car off the track: at s={s0} m, d must lie in "
                             f"({-track.w_right[i]:.3f}, {track.w_left[i]:.3f}) m")
        if abs(speed) > self.top_speed:
            raise ValueError(f"reset option speed={speed} m/s exceeds the {params.name} car's top speed "
                             f"{self.top_speed:g} m/s (the bound that keeps it from tunnelling through walls)")
        x, y, psi = track.pose_at(s0, d0)
        self.car.place(x, y, psi, speed)
        self._place_obstacles_and_bots(rng, s0)
        self._draw_real_car(rng)

        self.frenet_s, self.frenet_d, self.track_index = track.project(x, y)
        self._reference_index = -1
        self.laps = LapCounter(track.length, self.n_checkpoints, self.frenet_s)
        self.time, self.steps, self._lap_start_step = 0.0, 0, 0
        self._still_time = 0.0
        self._backward_steps = 0  # control steps in a row whose progress fell
        self._reversed = False
        self.contact = False
        self._tires_off = self._count_tires_off() if self.off_road_grip < 1.0 else 0
        self._out_of_bounds = False
        self.velocity = (self.car.vx, self.car.vy, self.car.yaw_rate)
        self.acceleration = (0.0, 0.0, 0.0)
        self.last_action = np.zeros(2, dtype=np.float32)
        self._visited = np.zeros(max(self.n_tiles, 1), dtype=bool)
        self._visited[self._tile(self.frenet_s)] = True
        self.scan_buffer = np.empty(self.lidar.angles.size)
        self._trail = [(x, y)]
        self._ended = None
        return self._sense(), self._info({})

    def _draw_real_car(self, rng) -> None:
        """This episode's lidar noise and actuation delay: the settings, or drawn from their ranges
        (after the spawn, so a range leaves the spawn of a seed unchanged)."""
        self.lidar_noise_std = episode_value(self.config["lidar_noise_std"], rng)
        self.action_delay = ActionDelay(delay_steps(episode_value(self.config["action_delay_s"], rng), self.dt))

    def _place_obstacles_and_bots(self, rng, s0: float) -> None:
        track = self.track
        length, width = self.obstacle_size_m
        if self.n_obstacles:
            # Spread over the lap beyond a clear zone after the spawn, each at a random side offset.
            gaps = np.sort(rng.uniform(0.15, 0.95, self.n_obstacles))
            for g in gaps:
                s = s0 + g * track.length
                i = int(track.index_at(s))
                room = min(track.w_left[i], track.w_right[i]) - 0.5 * width
                d = float(rng.uniform(-room, room))
                x, y, psi = track.pose_at(s, d)
                self.world.add_obstacle(x, y, psi, length, width)
        for k in range(self.n_bots):
            s = s0 + (k + 1) * track.length / (self.n_bots + 1)
            self.world.add_bot(self.car_params, s, 0.0, self.bot_speed_mps)

    def _tile(self, s: float) -> int:
        return int(s / self.track.length * self.n_tiles) % max(self.n_tiles, 1)

    def step(self, action):
        if self.car is None:
            raise RuntimeError("call reset() before step()")
        if self._ended is not None:
            raise RuntimeError(f"the episode has ended ({self._ended} at step {self.steps}); call reset() "
                               f"before stepping again")
        value = np.asarray(action)
        if value.shape != (2,) or value.dtype.kind not in "fiu":
            raise ValueError(f"action must be two real numbers [motor, steering], got {action!r} "
                             f"(shape {value.shape}, dtype {value.dtype})")
        motor, steer = (float(v) for v in value.tolist())
        if not (math.isfinite(motor) and math.isfinite(steer)):
            raise ValueError(f"action {[motor, steer]} contains NaN or infinite values")
        motor, steer = min(1.0, max(-1.0, motor)), min(1.0, max(-1.0, steer))
        car, world, track = self.car, self.world, self.track
        car.start_step()
        controls = [self.action_delay.push((motor, steer))]
        for _ in range(self.action_repeat):
            world.step(controls, self.physics_dt)
        self.time += self.dt
        self.steps += 1
        x, y = car.x, car.y
        self.frenet_s, self.frenet_d, self.track_index = track.project(x, y, self.track_index)
        prev_lap_fraction = self.laps.lap_fraction
        events = self.laps.update(self.frenet_s, self.time, self.dt)
        velocity = (car.vx, car.vy, car.yaw_rate)
        self.acceleration = tuple((a - b) / self.dt for a, b in zip(velocity, self.velocity))
        self.velocity = velocity
        speed = math.hypot(velocity[0], velocity[1])
        self._still_time = self._still_time + self.dt if speed < self.standstill_mps else 0.0
        self._backward_steps = self._backward_steps + 1 if events.progress_delta < 0.0 else 0
        self._reversed = self._backward_steps >= self.reverse_steps
        self.contact = car.contact
        self._tires_off = (self._count_tires_off() if self.boundary == "lines" or "off_track" in self.terminate_on
                           or self.off_road_grip < 1.0 else 0)
        self._out_of_bounds = self.playfield_m is not None and self._outside_playfield(x, y)
        new_tiles = 0
        if self.n_tiles:
            tile = self._tile(self.frenet_s)
            new_tiles = int(not self._visited[tile])
            self._visited[tile] = True
        lap_steps = self.steps - self._lap_start_step
        if events.lap_completed:
            self._lap_start_step = self.steps
        i = self.track_index
        reference_error = self.frenet_d
        if self.reference is not None:
            _, reference_error, self._reference_index = self.reference.project(x, y, self._reference_index)
        facts = StepFacts(
            dt=self.dt, steps=self.steps, speed=speed, progress_delta=events.progress_delta,
            lap_fraction=1.0 if events.lap_completed else self.laps.lap_fraction,
            previous_lap_fraction=prev_lap_fraction, checkpoints_passed=events.checkpoints_passed,
            lap_completed=events.lap_completed, lap_time=events.lap_time, lap_steps=lap_steps,
            lateral_offset=self.frenet_d, track_width=track.w_left[i] + track.w_right[i], reference_error=reference_error,
            tires_off=self._tires_off, contact=self.contact,
            standing_still=self._still_time > self.standstill_s, new_tiles=new_tiles,
            n_tiles=self.n_tiles, obstacle_distance=self._obstacle_distance(x, y), out_of_bounds=self._out_of_bounds)
        reward, terms = self.reward_fn(facts)
        self.last_action = np.array((motor, steer), dtype=np.float32)
        if self.render_mode is not None:
            self._trail.append((x, y))
        happened = {"crash": facts.contact, "off_track": self._tires_off > self.max_tires_off,
                    "laps": self.laps.laps >= self.n_laps, "standstill": facts.standing_still,
                    "out_of_bounds": self._out_of_bounds, "reversed": self._reversed}
        terminated = any(happened[k] for k in self.terminate_on)
        truncated = not terminated and self.time >= self.max_time_s - 1e-9
        if terminated or truncated:
            self._ended = "terminated" if terminated else "truncated"
        return self._sense(), float(reward), terminated, truncated, self._info(terms)

    def _count_tires_off(self) -> int:
        """Tires outside the lines; with ``off_road_grip < 1`` each axle's grip for the next step is
        set from its own tires, as CarRacing sets each wheel's friction from the tiles under it."""
        car = self.car
        if self.off_road_grip == 1.0:
            return self.track.count_outside(car.x, car.y, car.yaw, car.wheels, self.track_index)
        front, rear = (self.track.count_outside(car.x, car.y, car.yaw, wheels, self.track_index)
                       for wheels in (car.wheels[:2], car.wheels[2:]))
        loss = 0.5 * (1.0 - self.off_road_grip)
        car.grip = (1.0 - loss * front, 1.0 - loss * rear)
        return front + rear

    def _outside_playfield(self, x: float, y: float) -> bool:
        cx, cy = self._playfield_centre
        return max(abs(x - cx), abs(y - cy)) > self.playfield_m

    def _obstacle_distance(self, x: float, y: float) -> float:
        if not (self.world.obstacles or self.world.bots):
            return math.inf
        centres = [c.mean(axis=0) for _, c in self.world.obstacles] + [(b.x, b.y) for b in self.world.bots]
        return min(math.hypot(cx - x, cy - y) for cx, cy in centres)

    def _info(self, terms: dict) -> dict:
        car = self.car
        laps = self.laps
        return {
            "progress": laps.progress / self.track.length,
            "lap_count": laps.laps,
            "lap_times": list(laps.lap_times),
            "checkpoint": laps.checkpoint_index,
            "contact": self.contact,
            "off_track": self._tires_off > self.max_tires_off,
            "tires_off": self._tires_off,
            "out_of_bounds": self._out_of_bounds,
            "reversed": self._reversed,
            "speed": math.hypot(self.velocity[0], self.velocity[1]),
            "velocity": self.velocity,
            "pose": (car.x, car.y, car.yaw),
            "steering": car.steering,
            "s": self.frenet_s,
            "d": self.frenet_d,
            "time": self.time,
            "direction": self.direction,
            "reward_terms": terms,
        }

    # ------------------------------------------------------------------ rendering

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._raster is None:
            self._raster = TrackRaster(self.track.left, self.track.right, max(self.track.length / 2000.0, 0.02))
        boxes = self.world.other_boxes(exclude=self.car)
        boxes = np.zeros((0, 4, 2)) if boxes is None else boxes
        ego = self.car.corners()[None]
        colors = [(40, 40, 40)] * len(boxes) + [(220, 30, 30)]
        return render_frame(self._raster, np.concatenate([boxes, ego]), colors, trail=np.asarray(self._trail))

    def close(self):
        self.car = None


class _Layout(NamedTuple):
    """The world on one track in one direction (`RaceEnv._build_layout`)."""
    track: Track
    world: World
    lidar_index: SegmentIndex
    raster: TrackRaster | None
    camera: EgoCamera | None


def _reset_option(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"reset option {name}={value!r} must be a finite real number (m for s and d, m/s for speed)")
    return float(value)


# ---------------------------------------------------------------------- the arguments' bounds

def playfield_centre(track: Track, playfield_m: float | None) -> tuple[float, float]:
    """The centre of the track's bounding box, or ValueError if the square of half side
    `playfield_m` around it does not hold the whole road (None: no playfield, any centre)."""
    low = np.minimum(track.left.min(axis=0), track.right.min(axis=0))
    high = np.maximum(track.left.max(axis=0), track.right.max(axis=0))
    centre = 0.5 * (low + high)
    if playfield_m is not None and float(np.max(high - centre)) >= playfield_m:
        raise ValueError(f"RaceEnv argument playfield_m={playfield_m!r} is not allowed on track {track.name!r}: "
                         f"the road reaches {float(np.max(high - centre)):.2f} m from the centre of its bounding box, "
                         f"so the playfield's half side must be larger")
    return float(centre[0]), float(centre[1])


def car_params(c: dict) -> VehicleParams:
    """The car of the validated arguments `c`: its preset, speed-limited, its friction scaled, and
    without reverse (``v_reverse`` 0) unless `c` allows it."""
    params = vehicle_preset(c["car"]).speed_limited(c["speed_limit_mps"]).scaled(mu=c["friction_scale"])
    return params if c["reverse"] else replace(params, v_reverse=0.0)


def top_speed(params: VehicleParams, domain_randomization: dict | None = None) -> float:
    """m/s: the fastest the car can be driven, forwards or backwards, at the highest randomised factors."""
    worst = _worst_case(params, domain_randomization)
    return max(worst.v_max, worst.v_reverse)


def max_physics_dt(params: VehicleParams, domain_randomization: dict | None = None) -> float:
    """s: the largest physics step with ``(v_top + (max_accel + mu g) dt) dt <= MAX_STEP_TRAVEL_M``
    (see `RaceEnv`, "No tunnelling"), solved for dt, and at most `MAX_PHYSICS_DT_S`."""
    worst = _worst_case(params, domain_randomization)
    v, k = top_speed(params, domain_randomization), worst.max_accel + worst.mu * G
    return min(MAX_PHYSICS_DT_S, (-v + math.sqrt(v * v + 4.0 * k * MAX_STEP_TRAVEL_M)) / (2.0 * k))


def _worst_case(params: VehicleParams, domain_randomization: dict | None) -> VehicleParams:
    return params.scaled(**{k: high for k, (_, high) in (domain_randomization or {}).items()})


def _track(value):
    if not isinstance(value, (str, os.PathLike, Track)):
        raise TypeError
    return value


def _car(value):
    if not isinstance(value, (str, VehicleParams)):
        raise TypeError
    vehicle_preset(value)  # an unknown preset raises, listing the known ones
    return value


def _reward(value):
    if not isinstance(value, (str, dict)):
        raise TypeError
    return value


def _line(value):
    xy = np.asarray(value)
    if xy.dtype.kind not in "fiu" or xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 3 or not np.all(np.isfinite(xy)):
        raise ValueError
    return xy.astype(np.float64)


_CAR_FACTORS = tuple(f.name for f in fields(VehicleParams) if f.type in ("float", float))

# Every RaceEnv argument's allowed values. Cross-argument bounds (physics_dt, speeds against the
# car's top speed; walls need a run-off; the flat camera) are in `validate_env_kwargs`.
ARGUMENTS: dict[str, Rule] = {
    "track": Rule("a track name, a path to a CSV file or a Track", _track),
    "car": Rule("a car preset name or a VehicleParams", _car),
    "speed_limit_mps": optional(real(0.0, low_open=True)),
    "friction_scale": real(0.0, 10.0, low_open=True),
    "reverse": flag(),
    "direction": choice(*DIRECTIONS),
    "sensors": names(SENSORS, "sensors", allow_empty=False),
    "obs_format": choice("dict", "flat"),
    "lidar_rays": integer(1, 100_000),
    "lidar_fov_deg": real(0.0, 360.0, low_open=True),
    "lidar_range": pair(real(0.0), "(min, max) with min < max"),
    "lidar_normalize": flag(),
    "lidar_pool": integer(1, 100_000),
    "lidar_noise_std": value_or_range(real(0.0)),
    "lidar_sees": choice("walls", "lines"),
    "camera_size": pair(integer(1, 4096), "(height, width)"),
    "camera_view_m": real(0.0, low_open=True),
    "camera_car_row": real(0.0, 1.0),
    "preview_points": integer(1, 10_000),
    "preview_spacing_m": real(0.0, low_open=True),
    "reward": Rule("a reward preset name or a dict {term: weight}", _reward),
    "reward_params": mapping(),
    "physics_dt": real(0.0, low_open=True),
    "action_repeat": integer(1, 10_000),
    "action_delay_s": value_or_range(real(0.0, 1.0)),
    "boundary": choice("walls", "lines"),
    "runoff_m": optional(real(0.0)),
    "off_road_grip": real(0.0, 1.0, low_open=True),
    "playfield_m": optional(real(0.0, 1e6, low_open=True)),
    "spawn": choice(*SPAWNS),
    "spawn_lateral": real(0.0, 1.0),
    "rolling_start_mps": pair(real(0.0), "(low, high) with low <= high", ordered=True),
    "terminate_on": names(TERMINATIONS, "terminations", allow_empty=True),
    "n_laps": integer(1),
    "reverse_steps": integer(1),
    "max_time_s": real(0.0, low_open=True),
    "standstill_s": real(0.0),
    "standstill_mps": real(0.0),
    "max_tires_off": integer(0, 3),
    "n_checkpoints": integer(1, 100_000),
    "n_tiles": integer(0, 1_000_000),
    "obstacles": integer(0, 1000),
    "obstacle_size_m": pair(real(0.0, low_open=True), "(length, width)"),
    "bots": integer(0, 100),
    "bot_speed_mps": real(0.0),
    "domain_randomization": mapping(),
    "reference_line": optional(Rule("an (n >= 3, 2) array of finite points", _line)),
    "render_mode": optional(choice(*RENDER_MODES)),
}


def documented_arguments() -> dict[str, dict]:
    """`RaceEnv`'s docstring Arguments table, {name: {type, unit, default, meaning}}: with `ARGUMENTS`
    (what each allows) what `racelab env-args` prints."""
    doc = RaceEnv.__doc__
    table = doc[doc.index("## Arguments"):doc.index("**No tunnelling.**")]
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in table.splitlines()
            if line.strip().startswith("|")]
    return {row[0]: dict(zip(("type", "unit", "default", "meaning"), row[1:])) for row in rows[2:]}


def validate_env_kwargs(kwargs: dict) -> dict:
    """Check `RaceEnv` keyword arguments against their bounds; return all of them (defaults
    filled in) in their normal form, or raise ValueError naming the argument, the value and
    what is allowed. `RaceEnv` calls it; so may any code that stores or loads env arguments."""
    defaults = {k: p.default for k, p in inspect.signature(RaceEnv.__init__).parameters.items() if k != "self"}
    config = convert_arguments("RaceEnv", ARGUMENTS, defaults, kwargs)
    _check_together(config)
    return config


MAX_RANDOMIZATION_FACTOR = 100.0  # a car parameter scaled beyond 100x is no car (and 1e300 overflows the bounds)
MAX_EPISODE_PHYSICS_STEPS = 1_000_000  # max_time_s / physics_dt: an episode that ends (120 s at 0.01 s: 12,000)


def _check_together(c: dict) -> None:
    def fail(name, message):
        raise ValueError(f"RaceEnv argument {name}={c[name]!r} is not allowed: {message}")

    if c["max_time_s"] / c["physics_dt"] > MAX_EPISODE_PHYSICS_STEPS:
        fail("max_time_s", f"with physics_dt={c['physics_dt']:g} s an episode would run "
             f"{c['max_time_s'] / c['physics_dt']:.3g} physics steps, more than {MAX_EPISODE_PHYSICS_STEPS:,}: "
             "give a shorter max_time_s or a longer physics_dt")

    low, high = c["lidar_range"]
    if not low < high:
        fail("lidar_range", "the min range must be below the max range, e.g. (0.06, 10.0)")
    if c["lidar_rays"] % c["lidar_pool"]:
        fail("lidar_pool", f"it must divide lidar_rays={c['lidar_rays']} (e.g. 10 pools 1080 beams into 108)")
    if ("out_of_bounds" in c["terminate_on"]) != (c["playfield_m"] is not None):
        fail("playfield_m", "terminate_on 'out_of_bounds' and playfield_m go together: give both (the playfield's "
             "half side in m) or neither")
    if c["boundary"] == "walls" and c["runoff_m"] is None:
        fail("runoff_m", "boundary='walls' needs walls: give runoff_m >= 0 (0 puts them on the boundary lines)")
    if c["obs_format"] == "flat" and "camera" in c["sensors"] and len(c["sensors"]) > 1:
        fail("sensors", "obs_format='flat' cannot join the camera image with other sensors; use obs_format='dict'")
    for key, factors in c["domain_randomization"].items():
        try:
            low, high = (real(0.0, MAX_RANDOMIZATION_FACTOR, low_open=True).convert(f) for f in factors)
        except (TypeError, ValueError):
            low = high = math.nan
        if key not in _CAR_FACTORS or not low <= high:
            fail("domain_randomization", f"entry {key!r}: {factors!r} must map a car parameter "
                 f"({', '.join(_CAR_FACTORS)}) to (low, high) factors with 0 < low <= high <= "
                 f"{MAX_RANDOMIZATION_FACTOR:g}")
    c["domain_randomization"] = {k: tuple(float(f) for f in v) for k, v in c["domain_randomization"].items()}
    Reward(c["reward"], {"max_tires_off": c["max_tires_off"], **c["reward_params"]})  # raises naming a bad term
    car = car_params(c)
    v_top = top_speed(car, c["domain_randomization"])
    dt_max = max_physics_dt(car, c["domain_randomization"])
    if c["physics_dt"] > dt_max:
        fail("physics_dt", f"at most {dt_max:.4g} s for the {car.name} car (top speed {v_top:g} m/s): a longer "
             f"step could carry the car through a {WALL_THICKNESS_M} m wall; use a smaller physics_dt and a "
             f"larger action_repeat for a slower control rate")
    for name in ("rolling_start_mps", "bot_speed_mps"):
        if max(np.atleast_1d(c[name])) > v_top:
            fail(name, f"at most the {car.name} car's top speed {v_top:g} m/s (the wall bound assumes it)")
