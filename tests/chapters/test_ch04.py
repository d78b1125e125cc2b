"""Chapter 04 exercises: DQN's TD target with terminal and truncated transitions, paper 003's ε schedule,
and the frame stack an agent from pixels sees."""
import numpy as np
import torch

from racelab.course.grading import check_cases

CHAPTER = 4


def _tensor(rng, shape, scale=1.0, mean=0.0):
    return torch.as_tensor(rng.normal(mean, scale, shape), dtype=torch.float32)


def test_4_2_td_target(solution, rng):
    answer = solution("td_target")
    r = torch.tensor([1.0, -0.5, 2.0])
    q = torch.tensor([[1.0, 5.0, -2.0], [3.0, 4.0, -1.0], [0.0, 0.0, 7.0]])
    zeros, ones = torch.zeros(3), torch.ones(3)
    cases = [(r, zeros, q, 0.95),  # the max over actions, per transition
             (r, torch.tensor([0.0, 1.0, 0.0]), q, 0.95),  # a terminal transition: y = r there
             (r, ones, q * 100, 0.99)]  # every one terminal: y = r, whatever Q says
    # Boundaries: every Q negative (the max is the least negative, not the largest |Q|); ties; gamma = 0
    # (y = r) and gamma = 1; one transition; one action. A truncated transition (the time limit, or paper
    # 003's early stop) is stored with d = 0: its target bootstraps from s' like any other step.
    cases += [(r, zeros, -q.abs() - 1, 0.95), (r, zeros, torch.full((3, 5), 2.0), 0.95), (r, zeros, q, 0.0),
              (r, torch.tensor([0.0, 1.0, 0.0]), q, 1.0), (torch.tensor([0.25]), torch.zeros(1), torch.tensor([[7.0, 6.0]]), 0.95),
              (r, zeros, q[:, :1], 0.5), (zeros, zeros, q, 0.95)]
    for _ in range(60):
        n, actions = int(rng.integers(1, 257)), int(rng.choice([1, 2, 3, 5, 12]))
        terminated = torch.as_tensor(rng.random(n) < rng.choice([0.0, 0.2, 1.0]), dtype=torch.float32)
        cases.append((_tensor(rng, n, rng.uniform(0.01, 10.0)), terminated,
                      _tensor(rng, (n, actions), rng.uniform(0.1, 100.0), rng.uniform(-100.0, 100.0)),
                      float(rng.choice([0.0, 0.9, 0.95, 0.99, 1.0, rng.uniform(0.8, 1.0)]))))
    check_cases(answer, cases, rtol=1e-5, atol=1e-5, time_limit=20.0)


def test_4_3_epsilon_at(solution, rng):
    answer = solution("epsilon_at")
    cases = [(0, 1.0, 0.05, 0.995), (1, 1.0, 0.05, 0.995), (100, 1.0, 0.05, 0.995)]
    # Boundaries: n at and around where the floor takes over (ln 0.05 / ln 0.995 = 597.6); far past it;
    # decay 1 (constant) and 0 (the floor from n = 1); a start below the floor; start = end.
    cases += [(597, 1.0, 0.05, 0.995), (598, 1.0, 0.05, 0.995), (599, 1.0, 0.05, 0.995), (10**6, 1.0, 0.05, 0.995),
              (50, 1.0, 0.05, 1.0), (0, 1.0, 0.05, 0.0), (1, 1.0, 0.05, 0.0), (3, 0.01, 0.05, 0.9),
              (10, 0.3, 0.3, 0.9), (10, 1.0, 0.0, 0.5)]
    for _ in range(80):
        start = float(rng.uniform(0.0, 1.0))
        cases.append((int(rng.integers(0, 3000)), start, float(rng.uniform(0.0, start)),
                      float(rng.choice([0.9, 0.99, 0.995, 0.999, rng.uniform(0.0, 1.0)]))))
    check_cases(answer, cases, rtol=1e-9, atol=1e-12, time_limit=20.0)


def _frames(rng, t, h, w):
    return rng.integers(0, 256, (t, h, w), dtype=np.uint8)


def test_4_1_stack_frames(solution, rng):
    answer = solution("stack_frames")
    ramp = np.arange(5, dtype=np.uint8).reshape(5, 1, 1) * np.ones((1, 2, 3), np.uint8)  # frame t is all t
    cases = [(ramp, 3), (ramp, 2), (_frames(rng, 6, 4, 4), 3)]
    # Boundaries: k = 1 (each frame alone); k longer than the episode (the first frame fills the start);
    # an episode of one frame (the reset's); k = episode length; paper 003's 96x96 frames.
    cases += [(ramp, 1), (ramp, 8), (ramp[:1], 3), (ramp, 5), (_frames(rng, 4, 96, 96), 3)]
    for _ in range(30):
        cases.append((_frames(rng, int(rng.integers(1, 40)), int(rng.integers(1, 12)), int(rng.integers(1, 12))),
                      int(rng.integers(1, 7))))
    check_cases(answer, cases, rtol=0.0, atol=0.0, time_limit=20.0)
