"""`RaceEnv`: the Gymnasium environment that every racelab setup is built from.

Action: ``[motor, steering]`` in [-1, 1]^2 (float32). ``motor > 0`` accelerates, ``motor < 0``
brakes and, once stopped, reverses (a target speed ``motor * v_max`` for the deepracer car);
``steering`` is the commanded wheel angle as a share of the car's maximum, positive to the left.
Actions outside the box are clipped to it; NaN or infinite actions raise ``ValueError``.

Observation: the sensors named in ``sensors`` (see `SENSORS`), as a ``Dict`` space, or with
``obs_format="flat"`` one float32 vector in the order given (a single sensor keeps its own
shape, e.g. the camera image).

Reset: ``reset(seed=..., options={"s": m, "d": m, "speed": m/s})`` may pin the spawn (any of
the three); otherwise ``spawn`` decides.

Episode: ``terminated`` when an event in ``terminate_on`` happens (``"crash"``: any contact;
``"off_track"``: more than ``max_tires_off`` tires off; ``"laps"``: ``n_laps`` laps done;
``"standstill"``: standing still for longer than ``standstill_s``); ``truncated`` after
``max_time_s`` of simulated time.

``info``: progress (laps since the spawn, fractional), lap_count, lap_times, checkpoint,
contact, off_track, tires_off, speed, pose (x, y, yaw), s, d, time, steering, reward_terms.
"""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from racelab.sim.camera import EgoCamera, TrackRaster, render_frame
from racelab.sim.laps import LapCounter
from racelab.sim.lidar import Lidar, SegmentIndex
from racelab.sim.path import ClosedPath, wrap_angle
from racelab.envs.rewards import Reward, StepFacts
from racelab.sim.track import load_track
from racelab.sim.vehicle import vehicle_preset
from racelab.sim.world import World

SENSORS = {
    "lidar": "ranges of the lidar beams (m, or a share of the range when lidar_normalize)",
    "velocity": "body-frame [vx, vy, yaw rate] (m/s, m/s, rad/s)",
    "acceleration": "body-frame [ax, ay, yaw acceleration] over the last step",
    "yaw_error": "heading minus the centerline tangent at the nearest point, in (-pi, pi]",
    "contact": "1 if the car touched a wall, an obstacle or another car during the last step",
    "curvature_preview": "centerline curvature (1/m) at preview_points points ahead, preview_spacing_m apart",
    "previous_action": "the last [motor, steering] action applied",
    "previous_steering": "the last steering command, in [-1, 1]",
    "camera": "top-down grayscale image around the car, uint8 (height, width)",
}
TERMINATIONS = ("crash", "off_track", "laps", "standstill")
SPAWNS = ("start", "random")


class RaceEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        track="default",
        car="f1tenth",
        direction: str = "forward",
        sensors=("lidar", "velocity"),
        obs_format: str = "dict",
        lidar_rays: int = 1080,
        lidar_fov_deg: float = 270.0,
        lidar_range: tuple[float, float] = (0.06, 10.0),
        lidar_normalize: bool = False,
        lidar_noise_std: float = 0.0,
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
        boundary: str = "walls",
        runoff_m: float | None = 0.0,
        spawn: str = "start",
        spawn_lateral: float = 0.5,
        rolling_start_mps: tuple[float, float] = (0.0, 0.0),
        terminate_on=("crash", "laps"),
        n_laps: int = 1,
        max_time_s: float = 120.0,
        standstill_s: float = 1.0,
        standstill_mps: float = 0.1,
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
        self.track = load_track(track)
        if direction not in ("forward", "reverse"):
            raise ValueError(f"direction must be 'forward' or 'reverse', got {direction!r}")
        if direction == "reverse":
            self.track = self.track.reversed()
        self.car_params = vehicle_preset(car)
        self.sensors = tuple(sensors)
        unknown = [s for s in self.sensors if s not in SENSORS]
        if unknown or not self.sensors:
            raise ValueError(f"unknown sensor(s) {unknown or 'none given'}; known sensors: {', '.join(SENSORS)}")
        _choose("obs_format", obs_format, ("dict", "flat"))
        _choose("boundary", boundary, ("walls", "lines"))
        _choose("spawn", spawn, SPAWNS)
        _choose("lidar_sees", lidar_sees, ("walls", "lines"))
        bad = [t for t in terminate_on if t not in TERMINATIONS]
        if bad:
            raise ValueError(f"unknown termination(s) {bad}; known: {', '.join(TERMINATIONS)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        for name, value in (("physics_dt", physics_dt), ("max_time_s", max_time_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        if int(action_repeat) < 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
        if boundary == "walls" and runoff_m is None:
            raise ValueError("boundary='walls' needs walls: give runoff_m (0 puts them on the boundary lines)")
        if not 0.0 <= spawn_lateral <= 1.0:
            raise ValueError(f"spawn_lateral must be in [0, 1] (the share of the free width used), got {spawn_lateral}")
        self.obs_format, self.boundary, self.spawn, self.spawn_lateral = obs_format, boundary, spawn, spawn_lateral
        self.physics_dt, self.action_repeat = float(physics_dt), int(action_repeat)
        self.dt = self.physics_dt * self.action_repeat
        self.rolling_start_mps = rolling_start_mps
        self.terminate_on = frozenset(terminate_on)
        self.n_laps, self.max_time_s = n_laps, max_time_s
        self.standstill_s, self.standstill_mps, self.max_tires_off = standstill_s, standstill_mps, max_tires_off
        self.n_checkpoints, self.n_tiles = n_checkpoints, n_tiles
        self.n_obstacles, self.obstacle_size_m = obstacles, obstacle_size_m
        self.n_bots, self.bot_speed_mps = bots, bot_speed_mps
        self.domain_randomization = dict(domain_randomization or {})
        for key, (low, high) in self.domain_randomization.items():
            if not hasattr(self.car_params, key) or not 0 < low <= high:
                raise ValueError(f"domain_randomization[{key!r}] = {(low, high)}: needs a car parameter and "
                                 f"0 < low <= high factors")
        self.reward_fn = Reward(reward, {"max_tires_off": max_tires_off, **(reward_params or {})})
        # The line the dense reward's e_y is measured from (paper 000's SAC-d): (n, 2) points, e.g. a
        # racing line from racelab.control; the centerline when None.
        self.reference = None if reference_line is None else ClosedPath(np.asarray(reference_line, dtype=np.float64))
        self.render_mode = render_mode

        self.world = World(self.track, runoff_m)
        line_segments = self.track.boundary_segments(0.0)
        seen = self.world.wall_segments if (lidar_sees == "walls" and runoff_m is not None) else line_segments
        self.lidar_index = SegmentIndex(seen)
        self.lidar = Lidar(lidar_rays, math.radians(lidar_fov_deg), *lidar_range)
        self.lidar_normalize, self.lidar_noise_std = lidar_normalize, lidar_noise_std
        self.preview_offsets = preview_spacing_m * np.arange(1, preview_points + 1)
        self._raster = None
        self.camera = None
        if "camera" in self.sensors:
            # Raster pixels as large as camera pixels, so the painted lines never fall between samples.
            self._raster = TrackRaster(self.track.left, self.track.right, camera_view_m / camera_size[1],
                                       tile_edges=n_tiles)
            self.camera = EgoCamera(self._raster, camera_size[1], camera_size[0], camera_view_m, camera_car_row,
                                    ego_length_m=self.car_params.length, ego_width_m=self.car_params.width)

        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._spaces = self._sensor_spaces(camera_size, lidar_range, preview_points)
        if obs_format == "dict":
            self.observation_space = spaces.Dict({k: self._spaces[k] for k in self.sensors})
        elif len(self.sensors) == 1:
            self.observation_space = self._spaces[self.sensors[0]]
        else:
            if "camera" in self.sensors:
                raise ValueError("obs_format='flat' cannot join the camera image with other sensors; use 'dict'")
            parts = [self._spaces[k] for k in self.sensors]
            self.observation_space = spaces.Box(np.concatenate([p.low for p in parts]),
                                                np.concatenate([p.high for p in parts]), dtype=np.float32)
            ends = np.cumsum([p.shape[0] for p in parts])
            self._flat_slices = [(k, slice(e - p.shape[0], e)) for k, p, e in zip(self.sensors, parts, ends)]
            self._flat_buffer = np.zeros(ends[-1], dtype=np.float32)
        self.car = None

    # ------------------------------------------------------------------ spaces and sensors

    def _sensor_spaces(self, camera_size, lidar_range, preview_points) -> dict:
        def box(n, low=-np.inf, high=np.inf):
            return spaces.Box(low, high, shape=(n,), dtype=np.float32)

        lidar_low, lidar_high = (lidar_range[0] / lidar_range[1], 1.0) if self.lidar_normalize else lidar_range
        return {
            "lidar": box(self.lidar.angles.size, lidar_low, lidar_high),
            "velocity": box(3),
            "acceleration": box(3),
            "yaw_error": box(1, -np.pi, np.pi),
            "contact": box(1, 0.0, 1.0),
            "curvature_preview": box(preview_points),
            "previous_action": box(2, -1.0, 1.0),
            "previous_steering": box(1, -1.0, 1.0),
            "camera": spaces.Box(0, 255, shape=tuple(camera_size), dtype=np.uint8),
        }

    def _sense(self):
        if self.obs_format == "dict":
            return {name: np.asarray(self._sensor_value(name), dtype=self._spaces[name].dtype) for name in self.sensors}
        if len(self.sensors) == 1:
            return np.asarray(self._sensor_value(self.sensors[0]), dtype=self.observation_space.dtype)
        buffer = self._flat_buffer  # filled in place: one small write per sensor, one copy out
        for name, part in self._flat_slices:
            buffer[part] = self._sensor_value(name)
        return buffer.copy()

    def _sensor_value(self, name: str):
        car = self.car
        if name == "lidar":
            scan = self.lidar.scan(car.x, car.y, car.yaw, self.lidar_index, self._dynamic_segments(), out=self._scan)
            if self.lidar_noise_std > 0:
                scan = np.clip(scan + self.np_random.normal(0.0, self.lidar_noise_std, scan.shape),
                               self.lidar.min_range, self.lidar.max_range)
            return scan / self.lidar.max_range if self.lidar_normalize else scan
        if name == "velocity":
            return self._velocity
        if name == "acceleration":
            return self._acceleration
        if name == "yaw_error":
            return (wrap_angle(car.yaw - self.track.heading[self._index]),)
        if name == "contact":
            return (float(self._contact),)
        if name == "curvature_preview":
            return self.track.interpolate(self.track.curvature, self._s + self.preview_offsets)
        if name == "previous_action":
            return self._last_action
        if name == "previous_steering":
            return self._last_action[1:]
        return self.camera.capture(car.x, car.y, car.yaw, self.world.other_boxes(exclude=car))

    def _dynamic_segments(self):
        boxes = self.world.other_boxes(exclude=self.car)
        if boxes is None:
            return None
        return np.concatenate([boxes, np.roll(boxes, -1, axis=1)], axis=2).reshape(-1, 4)

    # ------------------------------------------------------------------ episode

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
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
        s0, d0, speed = (float(options.get(k, v)) for k, v in (("s", s0), ("d", d0), ("speed", speed)))
        i = int(track.index_at(s0))
        if not (math.isfinite(s0) and -track.w_right[i] < d0 < track.w_left[i] and math.isfinite(speed)):
            raise ValueError(f"reset options put the car off the track: s={s0}, d={d0}, speed={speed}")
        x, y, psi = track.pose_at(s0, d0)
        self.car.place(x, y, psi, speed)
        self._place_obstacles_and_bots(rng, s0)

        self._s, self._d, self._index = track.project(x, y)
        self._reference_index = -1
        self.laps = LapCounter(track.length, self.n_checkpoints, self._s)
        self.time, self.steps, self._lap_start_step = 0.0, 0, 0
        self._still_time = 0.0
        self._contact = False
        self._tires_off = 0
        self._velocity = (self.car.vx, self.car.vy, self.car.yaw_rate)
        self._acceleration = (0.0, 0.0, 0.0)
        self._last_action = np.zeros(2, dtype=np.float32)
        self._visited = np.zeros(max(self.n_tiles, 1), dtype=bool)
        self._visited[self._tile(self._s)] = True
        self._scan = np.empty(self.lidar.angles.size)
        self._trail = [(x, y)]
        return self._sense(), self._info({})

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
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (2,):
            raise ValueError(f"action must have shape (2,) = [motor, steering], got shape {action.shape}: {action!r}")
        motor, steer = action.tolist()
        if not (math.isfinite(motor) and math.isfinite(steer)):
            raise ValueError(f"action {[motor, steer]} contains NaN or infinite values")
        motor, steer = min(1.0, max(-1.0, motor)), min(1.0, max(-1.0, steer))
        car, world, track = self.car, self.world, self.track
        car.start_step()
        controls = [(motor, steer)]
        for _ in range(self.action_repeat):
            world.step(controls, self.physics_dt)
        self.time += self.dt
        self.steps += 1
        x, y = car.x, car.y
        self._s, self._d, self._index = track.project(x, y, self._index)
        prev_lap_fraction = self.laps.lap_fraction
        events = self.laps.update(self._s, self.time, self.dt)
        velocity = (car.vx, car.vy, car.yaw_rate)
        self._acceleration = tuple((a - b) / self.dt for a, b in zip(velocity, self._velocity))
        self._velocity = velocity
        speed = math.hypot(velocity[0], velocity[1])
        self._still_time = self._still_time + self.dt if speed < self.standstill_mps else 0.0
        self._contact = car.contact
        self._tires_off = self._count_tires_off() if self.boundary == "lines" or "off_track" in self.terminate_on else 0
        new_tiles = 0
        if self.n_tiles:
            tile = self._tile(self._s)
            new_tiles = int(not self._visited[tile])
            self._visited[tile] = True
        lap_steps = self.steps - self._lap_start_step
        if events.lap_completed:
            self._lap_start_step = self.steps
        i = self._index
        reference_error = self._d
        if self.reference is not None:
            _, reference_error, self._reference_index = self.reference.project(x, y, self._reference_index)
        facts = StepFacts(
            dt=self.dt, steps=self.steps, speed=speed, progress_delta=events.progress_delta,
            lap_fraction=1.0 if events.lap_completed else self.laps.lap_fraction,
            previous_lap_fraction=prev_lap_fraction, checkpoints_passed=events.checkpoints_passed,
            lap_completed=events.lap_completed, lap_time=events.lap_time, lap_steps=lap_steps,
            lateral_offset=self._d, track_width=track.w_left[i] + track.w_right[i], reference_error=reference_error,
            tires_off=self._tires_off, contact=self._contact,
            standing_still=self._still_time > self.standstill_s, new_tiles=new_tiles,
            n_tiles=self.n_tiles, obstacle_distance=self._obstacle_distance(x, y))
        reward, terms = self.reward_fn(facts)
        self._last_action = np.array((motor, steer), dtype=np.float32)
        if self.render_mode is not None:
            self._trail.append((x, y))
        happened = {"crash": facts.contact, "off_track": self._tires_off > self.max_tires_off,
                    "laps": self.laps.laps >= self.n_laps, "standstill": facts.standing_still}
        terminated = any(happened[k] for k in self.terminate_on)
        truncated = not terminated and self.time >= self.max_time_s - 1e-9
        return self._sense(), float(reward), terminated, truncated, self._info(terms)

    def _count_tires_off(self) -> int:
        car = self.car
        return self.track.count_outside(car.x, car.y, car.yaw, car.wheels, self._index)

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
            "contact": self._contact,
            "off_track": self._tires_off > self.max_tires_off,
            "tires_off": self._tires_off,
            "speed": math.hypot(self._velocity[0], self._velocity[1]),
            "velocity": self._velocity,
            "pose": (car.x, car.y, car.yaw),
            "steering": car.steering,
            "s": self._s,
            "d": self._d,
            "time": self.time,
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


def _choose(name: str, value, allowed) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, allowed))}; got {value!r}")
