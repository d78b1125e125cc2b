"""Rewards as weighted sums of named terms.

Each term is a small function of the step's facts (`StepFacts`) and the reward's parameters;
a reward is a dict of weights, ``r_t = sum_i w_i * term_i(facts)``. Every paper's reward is a
preset (`PRESETS`):

- paper 001 (F1TENTH, eq. 5.21): progress along the centerline per step
  ``cp(s_t) - cp(s_{t-1})``, a small constant penalty per step and a large penalty while
  standing still (the thesis gives no numbers: ours are stated in `PRESETS`); optionally a
  crash penalty scaled by ``v^2`` (the kinetic-energy penalty the thesis cites).
- paper 000 (sparse, Sec. III-A): ``k1 = 3`` per checkpoint (N = 10), ``k2 = 1`` times
  ``t_standard - t`` at lap end, ``k3 = 5`` when more than two tires are off the track; and its
  dense baseline ``r = |v| (1 - beta e_y)``.
- paper 002 (DeepRacer, Sec. 4.3): ``0.33 exp(-0.8 (d / (w/2))^2) + 0.33 progress/100``, the
  completion bonus ``10 clip(S_target / S_t, 0.5, 1.5)`` once progress reaches 98 %
  (S_target = 250), +20 on lap completion, ``-0.33`` times the obstacle penalty
  ``min(1, 1.5 exp(-d_safe / (d_o + eps)))`` for ``d_o < d_safe = 1 m``, and -10 on a crash.
- paper 003 (CarRacing): ``+1000/N`` for each new tile and ``-0.1`` per frame; ``"carracing"``
  adds CarRacing-v3's ``-100`` for leaving the playfield (the episode then ends).
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class StepFacts:
    """Everything a reward term may look at, for one environment step."""
    dt: float  # s, control step
    steps: int  # steps since reset, this one included
    speed: float  # m/s
    progress_delta: float  # m along the centerline this step (negative backwards)
    lap_fraction: float  # share of the current lap covered, 0..1
    previous_lap_fraction: float  # the same before this step
    checkpoints_passed: int
    lap_completed: bool
    lap_time: float  # s, nan unless a lap was completed this step
    lap_steps: int  # steps since the current lap started
    lateral_offset: float  # m from the centerline (+ left)
    track_width: float  # m, full width at the car's position
    reference_error: float  # m from the reference line (the centerline unless one is set)
    tires_off: int  # tires outside the boundary lines, 0..4
    contact: bool  # touching a wall, an obstacle or another car this step
    standing_still: bool  # slower than the standstill speed for longer than the allowed time
    new_tiles: int
    n_tiles: int
    obstacle_distance: float  # m to the nearest obstacle or bot centre, inf when there is none
    out_of_bounds: bool = False  # the car left the playfield (`RaceEnv`'s ``playfield_m``) this step


def progress(f: StepFacts, p: dict) -> float:
    return f.progress_delta


def step(f: StepFacts, p: dict) -> float:
    return 1.0


def standstill(f: StepFacts, p: dict) -> float:
    return float(f.standing_still)


def crash(f: StepFacts, p: dict) -> float:
    return float(f.contact)


def crash_energy(f: StepFacts, p: dict) -> float:
    return f.speed * f.speed if f.contact else 0.0


def checkpoint(f: StepFacts, p: dict) -> float:
    return float(f.checkpoints_passed)


def lap_time(f: StepFacts, p: dict) -> float:
    return p["t_standard"] - f.lap_time if f.lap_completed else 0.0


def off_track(f: StepFacts, p: dict) -> float:
    return float(f.tires_off > p["max_tires_off"])


def dense_speed(f: StepFacts, p: dict) -> float:
    return f.speed * (1.0 - p["beta"] * abs(f.reference_error))


def center(f: StepFacts, p: dict) -> float:
    return math.exp(-0.8 * (f.lateral_offset / (0.5 * f.track_width)) ** 2)


def progress_percent(f: StepFacts, p: dict) -> float:
    """DeepRacer's progress/100: the share of the lap covered so far (a cumulative, not per-step, value)."""
    return f.lap_fraction


def completion_bonus(f: StepFacts, p: dict) -> float:
    """Paid once per lap, at the step where the lap's progress first reaches `bonus_at` (98 %)."""
    if not f.previous_lap_fraction < p["bonus_at"] <= f.lap_fraction:
        return 0.0
    return 10.0 * min(1.5, max(0.5, p["s_target"] / max(f.lap_steps, 1)))


def lap_complete(f: StepFacts, p: dict) -> float:
    return float(f.lap_completed)


def obstacle(f: StepFacts, p: dict) -> float:
    d = f.obstacle_distance
    if d >= p["d_safe"]:
        return 0.0
    return min(1.0, 1.5 * math.exp(-p["d_safe"] / (d + 1e-5)))


def tile(f: StepFacts, p: dict) -> float:
    return f.new_tiles * 1000.0 / f.n_tiles if f.n_tiles else 0.0


def out_of_bounds(f: StepFacts, p: dict) -> float:
    return float(f.out_of_bounds)


TERMS = {fn.__name__: fn for fn in (progress, step, standstill, crash, crash_energy, checkpoint, lap_time,
                                    off_track, dense_speed, center, progress_percent, completion_bonus,
                                    lap_complete, obstacle, tile, out_of_bounds)}

DEFAULT_PARAMS = {"t_standard": 60.0, "max_tires_off": 2, "beta": 1.0, "bonus_at": 0.98, "s_target": 250,
                  "d_safe": 1.0}

PRESETS = {
    # paper 001; the step and standstill weights are ours (the thesis gives none).
    "progress": {"progress": 1.0, "step": -0.001, "standstill": -1.0},
    # chapter 06: paper 001's plus a crash penalty. Without it a crash costs only the progress not
    # made afterwards, which a young critic values at about 0: TD3 then learns to crash at once.
    "progress_crash": {"progress": 1.0, "step": -0.001, "standstill": -1.0, "crash": -5.0},
    # paper 000, k1 = 3, k2 = 1, k3 = 5.
    "sparse": {"checkpoint": 3.0, "lap_time": 1.0, "off_track": -5.0},
    # paper 000's dense baseline (SAC-d).
    "dense": {"dense_speed": 1.0},
    # paper 002, lambda_center = lambda_progress = lambda_obstacle = 0.33.
    "deepracer": {"center": 0.33, "progress_percent": 0.33, "completion_bonus": 1.0, "lap_complete": 20.0,
                  "obstacle": -0.33, "crash": -10.0},
    # paper 003.
    "tiles": {"tile": 1.0, "step": -0.1},
    # CarRacing-v3's own (paper 003's env): the tiles' reward, and -100 for leaving the playfield.
    "carracing": {"tile": 1.0, "step": -0.1, "out_of_bounds": -100.0},
}


class Reward:
    """A weighted sum of named terms; `Reward("sparse")`, or `Reward({"progress": 1.0, "step": -0.01})`."""

    def __init__(self, weights: "str | dict" = "progress", params: dict | None = None):
        if isinstance(weights, str):
            if weights not in PRESETS:
                raise ValueError(f"unknown reward preset {weights!r}; known presets: {', '.join(PRESETS)}")
            weights = PRESETS[weights]
        unknown = sorted(set(weights) - set(TERMS))
        if unknown:
            raise ValueError(f"unknown reward term(s) {unknown}; known terms: {', '.join(TERMS)}")
        bad = {k: v for k, v in weights.items() if not math.isfinite(float(v))}
        if bad:
            raise ValueError(f"reward weights must be finite numbers, got {bad}")
        unknown = sorted(set(params or {}) - set(DEFAULT_PARAMS))
        if unknown:
            raise ValueError(f"unknown reward parameter(s) {unknown}; known parameters: {', '.join(DEFAULT_PARAMS)}")
        self.weights = {k: float(v) for k, v in weights.items()}
        self.params = {**DEFAULT_PARAMS, **(params or {})}
        self._terms = [(name, TERMS[name], w) for name, w in self.weights.items()]

    def __call__(self, facts: StepFacts) -> tuple[float, dict]:
        """(total reward, {term name: weighted value})."""
        parts = {name: w * fn(facts, self.params) for name, fn, w in self._terms}
        return sum(parts.values()), parts
