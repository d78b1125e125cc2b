"""Chapter 00 exercises: the tire model's pieces (racelab.sim.vehicle)."""

import pytest

from racelab.course.grading import check_cases
from racelab.sim.vehicle import DEEPRACER, F1TENTH

CHAPTER = 0

@pytest.mark.timeout(10)
def test_0_1_slip_angle(solution, rng):
    student, reference, label = solution("slip_angle")
    cases = [(10.0, 0.0, 1.0), (0.0, 0.5, 1.0), (-5.0, 1.0, 1.0), (0.2, -0.3, 1.0), (3.0, -3.0, 0.5)]
    cases += [tuple(float(v) for v in (rng.uniform(-20, 20), rng.uniform(-5, 5), rng.uniform(0.1, 2.0)))
              for _ in range(50)]
    check_cases(label, student, reference, cases)

@pytest.mark.timeout(10)
def test_0_2_friction_circle(solution, rng):
    student, reference, label = solution("friction_circle")
    cases = [(3.0, 4.0, 5.0), (6.0, 8.0, 5.0), (0.0, 0.0, 1.0), (-10.0, 0.0, 2.0), (0.0, -3.0, 3.0)]
    cases += [tuple(float(v) for v in (rng.normal(0, 30), rng.normal(0, 30), rng.uniform(0.1, 40)))
              for _ in range(50)]
    check_cases(label, student, reference, cases)

@pytest.mark.timeout(10)
def test_0_3_steering_servo(solution, rng):
    student, reference, label = solution("steering_servo")
    cases = [(0.0, 1.0, F1TENTH, 0.01), (0.3, -1.0, F1TENTH, 0.01), (0.1, 0.1 / F1TENTH.max_steer, F1TENTH, 0.01),
             (0.0, 0.5, DEEPRACER, 0.1)]
    for _ in range(50):
        car = F1TENTH if rng.random() < 0.5 else DEEPRACER
        cases.append((float(rng.uniform(-car.max_steer, car.max_steer)), float(rng.uniform(-1, 1)), car,
                      float(rng.choice([0.001, 0.01, 0.04, 0.2]))))
    check_cases(label, student, reference, cases)
