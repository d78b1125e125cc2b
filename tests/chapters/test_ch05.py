"""Chapter 05 exercises: generalized advantage estimation (GAE eq. 16, with the cut at every
episode end), PPO's clipped surrogate loss (eq. 7) and the curriculum's stage switch: the
convergence rule (8 of the last 10 episodes lapped) and the budget a stage may spend."""
import numpy as np
import torch

from racelab.course.grading import check_cases

CHAPTER = 5


def _rollout(rng, t, n, p_term=0.05, p_trunc=0.05):
    """Rewards, values, next values and episode-end flags of a (T, num_envs) rollout."""
    scale = rng.choice([0.1, 1.0, 10.0])
    terminated = rng.random((t, n)) < p_term
    truncated = (rng.random((t, n)) < p_trunc) & ~terminated
    return (rng.normal(0.0, scale, (t, n)).astype(np.float32), rng.normal(0.0, 5.0, (t, n)).astype(np.float32),
            rng.normal(0.0, 5.0, (t, n)).astype(np.float32), terminated, truncated)


def test_5_1_gae_advantages(solution, rng):
    answer = solution("gae_advantages")
    r, v = np.ones((4, 1), np.float32), np.zeros((4, 1), np.float32)
    nv = np.full((4, 1), 2.0, np.float32)
    no, at2 = np.zeros((4, 1), bool), np.array([[0], [0], [1], [0]], bool)
    cases = [(r, v, nv, no, no, 0.99, 0.95),  # no episode end: the sum runs to the rollout's end
             (r, v, nv, at2, no, 0.99, 0.95),  # terminated at t = 2: no bootstrap there, and no sum across it
             (r, v, nv, no, at2, 0.99, 0.95)]  # truncated at t = 2: bootstraps from V(s'_2), no sum across it
    # Boundaries: gamma = 0 (A = r - V); lambda = 0 (one-step TD errors); lambda = 1; one step; an end at the
    # last step; both flags on one step (terminated wins); two envs, ends at different steps.
    two = np.array([[0, 1], [0, 0], [1, 0]], bool)
    cases += [(r, v, nv, no, no, 0.0, 0.95), (r, v + 1, nv, no, no, 0.9, 0.0), (r, v, nv, no, no, 0.9, 1.0),
              (r[:1], v[:1] + 0.5, nv[:1], no[:1], no[:1], 0.99, 0.95),
              (r, v, nv, np.array([[0], [0], [0], [1]], bool), no, 0.99, 0.95),
              (r, v, nv, at2, at2, 0.99, 0.95),
              (np.arange(6, dtype=np.float32).reshape(3, 2), np.ones((3, 2), np.float32), np.full((3, 2), 3.0, np.float32),
               two, two[::-1].copy(), 0.99, 0.95)]
    for _ in range(60):
        t, n = int(rng.integers(1, 80)), int(rng.choice([1, 2, 4]))
        cases.append((*_rollout(rng, t, n, rng.choice([0.0, 0.05, 0.3]), rng.choice([0.0, 0.05, 0.3])),
                      float(rng.choice([0.0, 0.9, 0.99, 1.0])), float(rng.choice([0.0, 0.5, 0.95, 1.0]))))
    check_cases(answer, cases, rtol=1e-4, atol=1e-4, time_limit=20.0)


def test_5_2_clipped_surrogate_loss(solution, rng):
    answer = solution("clipped_surrogate_loss")
    plus, minus = torch.tensor([1.0, 2.0]), torch.tensor([-1.0, -2.0])
    cases = [(torch.tensor([1.05, 0.9]), plus, 0.2),  # inside the clip range: -mean(r A)
             (torch.tensor([1.5, 1.3]), plus, 0.2),  # A > 0, r above 1 + eps: clipped at 1 + eps
             (torch.tensor([0.5, 0.7]), plus, 0.2),  # A > 0, r below 1 - eps: not clipped (the min is r A)
             (torch.tensor([1.5, 1.3]), minus, 0.2),  # A < 0, r above 1 + eps: not clipped
             (torch.tensor([0.5, 0.7]), minus, 0.2)]  # A < 0, r below 1 - eps: clipped at 1 - eps
    # Boundaries: eps = 0; r exactly at 1 +/- eps; A = 0; one transition; a mixed batch.
    cases += [(torch.tensor([1.5, 0.5]), torch.tensor([1.0, -1.0]), 0.0), (torch.tensor([1.2, 0.8]), plus, 0.2),
              (torch.tensor([3.0, 0.1]), torch.zeros(2), 0.2), (torch.tensor([2.0]), torch.tensor([-3.0]), 0.1),
              (torch.tensor([0.5, 1.5, 0.5, 1.5]), torch.tensor([1.0, 1.0, -1.0, -1.0]), 0.3)]
    edges = len(cases)
    for _ in range(60):
        n = int(rng.integers(1, 257))
        ratio = torch.as_tensor(np.exp(rng.normal(0.0, rng.choice([0.05, 0.3, 1.0]), n)), dtype=torch.float32)
        advantages = torch.as_tensor(rng.normal(0.0, rng.choice([0.1, 1.0, 10.0]), n), dtype=torch.float32)
        cases.append((ratio, advantages, float(rng.choice([0.0, 0.1, 0.2, 0.3, rng.uniform(0.0, 1.0)]))))
    check_cases(answer, cases, rtol=1e-5, atol=1e-6, time_limit=20.0)
    # what the clip trains, on the random cases (at a ratio exactly on 1 ± ε, min and where differ in gradient)
    check_cases(answer, cases[edges:], rtol=1e-5, atol=1e-6, time_limit=20.0, gradients=("ratio",))


def test_5_3_stage_converged(solution, rng):
    answer = solution("stage_converged")
    cases = [([1] * 8 + [0] * 2, 0.8, 10), ([1] * 7 + [0] * 3, 0.8, 10),  # 8 of 10 advances, 7 does not
             ([1] * 9, 0.8, 10),  # fewer episodes than the window: not yet, however many lapped
             ([0] * 30 + [1] * 8 + [0] * 2, 0.8, 10), ([1] * 30 + [0] * 3 + [1] * 7, 0.8, 10)]  # only the last 10 count
    # Boundaries: no rule (None); a window of 1; a share of 1.0 (all) and 0.0 (any 10 episodes); no episodes;
    # exactly the window's length.
    cases += [([1] * 10, None, 10), ([0, 1], 1.0, 1), ([1, 0], 1.0, 1), ([1] * 9 + [0], 1.0, 10), ([1] * 10, 1.0, 10),
              ([0] * 10, 0.0, 10), ([], 0.8, 10), ([], 0.0, 1), ([1, 1, 0], 0.6, 3), ([1, 0, 0], 0.6, 3)]
    for _ in range(80):
        window = int(rng.integers(1, 21))
        laps = [int(x) for x in rng.random(int(rng.integers(0, 40))) < rng.uniform(0.3, 1.0)]
        share = None if rng.random() < 0.1 else float(rng.choice([0.5, 0.8, 0.9, 1.0, round(rng.uniform(0, 1), 2)]))
        cases.append((laps, share, window))
    check_cases(answer, cases, time_limit=20.0)


def test_5_4_stage_budget(solution, rng):
    answer = solution("stage_budget")
    cases = [(20_000, 0, [1.0, 1.0, 1.0, 1.0]), (20_000, 5_000, [1.0, 1.0, 1.0]),  # the paper curriculum's split
             (20_000, 9_971, [1.0, 1.0]),  # a stage that converged early left its steps to the next
             (20_000, 14_985, [1.0])]  # the last stage: all that is left
    # Boundaries: nothing left; more used than the total (0, never negative); unequal shares; Python's round()
    # of an exact half (to even); one stage of all.
    cases += [(20_000, 20_000, [1.0, 1.0]), (20_000, 21_000, [1.0, 1.0]), (20_000, 21_000, [1.0]),
              (12_000, 0, [2.0, 1.0]), (10, 0, [1.0, 3.0]), (5, 0, [1.0, 1.0]), (7, 0, [1.0, 1.0]), (20_000, 0, [1.0])]
    for _ in range(80):
        total = int(rng.integers(0, 100_000))
        used = int(rng.integers(0, total + 2_000))
        shares = [float(rng.choice([0.5, 1.0, 2.0, rng.uniform(0.1, 3.0)])) for _ in range(int(rng.integers(1, 7)))]
        cases.append((total, used, shares))
    check_cases(answer, cases, rtol=0.0, atol=0.0, time_limit=20.0)
