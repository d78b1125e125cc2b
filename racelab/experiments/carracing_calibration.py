"""TileRace-v1 beside Gymnasium's CarRacing-v3: the same measurements and the same driver on both.

`racelab calibrate` (Box2D and pygame, in requirements.txt). Two parts:

1. **Facts**, each in CarRacing's units and in car lengths (CarRacing's car is 5.0 units long,
   TileRace-v1's 0.535 m, so a length L is L / 5.0 or L / 0.535 car lengths): the road's width, the
   lap's length over track seeds, the speed after 1 s and 5 s at full gas and at the discrete
   "gas" (0.2) from standstill, the top speed, and the deceleration at brake 0.8 from 50 units/s
   (5.35 m/s). CarRacing's straight-line runs hold the car on road friction (a road tile under
   every wheel), so the track's turns do not cut them short; TileRace-v1's run on the road of a
   long straight track.
2. **The driver**: pure pursuit on the centerline with racelab's friction-limited speed profile
   (`TileDriver`), in metres on both envs (CarRacing's track, pose and speed scaled by
   `CARRACING_M_PER_UNIT`), with continuous actions, or with the five discrete ones
   (`racelab.control.discrete_action`). Each env's own score, frames and tiles, per track seed. With
   the discrete actions, also TileRace-v1's with full gas (``action_table="full_gas"``, the same five
   with gas 1.0): how much of the 900 bar the five actions leave to an expert.

The calibration test (tests/test_carracing_calibration.py) asks that the continuous driver's mean
scores be within 3 % of each other and both at least 900.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from racelab.control import PurePursuit, SpeedLimits, centerline, discrete_action, to_action
from racelab.envs.carracing import box2d_available, INSTALL
from racelab.sim.track import Track
from racelab.sim.vehicle import CARRACING, CARRACING_M_PER_UNIT

V1_ID = "racelab/TileRace-v1"
CARRACING_CAR_LENGTH = 5.0  # units: its hull runs from -120 to +130 in steps of 0.02
CARRACING_REAR_AXLE = 1.64  # units behind the hull's origin (the rear wheels at y = -82 x 0.02)
FPS = 50
SECONDS = (1.0, 5.0)
BRAKE_MAX = 0.8  # CarRacing locks the wheels at brake 0.9 or more (omega = 0): the car skids and spins


@dataclass(frozen=True)
class TileDriver:
    """Pure pursuit on a track's centerline at racelab's speed profile for `limits` (m, m/s)."""

    limits: SpeedLimits = SpeedLimits(v_max=CARRACING.v_max, a_lat_max=23.0, a_long_max=4.5, a_brake_max=18.0)
    lookahead_min: float = 0.6
    lookahead_gain: float = 0.15
    speed_gain: float = 1.0  # the motor command per m/s below (or above) the target speed

    def on(self, track: Track) -> PurePursuit:
        line = centerline(track, self.limits)
        return PurePursuit(line.xy, line.vx, wheelbase=CARRACING.wheelbase, max_steer=CARRACING.max_steer,
                           lookahead_min=self.lookahead_min, lookahead_gain=self.lookahead_gain)


def need_box2d() -> None:
    if not box2d_available():
        raise ValueError(f"racelab calibrate drives Gymnasium's CarRacing-v3, which needs Box2D and pygame: {INSTALL}")


# ---------------------------------------------------------------------------------------- CarRacing-v3

class _RoadTile:
    """Road friction under a wheel wherever it is (CarRacing reads ``road_friction`` of its tiles)."""
    road_friction = 1.0


def _carracing(seed: int, continuous: bool):
    env = gym.make("CarRacing-v3", continuous=continuous)
    env.reset(seed=seed)
    return env, env.unwrapped


def _carracing_speed(u) -> float:
    return math.hypot(*u.car.hull.linearVelocity)


def carracing_track(u) -> Track:
    """CarRacing's own track (``env.unwrapped.track``) as a racelab Track, in metres."""
    xy = np.array([(t[2], t[3]) for t in u.track]) * CARRACING_M_PER_UNIT
    half = np.full(len(xy), 40 / 6.0 * CARRACING_M_PER_UNIT)
    return Track(xy, half, half, name="carracing-v3")


def carracing_facts(seeds: range) -> dict:
    """CarRacing-v3's facts (see the module docstring), in its units."""
    need_box2d()
    from gymnasium.envs.box2d import car_racing

    laps = []
    for seed in seeds:
        _, u = _carracing(seed, True)
        xy = np.array([(t[2], t[3]) for t in u.track])
        laps.append(float(np.sum(np.hypot(*(np.roll(xy, -1, axis=0) - xy).T))))
    facts = {"road width": 2 * car_racing.TRACK_WIDTH, "lap length": (float(np.mean(laps)), float(np.std(laps)))}
    for gas in (1.0, 0.2):
        env, u = _carracing(0, True)
        for wheel in u.car.wheels:
            wheel.tiles.add(_RoadTile())
        speeds = []
        for _ in range(int(max(SECONDS) * FPS)):
            env.step(np.array([0.0, gas, 0.0]))
            speeds.append(_carracing_speed(u))
        for t in SECONDS:
            facts[f"speed after {t:g} s at gas {gas:g}"] = speeds[int(t * FPS) - 1]
        if gas == 1.0:
            facts["top speed"] = max(speeds)
    env, u = _carracing(0, True)
    for wheel in u.car.wheels:
        wheel.tiles.add(_RoadTile())
    while _carracing_speed(u) < 50.0:
        env.step(np.array([0.0, 1.0, 0.0]))
    v0 = _carracing_speed(u)
    for _ in range(10):
        env.step(np.array([0.0, 0.0, 0.8]))
    facts["deceleration at brake 0.8"] = (v0 - _carracing_speed(u)) * FPS / 10
    return facts


def drive_carracing(seed: int, driver: TileDriver, discrete: bool) -> dict:
    """One CarRacing-v3 episode of `driver` on track `seed`: score, frames, tiles visited of all."""
    need_box2d()
    env, u = _carracing(seed, not discrete)
    pursuit = driver.on(carracing_track(u))
    score, frames = 0.0, 0
    while True:
        hull = u.car.hull
        yaw = hull.angle + math.pi / 2  # the car's nose is the hull's local +y
        x, y = np.array(hull.position) * CARRACING_M_PER_UNIT
        back = CARRACING_REAR_AXLE * CARRACING_M_PER_UNIT
        speed = _carracing_speed(u) * CARRACING_M_PER_UNIT
        target, steering = pursuit.action(x - back * math.cos(yaw), y - back * math.sin(yaw), yaw, speed)
        # CarRacing's wheel joint angle is positive to the left (counter-clockwise), as racelab's steering.
        wheel = u.car.wheels[0].joint.angle
        if discrete:
            action = discrete_action(target, steering, wheel, speed, CARRACING.max_steer_rate / FPS)
            # its discrete "left" (1) turns the car clockwise in the world frame, which is racelab's right
            action = {1: 2, 2: 1}.get(action, action)
        else:
            motor, steer = to_action(target, steering, speed, CARRACING.max_steer, driver.speed_gain)
            action = np.array([-steer * CARRACING.max_steer, max(motor, 0.0), min(max(-motor, 0.0), BRAKE_MAX)])
        _, reward, terminated, truncated, _ = env.step(action)
        score, frames = score + float(reward), frames + 1
        if terminated or truncated:
            return {"score": score, "frames": frames, "tiles": (u.tile_visited_count, len(u.track))}


# ---------------------------------------------------------------------------------------- TileRace-v1

def tilerace_facts(seeds: range) -> dict:
    """TileRace-v1's facts (see the module docstring), in metres."""
    laps, widths = [], []
    for seed in seeds:
        env = gym.make(V1_ID, frame_stack=1)
        env.reset(seed=seed)
        track = env.unwrapped.track
        laps.append(track.length)
        widths.append(float(np.mean(track.w_left + track.w_right)))
    facts = {"road width": float(np.mean(widths)), "lap length": (float(np.mean(laps)), float(np.std(laps)))}
    # a long stadium, without the playfield that could not hold it
    straight = dict(frame_stack=1, track=_straight_track(200.0, facts["road width"]), playfield_m=None,
                    terminate_on=("laps",))
    for gas in (1.0, 0.2):
        env = gym.make(V1_ID, **straight)
        env.reset(seed=0)
        speeds = [env.step(np.array([gas, 0.0]))[4]["speed"] for _ in range(int(max(SECONDS) * FPS))]
        for t in SECONDS:
            facts[f"speed after {t:g} s at gas {gas:g}"] = speeds[int(t * FPS) - 1]
        if gas == 1.0:
            facts["top speed"] = max(speeds)
    env = gym.make(V1_ID, **straight)
    env.reset(seed=0, options={"speed": 50.0 * CARRACING_M_PER_UNIT})
    speeds = [env.step(np.array([-0.8, 0.0]))[4]["speed"] for _ in range(10)]
    facts["deceleration at brake 0.8"] = (50.0 * CARRACING_M_PER_UNIT - speeds[-1]) * FPS / 10
    return facts


def _straight_track(length_m: float, width_m: float) -> Track:
    """A stadium: two straights of ~0.45 `length_m` joined by half circles, for straight-line runs."""
    radius = 0.05 * length_m / math.pi * 2
    straight = 0.5 * (length_m - 2 * math.pi * radius)
    s = np.linspace(0.0, length_m, int(length_m / 0.25), endpoint=False)
    points = []
    for v in s:
        if v < straight:
            points.append((v, 0.0))
        elif v < straight + math.pi * radius:
            a = (v - straight) / radius
            points.append((straight + radius * math.sin(a), radius - radius * math.cos(a)))
        elif v < 2 * straight + math.pi * radius:
            points.append((straight - (v - straight - math.pi * radius), 2 * radius))
        else:
            a = (v - 2 * straight - math.pi * radius) / radius
            points.append((-radius * math.sin(a), radius + radius * math.cos(a)))
    half = np.full(len(points), 0.5 * width_m)
    return Track(np.array(points), half, half, name="stadium")


def drive_tilerace(seed: int, driver: TileDriver, discrete: bool, action_table: str = "carracing_v3") -> dict:
    """One TileRace-v1 episode of `driver` on track seed `seed` (``reset(seed=seed)``); discrete: the
    five actions of `action_table` (`racelab.envs.wrappers.ACTION_TABLES`)."""
    from racelab.envs.wrappers import ACTION_TABLES

    env = gym.make(V1_ID, frame_stack=1)
    _, info = env.reset(seed=seed)
    race = env.unwrapped
    pursuit = driver.on(race.track)
    back = CARRACING.lr
    score, frames = 0.0, 0
    while True:
        x, y, yaw = info["pose"]
        speed = info["speed"]
        target, steering = pursuit.action(x - back * math.cos(yaw), y - back * math.sin(yaw), yaw, speed)
        if discrete:
            action = np.array(ACTION_TABLES[action_table][discrete_action(target, steering, info["steering"], speed,
                                                                          CARRACING.max_steer_rate / FPS)])
        else:
            action = to_action(target, steering, speed, CARRACING.max_steer, driver.speed_gain)
        _, reward, terminated, truncated, info = env.step(action)
        score, frames = score + float(reward), frames + 1
        if terminated or truncated:
            visited = int(race._visited.sum())
            return {"score": score, "frames": frames, "tiles": (visited, race.n_tiles)}


# ---------------------------------------------------------------------------------------- the report

def calibration_report(seeds: range, discrete: bool = False, driver: TileDriver = TileDriver()) -> dict:
    """Both envs' facts (CarRacing's in its units and in metres) and `driver`'s episodes on track
    seeds `seeds` of each (continuous actions, and the five discrete ones if `discrete`), with
    each mode's mean scores and their ratio (TileRace-v1 / CarRacing-v3)."""
    carracing, tilerace = carracing_facts(seeds), tilerace_facts(seeds)
    facts = {name: {"carracing_units": value, "carracing_m": _in_metres(value), "tilerace_m": tilerace[name]}
             for name, value in carracing.items()}
    report = {"facts": facts, "m_per_unit": CARRACING_M_PER_UNIT, "seeds": [seeds.start, seeds.stop],
              "driver": {**dataclasses.asdict(driver.limits), "lookahead_min": driver.lookahead_min,
                         "lookahead_gain": driver.lookahead_gain, "speed_gain": driver.speed_gain}}
    for mode in ("continuous", "discrete") if discrete else ("continuous",):
        episodes = {"carracing": [drive_carracing(s, driver, mode == "discrete") for s in seeds],
                    "tilerace": [drive_tilerace(s, driver, mode == "discrete") for s in seeds]}
        means = {env: float(np.mean([e["score"] for e in runs])) for env, runs in episodes.items()}
        report[mode] = {"episodes": episodes, "mean_score": means, "ratio": means["tilerace"] / means["carracing"]}
    if discrete:
        episodes = [drive_tilerace(s, driver, True, "full_gas") for s in seeds]
        report["discrete_full_gas"] = {"episodes": {"tilerace": episodes},
                                       "mean_score": {"tilerace": float(np.mean([e["score"] for e in episodes]))}}
    return report


def _in_metres(value):
    return tuple(v * CARRACING_M_PER_UNIT for v in value) if isinstance(value, tuple) else value * CARRACING_M_PER_UNIT


def report_lines(report: dict) -> list[str]:
    """The report as a few lines of text."""
    lines = [f"{'fact':<32}{'CarRacing-v3 (units)':>22}{'(m)':>16}{'TileRace-v1 (m)':>18}"]
    for name, f in report["facts"].items():
        def show(v):
            return f"{v[0]:.2f} +- {v[1]:.2f}" if isinstance(v, (tuple, list)) else f"{v:.2f}"
        lines.append(f"{name:<32}{show(f['carracing_units']):>22}{show(f['carracing_m']):>16}{show(f['tilerace_m']):>18}")
    for mode in ("continuous", "discrete"):
        if mode in report:
            m = report[mode]
            lines.append(f"driver, {mode} actions, track seeds {report['seeds'][0]}-{report['seeds'][1] - 1}: mean score "
                         f"CarRacing-v3 {m['mean_score']['carracing']:.1f}, TileRace-v1 {m['mean_score']['tilerace']:.1f} "
                         f"(ratio {m['ratio']:.3f})")
    if "discrete_full_gas" in report:
        episodes = report["discrete_full_gas"]["episodes"]["tilerace"]
        lines.append(f"driver, discrete actions with full gas (action_table 'full_gas'), TileRace-v1: mean score "
                     f"{report['discrete_full_gas']['mean_score']['tilerace']:.1f}, "
                     f"{sum(e['score'] >= 900 for e in episodes)} of {len(episodes)} tracks at 900 or more")
    return lines
