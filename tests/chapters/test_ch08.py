"""Chapter 08 exercises: the PU discriminator objective (eq. 5), the augmented critic target
(eq. 4 in SAC's soft target) and the adaptive prior (Sec. IV-B) of paper 000's SAC(λ)."""
import numpy as np
import torch

from racelab.course.grading import check_cases

CHAPTER = 8


def _tensor(rng, n, scale=1.0):
    return torch.as_tensor(rng.normal(0.0, scale, n), dtype=torch.float32)


def test_8_1_pu_objective(solution, rng):
    answer = solution("pu_objective")
    # All-positive-looking data: the negative-class part of eq. (5) is then negative, and the clamp matters.
    cases = [(torch.zeros(4), torch.zeros(6), 0.5, False), (torch.full((3,), 4.0), torch.full((5,), -4.0), 0.3, True),
             (torch.full((3,), -3.0), torch.full((5,), 3.0), 0.9, False),
             (torch.full((3,), -3.0), torch.full((5,), 3.0), 0.9, True)]
    # Boundaries: one sample in each batch; a negative part exactly 0 (eta = 1, the same logits) is kept.
    cases += [(torch.tensor([1.5]), torch.tensor([-0.5]), 0.5, True), (torch.tensor([0.7, -0.2]), torch.tensor([0.7, -0.2]), 1.0, True),
              (torch.tensor([0.7, -0.2]), torch.tensor([0.7, -0.2]), 1.0, False)]
    for _ in range(60):
        cases.append((_tensor(rng, int(rng.integers(1, 200)), rng.uniform(0.1, 8.0)),
                      _tensor(rng, int(rng.integers(1, 200)), rng.uniform(0.1, 8.0)),
                      float(rng.uniform(0.01, 0.99)), bool(rng.random() < 0.5)))
    check_cases(answer, cases, rtol=1e-5, atol=1e-6, time_limit=20.0)


def test_8_2_augmented_critic_target(solution, rng):
    answer = solution("augmented_critic_target")
    ones, zeros = torch.ones(3), torch.zeros(3)
    cases = [(ones, zeros, ones, 2 * ones, zeros, zeros, 0.99, 0.2, 0.1),  # Q̃ = min Q + λ log 2
             (ones, ones, ones, ones, zeros, zeros, 0.99, 0.2, 0.1),  # terminal: ỹ = r
             (ones, zeros, ones, 2 * ones, None, -ones, 0.9, 0.5, 1.0)]  # no discriminator: SAC's target
    # Boundaries: λ = 0 with a discriminator is SAC's target; α = 0; γ = 1; a tensor α (SAC learns it).
    cases += [(ones, zeros, 2 * ones, ones, 3 * ones, -ones, 0.99, 0.2, 0.0),
              (ones, zeros, 2 * ones, ones, -ones, -ones, 0.99, 0.0, 0.5),
              (ones, torch.tensor([0.0, 1.0, 0.0]), ones, 3 * ones, ones, ones, 1.0, 0.1, 0.1),
              (ones, zeros, ones, 2 * ones, zeros, -ones, 0.99, torch.tensor(0.3), 0.1)]
    for _ in range(60):
        n = int(rng.integers(1, 128))
        terminated = torch.as_tensor(rng.random(n) < 0.2, dtype=torch.float32)
        logit = None if rng.random() < 0.2 else _tensor(rng, n, 3.0)
        cases.append((_tensor(rng, n), terminated, _tensor(rng, n, 5.0), _tensor(rng, n, 5.0), logit,
                      _tensor(rng, n, 2.0), float(rng.uniform(0.9, 1.0)), float(rng.uniform(0.0, 1.0)),
                      float(rng.choice([0.0, 0.01, 0.1, 1.0, 20.0]))))
    check_cases(answer, cases, rtol=1e-5, atol=1e-5, time_limit=20.0)


def test_8_3_adaptive_prior(solution, rng):
    answer = solution("adaptive_prior")
    cases = [([np.nan, 20.0, 25.0], [1725, 800, 900], 22.07, 1000),  # one episode beats the demos
             ([None, np.nan], [1725, 1725], 22.07, 1000),  # nothing promoted: η = demos' share
             ([19.0, 18.0], [700, 650], None, 500),  # no threshold: nothing is promoted
             ([22.07], [800], 22.07, 100)]  # a tie does not beat the threshold
    # Boundaries: no agent episode yet (η = 1), no demonstrations, every episode promoted, an infinite lap time.
    cases += [([], [], 22.07, 1000), ([20.0, 30.0], [400, 600], 22.07, 0), ([1.0, 2.0], [10, 20], 22.07, 5),
              ([np.inf, 21.0], [300, 300], 22.07, 50)]
    for _ in range(60):
        n = int(rng.integers(1, 60))
        lap_times = [float(t) if rng.random() < 0.6 else np.nan for t in rng.uniform(15.0, 40.0, n)]
        cases.append((lap_times, [int(v) for v in rng.integers(100, 1726, n)], float(rng.uniform(18.0, 30.0)),
                      int(rng.integers(0, 40_000))))
    check_cases(answer, cases, time_limit=20.0)
