"""Chapter 02 exercises: reward terms of paper 002 (DeepRacer), as racelab.envs.rewards defines them."""
import math

import pytest

from racelab.course.grading import check_cases
from racelab.envs.rewards import DEFAULT_PARAMS, StepFacts

CHAPTER = 2


def facts(rng, **changes) -> StepFacts:
    base = dict(dt=0.04, steps=int(rng.integers(1, 2000)), speed=float(rng.uniform(0, 3)),
                progress_delta=float(rng.uniform(-0.05, 0.1)), lap_fraction=float(rng.uniform(0, 1)),
                previous_lap_fraction=0.0, checkpoints_passed=0, lap_completed=False, lap_time=math.nan,
                lap_steps=int(rng.integers(1, 800)), lateral_offset=float(rng.uniform(-0.6, 0.6)),
                track_width=float(rng.uniform(0.7, 2.0)), reference_error=0.0, tires_off=0, contact=False,
                standing_still=False, new_tiles=0, n_tiles=0, obstacle_distance=math.inf)
    base["previous_lap_fraction"] = max(0.0, base["lap_fraction"] - float(rng.uniform(0, 0.03)))
    base.update(changes)
    return StepFacts(**base)


@pytest.mark.timeout(20)
def test_2_1_center(solution, rng):
    student, reference, label = solution("center")
    cases = [(facts(rng, lateral_offset=0.0), dict(DEFAULT_PARAMS)),
             (facts(rng, lateral_offset=0.5, track_width=1.0), dict(DEFAULT_PARAMS))]
    cases += [(facts(rng), dict(DEFAULT_PARAMS)) for _ in range(60)]
    check_cases(label, student, reference, cases)


@pytest.mark.timeout(20)
def test_2_2_obstacle(solution, rng):
    student, reference, label = solution("obstacle")
    cases = [(facts(rng, obstacle_distance=math.inf), dict(DEFAULT_PARAMS)),
             (facts(rng, obstacle_distance=0.0), dict(DEFAULT_PARAMS)),
             (facts(rng, obstacle_distance=1.0), dict(DEFAULT_PARAMS)),
             (facts(rng, obstacle_distance=0.999), dict(DEFAULT_PARAMS))]
    for _ in range(60):
        params = dict(DEFAULT_PARAMS, d_safe=float(rng.uniform(0.3, 2.0)))
        cases.append((facts(rng, obstacle_distance=float(rng.uniform(0, 2.5))), params))
    check_cases(label, student, reference, cases)


@pytest.mark.timeout(20)
def test_2_3_completion_bonus(solution, rng):
    student, reference, label = solution("completion_bonus")
    p = dict(DEFAULT_PARAMS)
    cases = [(facts(rng, previous_lap_fraction=0.97, lap_fraction=0.985, lap_steps=250), p),
             (facts(rng, previous_lap_fraction=0.985, lap_fraction=0.99, lap_steps=250), p),
             (facts(rng, previous_lap_fraction=0.90, lap_fraction=0.95, lap_steps=100), p),
             (facts(rng, previous_lap_fraction=0.97, lap_fraction=0.98, lap_steps=1000), p),
             (facts(rng, previous_lap_fraction=0.97, lap_fraction=0.99, lap_steps=50), p)]
    for _ in range(60):
        before = float(rng.uniform(0.9, 1.0))
        params = dict(DEFAULT_PARAMS, s_target=int(rng.integers(100, 400)), bonus_at=float(rng.uniform(0.9, 0.99)))
        cases.append((facts(rng, previous_lap_fraction=before, lap_fraction=min(1.0, before + float(rng.uniform(0, 0.02))),
                            lap_steps=int(rng.integers(50, 900))), params))
    check_cases(label, student, reference, cases)
