"""The physical world: a pymunk space with track walls, the cars, static obstacles and scripted bots.

Every physics step, each car's tire forces (racelab.sim.vehicle) are set on its rigid body and
pymunk integrates and resolves contacts. Walls are convex quads of thickness
`WALL_THICKNESS_M` behind the boundary line, so a car moving less than half of that per step
cannot tunnel through; `RaceEnv` bounds its physics step by the car's top speed to keep it so
(racelab.envs.env.max_physics_dt). Walls are thinner only where another section of road lies
right behind them.
"""
from __future__ import annotations

import math

import numpy as np
import pymunk
from scipy.spatial import cKDTree

from racelab.sim.path import ring_segments
from racelab.sim.track import Track
from racelab.sim.vehicle import VehicleParams, body_forces, steering_servo

WALL_THICKNESS_M = 0.5
MIN_WALL_THICKNESS_M = 0.05  # where another section of road is that close behind a wall
MIN_WALL_AREA_M2 = 1e-8  # a quad collapsed to a line is no wall
CAR, WALL, OBSTACLE, BOT = 1, 2, 3, 4


def _areas(polygons: np.ndarray) -> np.ndarray:
    """Areas of (n, k, 2) polygons (shoelace)."""
    x, y = polygons[..., 0], polygons[..., 1]
    return 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1))


def _on_road(track: Track, tree: cKDTree, points: np.ndarray) -> np.ndarray:
    """Which points lie on the road (between the boundary lines of their nearest centerline point)."""
    _, nearest = tree.query(points)
    d = np.einsum("ij,ij->i", points - track.xy[nearest], track.normal[nearest])
    return (d < track.w_left[nearest] - 1e-6) & (d > -track.w_right[nearest] + 1e-6)


def wall_shapes(track: Track, runoff_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(face, back) rings of the left and right walls: faces `runoff_m` beyond the track's edges
    (`Track.edge`, local folds already cut to corners), backs WALL_THICKNESS_M further out. Wall i
    is the quad face[i], face[i+1], back[i+1], back[i].

    Where two sections of the track run close together (or a tight turn folds the run-off over),
    a wall must not stand on any road: there its face comes back to the edge and it gets thin.
    Every wall is checked at its corners, edge midpoints and centre.
    """
    tree = cKDTree(track.xy)
    n = len(track.xy)
    nxt = np.roll(np.arange(n), -1)
    walls = []
    for side in (0, 1):
        outward = track.edge_outward(side)
        offset = np.full(n, float(runoff_m))
        thickness = np.full(n, WALL_THICKNESS_M)
        for _ in range(6):
            face = track.edge(side, offset)
            back = face + outward * thickness[:, None]
            bad = _wall_on_road(track, tree, face, back, nxt)
            if not bad.any():
                break
            for index in (np.flatnonzero(bad), nxt[bad]):
                if np.any(offset[index] > 0):
                    offset[index] = 0.0
                else:
                    thickness[index] = np.maximum(0.5 * thickness[index], MIN_WALL_THICKNESS_M)
        else:  # still on the road at the thinnest: next to a cut fold's sharp corner, leave no wall
            face = track.edge(side, offset)
            near_corner = np.any([np.roll(track.edge_cut(side), k) for k in range(-3, 4)], axis=0)
            drop = _wall_on_road(track, tree, face, face + outward * thickness[:, None], nxt) & near_corner
            thickness[drop] = thickness[nxt[drop]] = 0.0
            back = face + outward * thickness[:, None]
        walls.append((face, back))
    return walls


def _wall_on_road(track: Track, tree: cKDTree, face: np.ndarray, back: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """Which wall quads face[i], face[i+1], back[i+1], back[i] touch the road at a corner, edge midpoint or centre."""
    probes = (face, back, face[nxt], back[nxt], 0.5 * (face + face[nxt]), 0.5 * (back + back[nxt]),
              0.5 * (face + back), 0.25 * (face + back + face[nxt] + back[nxt]))
    return _on_road(track, tree, np.concatenate(probes)).reshape(len(probes), -1).any(axis=0)


def box_corners(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    """(4,2) corners of a box centred at (x, y), counter-clockwise from front-left."""
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = 0.5 * length, 0.5 * width
    local = ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
    return np.array([(x + c * a - s * b, y + s * a + c * b) for a, b in local])


class Car:
    """A car: a pymunk box body, its parameters and its steering servo state."""

    def __init__(self, space: pymunk.Space, params: VehicleParams):
        self.params = params
        self.body = pymunk.Body(params.mass, params.inertia)
        self.shape = pymunk.Poly.create_box(self.body, (params.length, params.width))
        self.shape.collision_type = CAR
        self.shape.friction = 0.3
        self.shape.elasticity = 0.0
        space.add(self.body, self.shape)
        self.steering = 0.0
        hw = 0.5 * params.width
        # Tire contact points in the body frame: front-left, front-right, rear-left, rear-right.
        self.wheels = np.array([(params.lf, hw), (params.lf, -hw), (-params.lr, hw), (-params.lr, -hw)])
        self.grip = (1.0, 1.0)  # (front, rear) share of the tires' grip: less off the road (`RaceEnv.off_road_grip`)
        self.touching = 0  # shapes in contact now
        self.contact = False  # touched anything since the last `start_step`

    def start_step(self) -> None:
        """Begin a control step: contact then means 'touching now, or touched during the step'."""
        self.contact = self.touching > 0

    def place(self, x: float, y: float, heading: float, speed: float = 0.0) -> None:
        self.body.position = (x, y)
        self.body.angle = heading
        self.body.velocity = (speed * math.cos(heading), speed * math.sin(heading))
        self.body.angular_velocity = 0.0
        self.steering = 0.0
        self.read_state()

    def read_state(self) -> None:
        """Copy the body's pose and body-frame velocity (vx, vy, yaw rate) out of pymunk, once per step."""
        body = self.body
        self.x, self.y = body.position
        self.yaw = body.angle
        vx_w, vy_w = body.velocity
        self.yaw_rate = body.angular_velocity
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        self.vx, self.vy = c * vx_w + s * vy_w, -s * vx_w + c * vy_w

    def apply_controls(self, motor: float, steer: float, dt: float) -> None:
        p = self.params
        self.steering = steering_servo(self.steering, steer, p, dt)
        fx, fy, mz = body_forces(self.vx, self.vy, self.yaw_rate, self.steering, motor, p, dt, self.grip)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        self.body.force = (c * fx - s * fy, s * fx + c * fy)
        self.body.torque = mz

    def corners(self) -> np.ndarray:
        return box_corners(self.x, self.y, self.yaw, self.params.length, self.params.width)




class Bot:
    """A scripted opponent: a kinematic box that drives along the centerline at a fixed offset and speed."""

    def __init__(self, space: pymunk.Space, track: Track, params: VehicleParams, s: float, d: float,
                 speed: float):
        self.track, self.params, self.s, self.d, self.speed = track, params, s, d, speed
        self.body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.shape = pymunk.Poly.create_box(self.body, (params.length, params.width))
        self.shape.collision_type = BOT
        space.add(self.body, self.shape)
        self.advance(0.0)

    def advance(self, dt: float) -> None:
        self.s = (self.s + self.speed * dt) % self.track.length
        self.x, self.y, self.yaw = self.track.pose_at(self.s, self.d)
        self.body.position = (self.x, self.y)
        self.body.angle = self.yaw
        self.body.velocity = (self.speed * math.cos(self.yaw), self.speed * math.sin(self.yaw))

    def corners(self) -> np.ndarray:
        return box_corners(self.x, self.y, self.yaw, self.params.length, self.params.width)


class World:
    """Walls, cars, obstacles and bots in one pymunk space, stepped at a fixed physics step."""

    def __init__(self, track: Track, runoff_m: float | None):
        """`runoff_m`: walls this far beyond the boundary lines (0 = on the lines); None = no walls."""
        self.track = track
        self.space = pymunk.Space()  # the default bounding-box tree index (exact; see issue notes)
        self.space.iterations = 10
        self.cars: list[Car] = []
        self.obstacles: list[tuple[pymunk.Shape, np.ndarray]] = []
        self.bots: list[Bot] = []
        self.wall_segments = np.zeros((0, 4))
        if runoff_m is not None:
            self._add_walls(runoff_m)
        # begin/separate fire once per touch (pre_solve would call back into Python every step).
        for other in (WALL, OBSTACLE, BOT, CAR):
            self.space.on_collision(CAR, other, begin=self._on_begin, separate=self._on_separate)

    def _add_walls(self, runoff_m: float) -> None:
        walls = wall_shapes(self.track, runoff_m)
        body = self.space.static_body
        shapes = []
        for face, back in walls:
            nxt = np.roll(np.arange(len(face)), -1)
            quads = np.stack([face, face[nxt], back[nxt], back], axis=1)
            # A quad collapsed to a line is no wall: behind a cut fold's corner, where face[i] = face[j].
            for quad in quads[_areas(quads) >= MIN_WALL_AREA_M2].tolist():
                shape = pymunk.Poly(body, quad)
                shape.collision_type = WALL
                shape.friction = 0.3
                shapes.append(shape)
        self.space.add(*shapes)
        segments = np.vstack([ring_segments(face) for face, _ in walls])
        self.wall_segments = segments[np.any(segments[:, :2] != segments[:, 2:], axis=1)]

    @staticmethod
    def _on_begin(arbiter: pymunk.Arbiter, space: pymunk.Space, data) -> None:
        for shape in arbiter.shapes:
            car = getattr(shape, "racelab_car", None)
            if car is not None:
                car.touching += 1
                car.contact = True

    @staticmethod
    def _on_separate(arbiter: pymunk.Arbiter, space: pymunk.Space, data) -> None:
        for shape in arbiter.shapes:
            car = getattr(shape, "racelab_car", None)
            if car is not None:
                car.touching -= 1

    def add_car(self, params: VehicleParams) -> Car:
        car = Car(self.space, params)
        car.shape.racelab_car = car
        self.cars.append(car)
        return car

    def add_obstacle(self, x: float, y: float, heading: float, length: float, width: float) -> None:
        corners = box_corners(x, y, heading, length, width)
        shape = pymunk.Poly(self.space.static_body, [tuple(c) for c in corners])
        shape.collision_type = OBSTACLE
        shape.friction = 0.3
        self.space.add(shape)
        self.obstacles.append((shape, corners))

    def add_bot(self, params: VehicleParams, s: float, d: float, speed: float) -> Bot:
        bot = Bot(self.space, self.track, params, s, d, speed)
        self.bots.append(bot)
        return bot

    def clear_bodies(self) -> None:
        """Remove obstacles and bots (the walls and cars stay)."""
        for shape, _ in self.obstacles:
            self.space.remove(shape)
        for bot in self.bots:
            self.space.remove(bot.body, bot.shape)
        self.obstacles, self.bots = [], []

    def other_boxes(self, exclude: Car | None = None) -> np.ndarray | None:
        """(K,4,2) corner polygons of every obstacle, bot and car except `exclude`; None if there are none."""
        if not (self.obstacles or self.bots or len(self.cars) > (exclude is not None)):
            return None
        boxes = [c for _, c in self.obstacles] + [b.corners() for b in self.bots]
        boxes += [car.corners() for car in self.cars if car is not exclude]
        return np.array(boxes).reshape(-1, 4, 2)

    def step(self, controls: list[tuple[float, float]], dt: float) -> None:
        """One physics step; `controls[i]` = (motor, steering) commands of car i. Sets each car's contact."""
        for car, (motor, steer) in zip(self.cars, controls):
            car.apply_controls(motor, steer, dt)
        for bot in self.bots:
            bot.advance(dt)
        self.space.step(dt)
        for car in self.cars:
            car.read_state()
