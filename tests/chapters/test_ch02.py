"""Chapter 02 exercises: reward terms of paper 002 (DeepRacer), as racelab.envs.rewards defines them."""
import math

from racelab.course.grading import check_cases
from racelab.envs.rewards import DEFAULT_PARAMS, StepFacts

CHAPTER = 2
KNOWN = {"DEFAULT_PARAMS": DEFAULT_PARAMS}


def facts(rng, **changes) -> StepFacts:
    """Random facts of one step (3 decimals, so a failing case prints short), with `changes` on top."""
    def u(low, high):
        return round(float(rng.uniform(low, high)), 3)
    base = dict(dt=0.04, steps=int(rng.integers(1, 2000)), speed=u(0, 3), progress_delta=u(-0.05, 0.1),
                lap_fraction=u(0, 1), previous_lap_fraction=0.0, checkpoints_passed=0, lap_completed=False,
                lap_time=math.nan, lap_steps=int(rng.integers(1, 800)), lateral_offset=u(-0.6, 0.6),
                track_width=u(0.7, 2.0), reference_error=0.0, tires_off=0, contact=False, standing_still=False,
                new_tiles=0, n_tiles=0, obstacle_distance=math.inf)
    base["previous_lap_fraction"] = max(0.0, round(base["lap_fraction"] - u(0, 0.03), 3))
    base.update(changes)
    return StepFacts(**base)


def test_2_1_center(solution, rng):
    answer = solution("center")
    p = dict(DEFAULT_PARAMS)
    cases = [(facts(rng, lateral_offset=0.0), p), (facts(rng, lateral_offset=0.5, track_width=1.0), p)]
    # Boundaries: on either edge of the road (|d| = w / 2), and beyond it.
    cases += [(facts(rng, lateral_offset=-0.5, track_width=1.0), p), (facts(rng, lateral_offset=0.9, track_width=1.0), p),
              (facts(rng, lateral_offset=-1.5, track_width=1.2), p)]
    cases += [(facts(rng), p) for _ in range(60)]
    check_cases(answer, cases, known=KNOWN, time_limit=20.0)


def test_2_2_obstacle(solution, rng):
    answer = solution("obstacle")
    p = dict(DEFAULT_PARAMS)
    cases = [(facts(rng, obstacle_distance=math.inf), p), (facts(rng, obstacle_distance=0.0), p),
             (facts(rng, obstacle_distance=1.0), p), (facts(rng, obstacle_distance=0.999), p)]
    for _ in range(60):
        params = dict(DEFAULT_PARAMS, d_safe=round(float(rng.uniform(0.3, 2.0)), 3))
        distance = params["d_safe"] if rng.random() < 0.2 else round(float(rng.uniform(0, 2.5)), 3)  # d = d_safe: 0
        cases.append((facts(rng, obstacle_distance=distance), params))
    check_cases(answer, cases, known=KNOWN, time_limit=20.0)


def test_2_3_completion_bonus(solution, rng):
    answer = solution("completion_bonus")
    p = dict(DEFAULT_PARAMS)
    cases = [(facts(rng, previous_lap_fraction=0.97, lap_fraction=0.985, lap_steps=250), p),
             (facts(rng, previous_lap_fraction=0.985, lap_fraction=0.99, lap_steps=250), p),
             (facts(rng, previous_lap_fraction=0.90, lap_fraction=0.95, lap_steps=100), p),
             (facts(rng, previous_lap_fraction=0.97, lap_fraction=0.98, lap_steps=1000), p),
             (facts(rng, previous_lap_fraction=0.97, lap_fraction=0.99, lap_steps=50), p)]
    # Boundaries: reaching bonus_at exactly pays, starting on it does not; lap_steps = 0 (the bonus on the
    # lap's first step) divides by max(lap_steps, 1); the clamps at 0.5 and 1.5 exactly.
    cases += [(facts(rng, previous_lap_fraction=0.97, lap_fraction=0.98, lap_steps=250), p),
              (facts(rng, previous_lap_fraction=0.98, lap_fraction=0.99, lap_steps=250), p),
              (facts(rng, previous_lap_fraction=0.97, lap_fraction=0.99, lap_steps=0), p),
              (facts(rng, previous_lap_fraction=0.97, lap_fraction=0.99, lap_steps=1), p),
              (facts(rng, previous_lap_fraction=0.97, lap_fraction=0.99, lap_steps=500), p),
              (facts(rng, previous_lap_fraction=0.97, lap_fraction=0.99, lap_steps=200), dict(p, s_target=300))]
    for _ in range(60):
        before = round(float(rng.uniform(0.9, 1.0)), 3)
        params = dict(DEFAULT_PARAMS, s_target=int(rng.integers(100, 400)), bonus_at=round(float(rng.uniform(0.9, 0.99)), 3))
        cases.append((facts(rng, previous_lap_fraction=before, lap_fraction=min(1.0, round(before + float(rng.uniform(0, 0.02)), 3)),
                            lap_steps=int(rng.integers(0, 900))), params))
    check_cases(answer, cases, known=KNOWN, time_limit=20.0)
