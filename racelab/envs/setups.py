"""The papers' setups as `RaceEnv` presets, registered as Gymnasium ids (see racelab/__init__.py).

Each `make_*` takes keyword overrides of the preset, so ``gymnasium.make("racelab/F1Tenth-v0",
track="austria")`` changes only the track. Every id is at version 0 (`RaceEnv`'s docstring has
the version history); its docstring says what it sets. ``racelab/F1TenthGenerated-v0``
(``F1Tenth-v0`` on a new generated track every episode) is in `racelab.envs.generated_tracks`.
"""
from __future__ import annotations

import numpy as np

from gymnasium.wrappers import FrameStackObservation

from racelab.envs.env import RaceEnv
from racelab.envs.rules import choice, convert, flag, integer
from racelab.sim.track import load_track
from racelab.envs.wrappers import (ACTION_TABLES, CARRACING_ACTIONS, DEEPRACER_ACTIONS, DiscreteActions, FrameSkip,
                                   NegativeRewardStop)
from racelab.sim.vehicle import CARRACING_M_PER_UNIT

# Paper 001: F1TENTH car, 1080-beam 270 deg lidar over 0.06-10 m as the only observation,
# [motor, steering] actions, 0.01 s physics step, walls (contact ends the episode).
F1TENTH = dict(track="columbia", car="f1tenth", sensors=("lidar",), obs_format="flat", lidar_rays=1080,
               lidar_fov_deg=270.0, lidar_range=(0.06, 10.0), reward="progress", physics_dt=0.01, action_repeat=1,
               boundary="walls", runoff_m=0.0, terminate_on=("crash", "laps"), max_time_s=60.0)

# Paper 001's real car (its 7.6; `racelab.envs.real_car`), the sim-to-real proxy's settings over F1TENTH:
# - speed_limit_mps 3: the real car's top speed (7.6: 1-3 m/s; the 1 m/s floor, below which its motor
#   could not move the car, is not modelled);
# - friction_scale 0.6: 7.6.1 finds the simulator's traction set too high and gives no value; at 0.6 the
#   grip limit of CIIRC's tightest bend (R = 1.47 m), sqrt(0.6 * 1.0489 * 9.81 * 1.47) = 3.0 m/s, is
#   the 3 m/s at which 7.6 says the grip ran out (above it the car could not steer or brake in time);
# - lidar_noise_std 0.02 m: the Hokuyo UST-10LX's (paper 001 Table 3.3) +/-40 mm accuracy from its
#   datasheet (not in the paper), read as two standard deviations;
# - action_delay_s 0.04: a stated choice, one 25 Hz control step: the lidar scans at 40 Hz (25 ms
#   apart, paper 001 3.3) and the command then goes through ROS2 to the motor controller.
REAL_CAR = dict(speed_limit_mps=3.0, friction_scale=0.6, lidar_noise_std=0.02, action_delay_s=0.04)
# Domain randomisation around it (ranges drawn at every reset): friction factors from the real car's to
# the simulator's, delays from none to twice the real car's, noise from none to twice the real car's.
DOMAIN_RANDOMIZED = dict(speed_limit_mps=3.0, domain_randomization={"mu": (0.5, 1.0)}, action_delay_s=(0.0, 0.08),
                         lidar_noise_std=(0.0, 0.04))

# Paper 000: 25 Hz control (four 0.01 s physics steps), o_t = [v, dv, e_psi, C, m (21 rays over
# +/-100 deg), kappa (30 points ahead), delta_{t-1}], the sparse reward, painted lines with
# per-tire off-track detection, walls 1 m beyond them, random spawn with a rolling start.
# Scaled to the 1:40 tracks: the rangefinder reaches 10 m and the preview looks 6 m ahead
# (0.2 m apart) instead of 100 m and 60 m (2 m apart) at full scale.
SPARSE = dict(track="silverstone1967", car="f1tenth",
              sensors=("velocity", "acceleration", "yaw_error", "contact", "lidar", "curvature_preview",
                       "previous_steering"),
              obs_format="flat", lidar_rays=21, lidar_fov_deg=200.0, lidar_range=(0.0, 10.0), lidar_sees="lines",
              preview_points=30, preview_spacing_m=0.2, reward="sparse", n_checkpoints=10, physics_dt=0.01,
              action_repeat=4, boundary="lines", runoff_m=1.0, spawn="random", rolling_start_mps=(1.0, 3.0),
              terminate_on=("laps", "standstill"), standstill_s=3.0, max_tires_off=2)
# t_standard: the paper's is about 1.36 x its demonstrations' lap time (160 / 117.03 s on S67,
# 200 / 148.28 s on MNZ). Our MPC demonstrations lap at about 5.8 m/s on average (20.0 s on S67,
# 25.5 s on MNZ, `python -m racelab demos`), so t_standard = L / 4.2 m/s keeps that ratio.
SPARSE_T_STANDARD_MPS = 4.2

# Paper 002: deepracer car, camera image of the road ahead + 64-beam 360 deg lidar, shaped reward,
# off-track (all four wheels) or a crash ends the episode; ~15 Hz control.
DEEPRACER = dict(track="reinvent2019_wide", car="deepracer", sensors=("camera", "lidar"), obs_format="dict",
                 lidar_rays=64, lidar_fov_deg=360.0, lidar_range=(0.15, 12.0), camera_size=(120, 160),
                 camera_view_m=2.4, camera_car_row=0.95, reward="deepracer",
                 physics_dt=0.01, action_repeat=6, boundary="lines", runoff_m=0.3,
                 terminate_on=("crash", "off_track", "laps", "standstill"), max_tires_off=3, standstill_s=2.0,
                 max_time_s=180.0, bot_speed_mps=0.4)
DEEPRACER_MODES = {"time_trial": dict(obstacles=0, bots=0), "obstacles": dict(obstacles=6, bots=0),
                   "head_to_bot": dict(obstacles=0, bots=3)}
# DeepRacer-v1: v0 and AWS DeepRacer's "reversed" episode end (its simulator's reset rule: progress fell in
# 15 steps in a row). Without it paper 002's reward pays a car that turns round: the centre term is paid
# every step and the progress term is the furthest share of the lap reached, so driving the centreline the
# wrong way until the 180 s limit earns about four laps' return (chapter 05's v0 runs learned it).
DEEPRACER_V1_TERMINATE_ON = DEEPRACER["terminate_on"] + ("reversed",)

# Paper 003: CarRacing-style top-down grayscale 96x96 camera, tile reward, 50 frames/s, 1000 frames.
TILES = dict(track="carracing", car="f1tenth", sensors=("camera",), obs_format="flat", camera_size=(96, 96),
             camera_view_m=6.0, camera_car_row=0.75, reward="tiles", physics_dt=0.01,
             action_repeat=2, boundary="lines", runoff_m=2.0, terminate_on=("laps",), max_time_s=20.0,
             reverse=False)
TILE_LENGTH_M = 0.5
# track="generated": a new track every episode, as CarRacing draws one (`GeneratedTrackEnv`), of the
# carracing track's size (it is `random_track(3, 150 m, 1.7 m)`, generated track 3 at these sizes), so
# every track has 300 tiles and the same 20 s for a 900. Training draws from (1000, 10^6), held-out
# evaluation from (0, 1000) (`racelab.envs.generated_tracks.TRAINING_SEEDS` and `HELD_OUT_SEEDS`).
TILES_TRACK_LENGTH_M = (150.0, 150.0)
TILES_TRACK_WIDTH_M = (1.7, 1.7)

# TileRace-v1: CarRacing-v3's rules and sizes at CARRACING_M_PER_UNIT (0.107 m per unit, its car the
# f1tenth car's size), each measured on CarRacing-v3 (`racelab.experiments.carracing_calibration`):
# - its car (`racelab.sim.vehicle.CARRACING`), 50 frames/s, 1,000 frames;
# - off the road is grass, no wall: the tires keep 0.6 of their grip, and only leaving the playfield
#   (a square of half side 333.3 units around the track, 35.7 m) ends the episode, with -100;
# - its tracks, from its own generator (`racelab.sim.track_generator.checkpoint_track`): the road
#   13.33 units wide (1.43 m), laps 1,052 +- 83 units over 30 seeds (112.6 +- 8.9 m), one tile per
#   3.5 units (0.375 m; N = 301 for the mean lap, where CarRacing counts each track's own);
# - the camera sees the 49.4 units (5.28 m) CarRacing's 96x96 frame spans along the car, the car
#   three quarters down (CarRacing's frame is also 61.7 units wide: this square one shows 0.66 m
#   less to each side, and has no dashboard and no zoom-in over the first second);
# - its five discrete actions: nothing, left, right, gas 0.2, brake 0.8 (`CARRACING_V3_ACTIONS`).
TILES_V1 = dict(track="generated", car="carracing", sensors=("camera",), obs_format="flat", camera_size=(96, 96),
                camera_view_m=round(800 / (2.7 * 6.0) * CARRACING_M_PER_UNIT, 2), camera_car_row=0.75,
                reward="carracing", physics_dt=0.01, action_repeat=2, boundary="lines", runoff_m=None,
                off_road_grip=0.6, terminate_on=("laps", "out_of_bounds"),
                playfield_m=round(2000 / 6.0 * CARRACING_M_PER_UNIT, 2), max_time_s=20.0)
TILES_V1_TILE_LENGTH_M = round(21 / 6.0 * CARRACING_M_PER_UNIT, 4)
TILES_V1_LAP_M = 1052.0 * CARRACING_M_PER_UNIT  # CarRacing-v3's mean lap over track seeds 0-29
TILES_V1_TILES = round(TILES_V1_LAP_M / TILES_V1_TILE_LENGTH_M)


def make_race(**kwargs) -> RaceEnv:
    """``racelab/Race-v0``: `RaceEnv` with its own defaults (the default track, the f1tenth car,
    a 1080-beam lidar and the body velocity as a dict, the progress reward, walls on the lines,
    one lap or a crash ends the episode, 120 s). Every keyword is a `RaceEnv` argument."""
    return RaceEnv(**kwargs)


def make_f1tenth(frame_stack: int = 1, **kwargs):
    """``racelab/F1Tenth-v0`` (paper 001): `F1TENTH` -- the columbia track, the f1tenth car, the
    1080-beam 270 deg lidar over 0.06-10 m as the only (flat) observation, the progress reward,
    100 Hz control, walls on the boundary lines; a crash or one lap ends the episode, 60 s
    truncate it. `frame_stack`: the last k scans stacked (`FrameStackObservation`, shape (k, beams);
    1 = one scan, the paper's), which lets a lidar-only policy see its own motion. Keywords override
    `F1TENTH` (any `RaceEnv` argument)."""
    return stacked(RaceEnv(**{**F1TENTH, **kwargs}), frame_stack, "F1Tenth")


def make_f1tenth_real(frame_stack: int = 1, **kwargs):
    """``racelab/F1TenthReal-v0`` (paper 001's real car, the sim-to-real proxy): ``F1Tenth-v0`` with
    `REAL_CAR` -- 3 m/s top speed, 0.6 of the tyre friction, 0.02 m lidar noise, 0.04 s actuation
    delay (each value's source beside `REAL_CAR`). Keywords override both (any `RaceEnv` argument)."""
    return make_f1tenth(frame_stack, **{**REAL_CAR, **kwargs})


def make_sparse(**kwargs) -> RaceEnv:
    """``racelab/SparseRace-v0`` (paper 000): `SPARSE` -- silverstone1967, the f1tenth car, 25 Hz
    control, the 60-vector observation (velocity, acceleration, yaw error, contact, 21 rays over
    200 deg seeing the lines, 30-point curvature preview, previous steering), the sparse reward
    with ``t_standard = L / SPARSE_T_STANDARD_MPS`` (rounded to 0.1 s), painted lines with walls
    1 m beyond, a random spawn with a 1-3 m/s rolling start; one lap or 3 s standing still ends
    the episode, ``2 t_standard`` truncates it. Keywords override `SPARSE` (any `RaceEnv`
    argument; ``reward_params`` are merged with the computed ``t_standard``)."""
    config = {**SPARSE, **kwargs}
    track = load_track(config["track"])
    params = {"t_standard": round(track.length / SPARSE_T_STANDARD_MPS, 1), **config.get("reward_params", {})}
    config.update(track=track, reward_params=params)
    config.setdefault("max_time_s", 2.0 * params["t_standard"])
    return RaceEnv(**config)


def make_deepracer(mode: str = "time_trial", discrete_actions: bool = False, **kwargs):
    """``racelab/DeepRacer-v0`` (paper 002): `DEEPRACER` -- reinvent2019_wide, the deepracer car
    (speed command, +/-30 deg), a dict of the 120x160 camera and a 64-beam 360 deg lidar, the
    DeepRacer reward, ~17 Hz control (six 0.01 s steps), lines with walls 0.3 m beyond; a crash,
    all four tires off, one lap or 2 s standing still end the episode, 180 s truncate it.

    `mode`: "time_trial" (nothing on the track), "obstacles" (6 boxes) or "head_to_bot" (3 bots
    at 0.4 m/s). `discrete_actions`: wrap in `DiscreteActions` with paper 002 Table 1's three
    actions. Other keywords override `DEEPRACER` (any `RaceEnv` argument).
    """
    check_setup("DeepRacer", discrete_actions=discrete_actions, mode=mode)
    env = RaceEnv(**{**DEEPRACER, **DEEPRACER_MODES[mode], **kwargs})
    return DiscreteActions(env, DEEPRACER_ACTIONS) if discrete_actions else env


def make_deepracer_v1(mode: str = "time_trial", discrete_actions: bool = False, **kwargs):
    """``racelab/DeepRacer-v1``: `make_deepracer`'s set-up, and the episode also ends once progress
    has fallen in ``reverse_steps`` (15) control steps in a row, as AWS DeepRacer ends a "reversed"
    episode (`DEEPRACER_V1_TERMINATE_ON`; about 0.9 s of driving the wrong way, and a circle on the
    spot). The arguments are `make_deepracer`'s."""
    return make_deepracer(mode, discrete_actions, **{"terminate_on": DEEPRACER_V1_TERMINATE_ON, **kwargs})


def make_tiles(frame_stack: int = 3, discrete_actions: bool = False, frame_skip: int = 1, max_negative_steps: int = 0,
               track_seeds=None, track_length_m=TILES_TRACK_LENGTH_M, track_width_m=TILES_TRACK_WIDTH_M, **kwargs):
    """``racelab/TileRace-v0`` (paper 003): `TILES` -- the carracing track, the f1tenth car, a
    96x96 top-down grayscale camera 6 m wide, one reward tile per `TILE_LENGTH_M` of the lap
    (at least 10), 50 Hz control (two 0.01 s steps), lines with walls 2 m beyond, a negative motor
    command that only brakes (``reverse=False``, CarRacing's brake: tiles count in any direction, and
    a DQN that could reverse learned to collect them backwards); one lap ends the episode, 20 s
    (1000 frames) truncate it. ``racelab/TileRace-v1`` (`make_tiles_v1`) plays like CarRacing-v3.

    `frame_stack`: the last k frames stacked (`FrameStackObservation`, k >= 1; 1 = no stacking).
    `discrete_actions`: wrap in `DiscreteActions` with CarRacing's five actions.
    `frame_skip`: each action plays n frames, their rewards summed (`FrameSkip`; paper 003: 3; 1 = off);
    the stack then holds every n-th frame. `max_negative_steps`: truncate the episode after that
    many steps (after the skip) in a row with a negative reward (`NegativeRewardStop`, paper 003's
    early termination; 0 = off). Other keywords override `TILES` (any `RaceEnv` argument).

    ``track="generated"``: a new generated track every episode, as CarRacing draws one
    (`racelab.envs.generated_tracks.GeneratedTrackEnv`): a track seed drawn from ``track_seeds``
    (default ``TRAINING_SEEDS``, (1000, 10^6); held-out evaluation: ``HELD_OUT_SEEDS``, (0, 1000)),
    ``track_length_m`` and ``track_width_m`` long and wide (default `TILES_TRACK_LENGTH_M` and
    `TILES_TRACK_WIDTH_M`: carracing's 150 m and 1.7 m, so carracing is held-out track 3); the tiles
    are counted for the middle of the length range (300 by default). With a named track the
    generator's arguments are checked, then unused.
    """
    return _tile_race("racelab/TileRace-v0", TILES, TILE_LENGTH_M, CARRACING_ACTIONS, frame_stack, discrete_actions,
                      frame_skip, max_negative_steps, dict(track_seeds=track_seeds, track_length_m=track_length_m,
                                                            track_width_m=track_width_m), kwargs)


def make_tiles_v1(frame_stack: int = 3, discrete_actions: bool = False, frame_skip: int = 1,
                  max_negative_steps: int = 0, track_seeds=None, action_table: str = "carracing_v3", **kwargs):
    """``racelab/TileRace-v1`` (paper 003, as CarRacing-v3 plays): `TILES_V1` -- a new track every
    episode from CarRacing-v3's own generator (`racelab.sim.track_generator.checkpoint_track`: about
    113 m long and 1.43 m wide at 0.107 m per unit), with CarRacing's car
    (`racelab.sim.vehicle.CARRACING`) on grass off the road (0.6 of the grip, no walls), its reward
    (+1000/N a tile, N = `TILES_V1_TILES`, one per 0.375 m of the mean lap; -0.1 a frame; -100 and
    the end for leaving the 35.7 m playfield), its 96x96 camera's reach along the car, 50 frames/s;
    a lap ends the episode, 1000 frames truncate it. `discrete_actions`: CarRacing-v3's own five
    (`CARRACING_V3_ACTIONS`: nothing, left, right, gas 0.2, brake 0.8), or with ``action_table="full_gas"``
    the same five with gas 1.0 (`ACTION_TABLES`, chapter 04's action ablation). `track_seeds` and the
    wrappers' arguments are `make_tiles`'s; a named ``track`` drives that track, one tile per
    0.375 m. Each value's source is beside `TILES_V1`; ``racelab calibrate`` measures them on both."""
    from racelab.envs.generated_tracks import CheckpointTrackEnv

    check_setup("TileRace-v1", action_table=action_table)
    return _tile_race("racelab/TileRace-v1", TILES_V1, TILES_V1_TILE_LENGTH_M, ACTION_TABLES[action_table], frame_stack,
                      discrete_actions, frame_skip, max_negative_steps, dict(track_seeds=track_seeds), kwargs,
                      track_env=CheckpointTrackEnv, n_tiles=TILES_V1_TILES)


def _tile_race(env_id: str, preset: dict, tile_length_m: float, actions, frame_stack, discrete_actions, frame_skip,
               max_negative_steps, generator: dict, kwargs: dict, track_env=None, n_tiles: int | None = None):
    """A TileRace: `preset` with `kwargs`, on a named track (one tile per `tile_length_m`, at least
    10) or a new generated track every episode (`track_env`, default `GeneratedTrackEnv`, with
    `n_tiles` tiles, default one per `tile_length_m` of the generator's mean length), wrapped as the
    arguments say (see `make_tiles`)."""
    from racelab.envs.generated_tracks import GENERATED, TRAINING_SEEDS, GeneratedTrackEnv, validate_generator_kwargs

    check_setup(env_id.split("/")[1], discrete_actions=discrete_actions, frame_skip=frame_skip,
                max_negative_steps=max_negative_steps)
    if generator["track_seeds"] is None:
        generator = {**generator, "track_seeds": TRAINING_SEEDS}
    config = {**preset, **kwargs}
    if isinstance(config["track"], str) and config["track"] == GENERATED:
        if n_tiles is None:
            n_tiles = round(float(np.mean(validate_generator_kwargs(generator, env_id)["track_length_m"]))
                            / tile_length_m)
        config.pop("track")
        config["n_tiles"] = config.get("n_tiles") or max(10, n_tiles)
        env = (track_env or GeneratedTrackEnv)(**generator, env_id=env_id, **config)
    else:
        validate_generator_kwargs(generator, env_id)
        track = load_track(config["track"])
        config.update(track=track, n_tiles=config.get("n_tiles") or max(10, round(track.length / tile_length_m)))
        env = RaceEnv(**config)
    if discrete_actions:
        env = DiscreteActions(env, actions)
    if frame_skip > 1:
        env = FrameSkip(env, int(frame_skip))
    if max_negative_steps:
        env = NegativeRewardStop(env, int(max_negative_steps))
    return stacked(env, frame_stack, env_id.split("/")[1].split("-")[0])


# The setups' own arguments (beyond RaceEnv's), each with its rule (`racelab.envs.rules`).
SETUP_ARGUMENTS = {"frame_stack": integer(1, 100), "discrete_actions": flag(), "mode": choice(*DEEPRACER_MODES),
                   "frame_skip": integer(1, 10_000), "max_negative_steps": integer(0, 10_000),
                   "action_table": choice(*ACTION_TABLES)}


def check_setup(owner: str, **values) -> None:
    """Check setup arguments against `SETUP_ARGUMENTS`: ValueError naming ``owner`` (the setup), the
    argument, its value and what is allowed."""
    for name, value in values.items():
        convert(owner, name, SETUP_ARGUMENTS[name], value)


def stacked(env, frame_stack, setup: str):
    """``env`` with its last ``frame_stack`` observations stacked (1: ``env`` itself)."""
    check_setup(setup, frame_stack=frame_stack)
    return FrameStackObservation(env, frame_stack) if frame_stack > 1 else env
