"""Chapter 00 exercises: the tire model's pieces (racelab.sim.vehicle)."""
from racelab.course.grading import check_cases
from racelab.sim.vehicle import DEEPRACER, F1TENTH

CHAPTER = 0
KNOWN = {"F1TENTH": F1TENTH, "DEEPRACER": DEEPRACER}


def test_0_1_slip_angle(solution, rng):
    answer = solution("slip_angle")
    cases = [(10.0, 0.0, 1.0), (0.0, 0.5, 1.0), (-5.0, 1.0, 1.0), (0.2, -0.3, 1.0), (3.0, -3.0, 0.5)]
    # Boundaries: |v_long| exactly at the floor, from either side, and reversing below it.
    cases += [(1.0, 0.5, 1.0), (-1.0, 0.5, 1.0), (-0.5, -0.5, 1.0), (0.0, 0.0, 0.5), (-10.0, -2.0, 1.0)]
    cases += [tuple(float(v) for v in (rng.uniform(-20, 20), rng.uniform(-5, 5), rng.uniform(0.1, 2.0)))
              for _ in range(50)]
    check_cases(answer, cases)


def test_0_2_friction_circle(solution, rng):
    answer = solution("friction_circle")
    cases = [(3.0, 4.0, 5.0), (6.0, 8.0, 5.0), (0.0, 0.0, 1.0), (-10.0, 0.0, 2.0), (0.0, -3.0, 3.0)]
    # Boundaries: on the circle (unchanged), just inside, just outside, in every quadrant.
    cases += [(-3.0, -4.0, 5.0), (2.9, -4.0, 5.0), (-3.0, 4.1, 5.0), (0.0, 0.0, 0.0)]
    cases += [tuple(float(v) for v in (rng.normal(0, 30), rng.normal(0, 30), rng.uniform(0.1, 40)))
              for _ in range(50)]
    check_cases(answer, cases)


def test_0_3_steering_servo(solution, rng):
    answer = solution("steering_servo")
    cases = [(0.0, 1.0, F1TENTH, 0.01), (0.3, -1.0, F1TENTH, 0.01), (0.1, 0.1 / F1TENTH.max_steer, F1TENTH, 0.01),
             (0.0, 0.5, DEEPRACER, 0.1)]
    # Boundaries: the target exactly one step away (reached), already reached, a step of dt = 0.
    step = F1TENTH.max_steer_rate * 0.01
    cases += [(0.0, step / F1TENTH.max_steer, F1TENTH, 0.01), (0.2, 0.2 / F1TENTH.max_steer, F1TENTH, 0.01),
              (0.1, -1.0, F1TENTH, 0.0), (-F1TENTH.max_steer, 1.0, F1TENTH, 1.0)]
    for _ in range(50):
        car = F1TENTH if rng.random() < 0.5 else DEEPRACER
        cases.append((float(rng.uniform(-car.max_steer, car.max_steer)), float(rng.uniform(-1, 1)), car,
                      float(rng.choice([0.001, 0.01, 0.04, 0.2]))))
    check_cases(answer, cases, known=KNOWN)
