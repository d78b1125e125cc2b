"""Chapter 03 exercises: Follow the Gap's widest gap, the pure pursuit law, the speed profile."""
import numpy as np

from racelab.course.grading import check_cases

CHAPTER = 3


def test_3_1_widest_gap(solution, rng):
    answer = solution("widest_gap")
    cases = [(np.array([0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 0.0]),), (np.array([1.0, 1.0, 1.0]),),
             (np.array([0.0, 0.0, 0.0]),), (np.array([2.0, 0.0, 3.0, 3.0, 0.0, 1.0]),)]
    # Boundaries: gaps touching the first or the last beam, a tie (the first gap wins), one beam.
    cases += [(np.array([1.0, 1.0, 0.0, 1.0]),), (np.array([1.0, 0.0, 2.0, 2.0]),), (np.array([3.0, 0.0, 3.0]),),
              (np.array([0.0, 2.0, 2.0, 0.0, 5.0, 5.0, 0.0]),), (np.array([4.0]),), (np.array([0.0]),)]
    for _ in range(60):
        n = int(rng.integers(5, 300))
        ranges = rng.uniform(0.5, 10.0, n) * (rng.random(n) > rng.uniform(0.05, 0.6))
        cases.append((ranges,))
    check_cases(answer, cases, time_limit=20.0)


def test_3_2_pure_pursuit_steering(solution, rng):
    answer = solution("pure_pursuit_steering")
    cases = [(0.0, 1.0, 0.33), (np.pi / 6, 1.0, 0.33), (-np.pi / 4, 2.0, 0.33), (np.pi / 2, 0.5, 0.165)]
    # Boundaries: the goal straight to the side (either side), and a very short lookahead.
    cases += [(-np.pi / 2, 0.5, 0.33), (np.pi / 2, 0.01, 0.33), (-0.1, 0.01, 0.33)]
    cases += [tuple(float(v) for v in (rng.uniform(-np.pi / 2, np.pi / 2), rng.uniform(0.2, 5.0),
                                       rng.uniform(0.1, 0.5))) for _ in range(60)]
    check_cases(answer, cases, time_limit=20.0)


def test_3_3_speed_profile(solution, rng):
    answer = solution("speed_profile")
    straight_then_turn = np.r_[np.zeros(50), np.full(20, 1.0), np.zeros(30)]
    cases = [(straight_then_turn, 0.1, 8.0, 6.0, 4.0, 6.0), (np.zeros(40), 0.2, 5.0, 6.0, 4.0, 6.0)]
    # Boundaries: a right-hand turn (kappa < 0), uneven steps ds of shape (n,), a corner across the loop's start.
    cases += [(-straight_then_turn, 0.1, 8.0, 6.0, 4.0, 6.0),
              (straight_then_turn, np.linspace(0.05, 0.2, 100), 8.0, 6.0, 4.0, 6.0),
              (np.roll(straight_then_turn, 60), 0.1, 8.0, 6.0, 2.0, 9.0)]
    for _ in range(20):
        n = int(rng.integers(40, 300))
        kappa = np.convolve(rng.normal(0, 0.8, n), np.ones(9) / 9, mode="same")
        cases.append((kappa, float(rng.uniform(0.05, 0.5)), float(rng.uniform(3, 12)), float(rng.uniform(3, 9)),
                      float(rng.uniform(2, 6)), float(rng.uniform(3, 9))))
    check_cases(answer, cases, rtol=1e-6, atol=1e-6, time_limit=30.0)
