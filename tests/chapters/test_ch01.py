"""Chapter 01 exercises: Frenet coordinates, progress across the start line, a lidar beam."""
import numpy as np
import pytest

from racelab.course.grading import check_cases

CHAPTER = 1


def _random_loop(rng, n):
    """A star-shaped closed polyline with uneven point spacing."""
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    radii = rng.uniform(4.0, 6.0, n)
    return np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])


def _wrapped_s(function):
    """(s, d) with s taken modulo the lap length: s = L and s = 0 are the same place."""
    def call(xy, x, y):
        s, d = function(xy, x, y)
        length = float(np.hypot(*np.diff(np.vstack([xy, xy[:1]]), axis=0).T).sum())
        s = float(s) % length
        return (0.0 if length - s < 1e-7 else s), float(d)
    return call


@pytest.mark.timeout(30)
def test_1_1_frenet_coordinates(solution, rng):
    student, reference, label = solution("frenet_coordinates")
    student, reference = _wrapped_s(student), _wrapped_s(reference)
    square = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    cases = [(square, 1.0, 0.5), (square, 1.0, -0.5), (square, 4.5, 2.0), (square, 2.0, 3.0), (square, 0.0, 0.0)]
    for _ in range(40):
        loop = _random_loop(rng, int(rng.integers(8, 40)))
        x, y = rng.uniform(-5, 5, 2)
        cases.append((loop, float(x), float(y)))
    check_cases(label, student, reference, cases, atol=1e-7)


@pytest.mark.timeout(20)
def test_1_2_progress_delta(solution, rng):
    student, reference, label = solution("progress_delta")
    cases = [(10.0, 9.0, 100.0), (1.0, 99.0, 100.0), (99.0, 1.0, 100.0), (50.0, 50.0, 100.0), (0.0, 60.0, 100.0)]
    for _ in range(60):
        length = float(rng.uniform(10, 500))
        old = float(rng.uniform(0, length))
        new = (old + float(rng.uniform(-0.4, 0.4)) * length) % length
        cases.append((new, old, length))
    check_cases(label, student, reference, cases)


@pytest.mark.timeout(20)
def test_1_3_ray_segment_distance(solution, rng):
    student, reference, label = solution("ray_segment_distance")
    cases = [
        (0.0, 0.0, 1.0, 0.0, 2.0, -1.0, 2.0, 1.0),  # straight ahead: 2 m
        (0.0, 0.0, -1.0, 0.0, 2.0, -1.0, 2.0, 1.0),  # behind: no hit
        (0.0, 0.0, 1.0, 0.0, 2.0, 1.0, 3.0, 1.0),  # parallel: no hit
        (0.0, 0.0, 0.0, 1.0, -1.0, 3.0, 1.0, 3.0),  # up: 3 m
        (0.0, 0.0, 1.0, 0.0, 2.0, 0.5, 2.0, 1.0),  # misses the segment's end
    ]
    for _ in range(60):
        angle = float(rng.uniform(-np.pi, np.pi))
        px, py, ax, ay, bx, by = (float(v) for v in rng.uniform(-5, 5, 6))
        cases.append((px, py, float(np.cos(angle)), float(np.sin(angle)), ax, ay, bx, by))
    check_cases(label, student, reference, cases, atol=1e-7)
