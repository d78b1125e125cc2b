"""Chapter 01 exercises: Frenet coordinates, progress across the start line, a lidar beam."""
import numpy as np

from racelab.course.grading import check_cases

CHAPTER = 1
SQUARE = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])


def _random_loop(rng, n):
    """A star-shaped closed polyline with uneven point spacing."""
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    radii = rng.uniform(4.0, 6.0, n)
    return np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])


def _wrap_s(args, result):
    """(s, d) with s taken modulo the lap length: s = L and s = 0 are the same place."""
    xy = args[0]
    s, d = result
    length = float(np.hypot(*np.diff(np.vstack([xy, xy[:1]]), axis=0).T).sum())
    s = float(s) % length
    return (0.0 if length - s < 1e-7 else s), float(d)


def test_1_1_frenet_coordinates(solution, rng):
    answer = solution("frenet_coordinates")
    cases = [(SQUARE, 1.0, 0.5), (SQUARE, 1.0, -0.5), (SQUARE, 4.5, 2.0), (SQUARE, 2.0, 3.0), (SQUARE, 0.0, 0.0)]
    # Boundaries: on a vertex, on the closing segment, outside a corner, and a tie (the first segment wins).
    cases += [(SQUARE, 4.0, 4.0), (SQUARE, 0.0, 2.5), (SQUARE, 5.0, -1.0), (SQUARE, 2.0, 2.0), (SQUARE, 1.0, 1.0)]
    for _ in range(40):
        loop = _random_loop(rng, int(rng.integers(8, 40)))
        x, y = rng.uniform(-5, 5, 2)
        cases.append((loop, float(x), float(y)))
    check_cases(answer, cases, atol=1e-7, normalise=_wrap_s, known={"SQUARE": SQUARE}, time_limit=30.0)


def test_1_2_progress_delta(solution, rng):
    answer = solution("progress_delta")
    cases = [(10.0, 9.0, 100.0), (1.0, 99.0, 100.0), (99.0, 1.0, 100.0), (50.0, 50.0, 100.0), (0.0, 60.0, 100.0)]
    # Boundaries of [-L/2, L/2): exactly half a lap either way is -L/2, never +L/2 (exact in binary).
    cases += [(50.0, 0.0, 100.0), (0.0, 50.0, 100.0), (75.0, 25.0, 100.0), (0.0, 0.0, 100.0), (0.25, 0.75, 1.0)]
    for _ in range(10):
        length = 2.0 * float(rng.integers(5, 250))
        old = float(rng.integers(0, int(length)))
        cases.append(((old + length / 2) % length, old, length))
    for _ in range(60):
        length = float(rng.uniform(10, 500))
        old = float(rng.uniform(0, length))
        new = (old + float(rng.uniform(-0.4, 0.4)) * length) % length
        cases.append((new, old, length))
    check_cases(answer, cases, time_limit=20.0)


def _ray_at_an_end(rng):
    """A ray along an axis from integer (px, py) that meets a segment exactly at one of its ends (exact arithmetic)."""
    px, py = (float(v) for v in rng.integers(-5, 6, 2))
    ux, uy = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)][int(rng.integers(4))]
    t = float(rng.integers(0, 5))  # 0: the ray starts on the segment's end
    end = (px + t * ux, py + t * uy)
    other = (end[0] + float(rng.integers(1, 4)) * uy, end[1] + float(rng.integers(1, 4)) * ux)  # across the ray
    a, b = (end, other) if rng.random() < 0.5 else (other, end)
    return (px, py, ux, uy, *a, *b)


def test_1_3_ray_segment_distance(solution, rng):
    answer = solution("ray_segment_distance")
    cases = [
        (0.0, 0.0, 1.0, 0.0, 2.0, -1.0, 2.0, 1.0),  # straight ahead: 2 m
        (0.0, 0.0, -1.0, 0.0, 2.0, -1.0, 2.0, 1.0),  # behind: no hit
        (0.0, 0.0, 1.0, 0.0, 2.0, 1.0, 3.0, 1.0),  # parallel: no hit
        (0.0, 0.0, 0.0, 1.0, -1.0, 3.0, 1.0, 3.0),  # up: 3 m
        (0.0, 0.0, 1.0, 0.0, 2.0, 0.5, 2.0, 1.0),  # misses the segment's end
        # Boundaries: 0 <= s <= 1 and t >= 0 are closed, so the ends and the ray's origin count.
        (0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 2.0, 1.0),  # hits end a: 2 m
        (0.0, 0.0, 1.0, 0.0, 2.0, -1.0, 2.0, 0.0),  # hits end b: 2 m
        (0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 1.0),  # starts on the segment: 0 m
        (0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 3.0, 0.0),  # along the segment (parallel): no hit
    ]
    cases += [_ray_at_an_end(rng) for _ in range(20)]
    for _ in range(60):
        angle = float(rng.uniform(-np.pi, np.pi))
        px, py, ax, ay, bx, by = (float(v) for v in rng.uniform(-5, 5, 6))
        cases.append((px, py, float(np.cos(angle)), float(np.sin(angle)), ax, ay, bx, by))
    check_cases(answer, cases, atol=1e-7, time_limit=20.0)
