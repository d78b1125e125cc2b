"""Chapter 07 exercises: Dreamer's λ-return (eq. 6), the KL term of the world model's ELBO with
KL balancing and free nats, and one step of the RSSM (sequence model, prior and posterior)."""
import math

import numpy as np
import torch

from racelab.agents.rssm import RSSM, Latent
from racelab.course.grading import check_cases

CHAPTER = 7


def _tensor(rng, shape, scale=1.0, mean=0.0):
    return torch.as_tensor(rng.normal(mean, scale, shape), dtype=torch.float32)


def test_7_3_lambda_returns(solution, rng):
    answer = solution("lambda_returns")
    reward, next_value = torch.tensor([1.0, 2.0, 3.0]), torch.tensor([10.0, 20.0, 30.0])
    discount = torch.tensor([0.9, 0.9, 0.5])
    cases = [(reward, next_value, discount, 0.5),  # the README's worked example: 14.095, 19.1, 18.0
             (reward, next_value, discount, 0.0),  # λ = 0: one-step targets r_t + d_t·v(s_{t+1})
             (reward, next_value, discount, 1.0)]  # λ = 1: discounted rewards plus the discounted v(s_H)
    # Boundaries: a horizon of one step (R_0 = r_0 + d_0·v(s_1) whatever λ); a terminal step inside the
    # horizon (d_t = 0 cuts everything after it); d = 0 everywhere; a batch of columns (H, N); (H, N, 1).
    cases += [(torch.tensor([2.0]), torch.tensor([5.0]), torch.tensor([0.99]), 0.95),
              (reward, next_value, torch.tensor([0.99, 0.0, 0.99]), 0.95),
              (reward, next_value, torch.zeros(3), 0.7),
              (reward[:, None].repeat(1, 4), next_value[:, None].repeat(1, 4), discount[:, None].repeat(1, 4), 0.95)]
    for _ in range(50):
        shape = (int(rng.integers(1, 20)),) + tuple(int(n) for n in rng.integers(1, 40, int(rng.integers(0, 3))))
        continues = torch.as_tensor(rng.random(shape) < rng.choice([1.0, 0.95, 0.5]), dtype=torch.float32)
        gamma = float(rng.choice([0.99, 0.9, 1.0, 0.0]))
        cases.append((_tensor(rng, shape, rng.uniform(0.01, 5.0)), _tensor(rng, shape, rng.uniform(0.1, 50.0)),
                      gamma * continues, float(rng.choice([0.0, 0.5, 0.95, 1.0, rng.uniform(0.0, 1.0)]))))
    check_cases(answer, cases, rtol=1e-5, atol=1e-5, time_limit=20.0)


STD_ONE = math.log(math.expm1(0.9))  # raw std whose softplus + 0.1 is 1


def _gaussian_stats(rng, n, stoch):
    return torch.cat([_tensor(rng, (n, stoch), rng.choice([0.1, 1.0, 3.0])), _tensor(rng, (n, stoch))], -1)


def test_7_2_kl_loss(solution, rng):
    answer = solution("kl_loss")
    gaussian, categorical = Latent(1, 0), Latent(2, 3)
    same = torch.tensor([[0.0, STD_ONE]])
    apart = torch.tensor([[3.0, STD_ONE]])  # unit Gaussians 3 apart: KL = 3²/2 = 4.5 nats
    cases = [(gaussian, apart, same, 0.8, 0.0),  # no free nats: α·4.5 + (1 − α)·4.5 = 4.5
             (gaussian, apart, same, 0.8, 3.0),  # 4.5 > 3 free nats: still 4.5
             (gaussian, same, same, 0.8, 3.0)]  # KL 0 below 3 free nats: the term is 3, the KL 0
    # Boundaries: KL exactly at the free nats; α = 0.5 (Dreamer V1's plain KL) and α = 0 or 1; steps on
    # both sides of F in one batch (each step clipped on its own, then the mean: not the mean clipped);
    # categorical latents (unimix); a batch of sequences (B, T, ·).
    cases += [(gaussian, apart, same, 0.5, 4.5), (gaussian, apart, same, 1.0, 1.0), (gaussian, apart, same, 0.0, 1.0),
              (gaussian, torch.cat([apart, same]), torch.cat([same, same]), 0.8, 3.0),
              (categorical, torch.tensor([[2.0, 0.0, -1.0, 0.5, 0.5, 0.5]]), torch.zeros(1, 6), 0.8, 0.1)]
    edges = len(cases)
    for _ in range(40):
        if rng.random() < 0.6:
            stoch = int(rng.integers(1, 31))
            latent = Latent(stoch, 0)
            n = int(rng.integers(1, 65))
            post, prior = _gaussian_stats(rng, n, stoch), _gaussian_stats(rng, n, stoch)
        else:
            stoch, classes = int(rng.integers(1, 9)), int(rng.integers(2, 9))
            latent = Latent(stoch, classes)
            shape = (int(rng.integers(1, 9)), int(rng.integers(1, 9)), stoch * classes)
            post, prior = _tensor(rng, shape, rng.choice([0.5, 2.0])), _tensor(rng, shape, rng.choice([0.5, 2.0]))
        cases.append((latent, post, prior, float(rng.choice([0.5, 0.8, rng.uniform(0.0, 1.0)])),
                      float(rng.choice([0.0, 1.0, 3.0, rng.uniform(0.0, 10.0)]))))
    check_cases(answer, cases, rtol=1e-5, atol=1e-5, time_limit=20.0)
    # The balance and the stop-gradients show only in the gradients (swapped weights give the same value).
    # On the random cases only: at a hand-made KL exactly at the free nats, max and clamp differ in their
    # gradient, and neither is wrong.
    check_cases(answer, cases[edges:], rtol=1e-5, atol=1e-5, time_limit=20.0, gradients=("post", "prior"))


def _rssm(rng, embed, act, deter, stoch, classes, hidden):
    seed = int(rng.integers(0, 2**31))
    torch.manual_seed(seed)
    rssm = RSSM(embed, act, deter, stoch, classes, hidden)
    rssm.rebuild = f"racelab.course.notebook.rssm_with_seed({seed}, {embed}, {act}, {deter}, {stoch}, {classes}, {hidden})"  # how a failure prints it
    return rssm


def test_7_1_rssm_step(solution, rng):
    answer = solution("rssm_step")
    cases = []
    # Boundaries: the zero state and zero action of an episode's first step; one sample; categorical
    # latents; a batch; a deterministic state larger than the hidden layer.
    for embed, act, deter, stoch, classes, hidden, batch, zero in ((6, 2, 5, 3, 0, 4, 1, True), (6, 2, 5, 3, 0, 4, 3, False),
                                                                   (4, 1, 8, 2, 3, 6, 2, False),
                                                                   (8, 2, 16, 4, 0, 8, 7, True)):
        rssm = _rssm(rng, embed, act, deter, stoch, classes, hidden)
        h, z = (torch.zeros(batch, deter), torch.zeros(batch, rssm.latent.size)) if zero else (
            _tensor(rng, (batch, deter)), _tensor(rng, (batch, rssm.latent.size)))
        cases.append((rssm, h, z, torch.zeros(batch, act) if zero else _tensor(rng, (batch, act)),
                      _tensor(rng, (batch, embed))))
    for _ in range(25):
        embed, act, deter, stoch = (int(rng.integers(1, n)) for n in (17, 4, 33, 9))
        classes, hidden, batch = int(rng.choice([0, 0, 2, 4])), int(rng.integers(2, 17)), int(rng.integers(1, 33))
        rssm = _rssm(rng, embed, act, deter, stoch, classes, hidden)
        cases.append((rssm, _tensor(rng, (batch, deter)), _tensor(rng, (batch, rssm.latent.size)),
                      torch.as_tensor(np.clip(rng.normal(0, 1, (batch, act)), -1, 1), dtype=torch.float32),
                      _tensor(rng, (batch, embed))))
    check_cases(answer, cases, rtol=1e-5, atol=1e-6, time_limit=20.0)
