"""SAC(λ) (paper 000): the augmented critic of eq. (4), the PU objective of eq. (5), the adaptive prior."""
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from racelab.agents.common import AGENT, DEMO, PROMOTED
from racelab.agents.sac import SAC, SACLambda, adaptive_prior, augmented_critic_target, pu_objective

OBS, ACT = gym.spaces.Box(-8, 8, (3,)), gym.spaces.Box(-2, 2, (1,))


def make(demos, tiny_config, **kw):
    torch.manual_seed(0)
    return SAC(OBS, ACT, tiny_config(variant="sac_lambda", **kw), demonstrations=demos, seed=0)


def random_obs(n=64, seed=0):
    return torch.as_tensor(np.random.default_rng(seed).normal(size=(n, 3)), dtype=torch.float32)


def test_augmented_q_differs_from_q_and_varies_with_obs_and_action(demos, tiny_config):
    agent = make(demos, tiny_config, lam=1.0)
    obs = random_obs()
    with torch.no_grad():
        action, logp = agent.actor(obs)
        q = torch.min(agent.q1(obs, action), agent.q2(obs, action))
        term = agent.augmented_q(q, obs, action, logp) - q
        other = torch.full_like(action, -0.9)  # same observations, another action
        term_other = agent.augmented_q(q, obs, other, agent.actor.log_prob(obs, other)) - q
    assert (term > 0).all()  # −λ·log(1 − D) > 0 since 0 < D < 1
    assert term.std() > 1e-3  # varies across (o, a): not a constant (e.g. a clamp with min > max)
    assert (term - term_other).abs().max() > 1e-3  # depends on the action at fixed o
    with torch.no_grad():  # and equals −λ·log(1 − sigmoid(U)) computed the long way
        d = torch.sigmoid(agent.disc(obs, action, logp))
    torch.testing.assert_close(term, -1.0 * torch.log(1 - d), rtol=1e-4, atol=1e-5)


def test_plain_sac_has_no_augmentation(tiny_config):
    agent = SAC(OBS, ACT, tiny_config())
    q = torch.randn(8)
    assert not isinstance(agent, SACLambda) and not hasattr(agent, "disc")
    assert torch.equal(agent.augmented_q(q, random_obs(8), torch.zeros(8, 1), torch.zeros(8)), q)


def actor_grads(agent, obs, lam):
    agent.config.lam = lam
    torch.manual_seed(1)  # the same reparameterisation noise for every λ
    loss, _, _ = agent.actor_loss(obs)
    return torch.cat([g.flatten() for g in torch.autograd.grad(loss, list(agent.actor.parameters()))])


def test_discriminator_term_sends_gradient_to_the_actor(demos, tiny_config):
    agent = make(demos, tiny_config)
    obs = random_obs()
    # The term alone: d/dθ of E[−λ·log(1 − D(o, â_θ, log π_θ(â_θ|o)))] must not vanish.
    action, logp = agent.actor(obs)
    term = agent.augmented_q(torch.zeros(len(obs)), obs, action, logp).mean()
    grads = torch.autograd.grad(term, list(agent.actor.parameters()))
    assert sum(g.abs().sum() for g in grads) > 1e-4
    # The full actor loss: a large λ changes the actor's gradient, λ = 0 gives plain SAC's.
    g0, g_big = actor_grads(agent, obs, 0.0), actor_grads(agent, obs, 50.0)
    assert (g_big - g0).norm() > 0.1 * g0.norm()
    assert torch.equal(actor_grads(agent, obs, 0.0), g0)


def test_critic_target_and_loss_use_the_augmented_q(demos, tiny_config):
    agent = make(demos, tiny_config, lam=5.0, gamma=0.9)
    batch = agent.buffer.sample(64, "positive")  # demonstration transitions
    batch["terminated"][:10] = 1.0
    torch.manual_seed(2)
    y = agent.critic_target(batch)
    torch.manual_seed(2)  # the same â' ~ π(·|o'), computed the long way
    with torch.no_grad():
        o2 = batch["next_obs"]
        a2, lp2 = agent.actor(o2)
        q2 = torch.min(agent.q1_target(o2, a2), agent.q2_target(o2, a2))
        d2 = torch.sigmoid(agent.disc(o2, a2, lp2))
        soft_q = q2 - 5.0 * torch.log(1 - d2) - agent.alpha * lp2
        expected = batch["reward"] + 0.9 * (1 - batch["terminated"]) * soft_q
        o, a = batch["obs"], batch["action"]
        d = torch.sigmoid(agent.disc(o, a, agent.actor.log_prob(o, a)))
        q_tilde = [q(o, a) - 5.0 * torch.log(1 - d) for q in (agent.q1, agent.q2)]
    torch.testing.assert_close(y, expected, rtol=1e-4, atol=1e-4)
    assert (y[:10] == batch["reward"][:10]).all()  # no bootstrapping from terminal states
    torch.manual_seed(2)
    loss, _ = agent.critic_loss(batch)
    hand = sum(((qt - expected) ** 2).mean() for qt in q_tilde)
    assert loss.item() == pytest.approx(hand.item(), rel=1e-4)


def test_update_moves_targets_by_polyak_and_learns_alpha(demos, tiny_config):
    agent = make(demos, tiny_config, polyak=0.9, disc_every=3)
    for i in range(50):
        agent.buffer.add(np.random.default_rng(i).normal(size=3), [0.1], -1.0, np.zeros(3), False, 0)
    alpha = agent.alpha.item()
    infos = [agent.update(*agent.sample_batches()) for _ in range(4)]
    assert ["loss_disc" in i for i in infos] == [True, False, False, True]  # a D step every 3rd update
    assert agent.alpha.item() != alpha
    # one more step: φ̄ ← 0.9·φ̄ + 0.1·φ
    before = [p.clone() for p in agent.q1_target.parameters()]
    agent.update(*agent.sample_batches())
    for old, new, online in zip(before, agent.q1_target.parameters(), agent.q1.parameters()):
        torch.testing.assert_close(new, 0.9 * old + 0.1 * online)
    fixed = make(demos, tiny_config, autotune=False, alpha=0.05)
    fixed.buffer.add(np.zeros(3), [0.1], -1.0, np.zeros(3), False, 0)
    fixed.update(*fixed.sample_batches())
    assert fixed.alpha.item() == pytest.approx(0.05)


def log_sigmoid(u):
    return math.log(1 / (1 + math.exp(-u)))


def test_pu_objective_matches_a_hand_computation_of_eq5():
    pos, unl, eta = [0.5, -1.0], [2.0, 0.0, -0.3], 0.3
    # eq. (5): η·E_D[log D] + E_B[log(1 − D)] − η·E_D[log(1 − D)], with log(1 − sigmoid(u)) = log sigmoid(−u)
    hand = (eta * (log_sigmoid(0.5) + log_sigmoid(-1.0)) / 2
            + (log_sigmoid(-2.0) + log_sigmoid(0.0) + log_sigmoid(0.3)) / 3
            - eta * (log_sigmoid(-0.5) + log_sigmoid(1.0)) / 2)
    value = pu_objective(torch.tensor(pos), torch.tensor(unl), eta)
    assert value.item() == pytest.approx(hand, abs=1e-6)
    # by hand: D = 0.62246, 0.26894 on the positives; 1 − D = 0.11920, 0.5, 0.57444 on the unlabeled;
    # 0.3·(−0.47408 − 1.31326)/2 + (−2.12693 − 0.69315 − 0.55436)/3 − 0.3·(−0.97408 − 0.31326)/2
    assert value.item() == pytest.approx(-0.268101 - 1.124810 + 0.193101, abs=2e-6)


def test_pu_nonnegative_option_clamps_only_a_positive_negative_class_part():
    pos, unl, eta = torch.tensor([1.0, 2.0]), torch.tensor([-5.0, -6.0]), 0.5
    negative_part = (log_sigmoid(5.0) + log_sigmoid(6.0)) / 2 - eta * (log_sigmoid(-1.0) + log_sigmoid(-2.0)) / 2
    positive_part = eta * (log_sigmoid(1.0) + log_sigmoid(2.0)) / 2
    assert negative_part > 0
    assert pu_objective(pos, unl, eta).item() == pytest.approx(positive_part + negative_part, abs=1e-6)
    assert pu_objective(pos, unl, eta, nonnegative=True).item() == pytest.approx(positive_part, abs=1e-6)
    small = torch.tensor([0.5]), torch.tensor([0.2])  # negative part < 0: both forms agree
    assert pu_objective(*small, 0.3).item() == pytest.approx(pu_objective(*small, 0.3, nonnegative=True).item())


def test_discriminator_loss_is_minus_eq5_on_its_logits(demos, tiny_config):
    agent = make(demos, tiny_config, eta=0.4)
    for i in range(50):
        agent.buffer.add(np.random.default_rng(i).normal(size=3), [0.1], 0.0, np.zeros(3), False, 0)
    batch, positives = agent.sample_batches()
    with torch.no_grad():
        lp = agent.actor.log_prob(positives["obs"], positives["action"])
        lu = agent.actor.log_prob(batch["obs"], batch["action"])
        expected = -pu_objective(agent.disc(positives["obs"], positives["action"], lp),
                                 agent.disc(batch["obs"], batch["action"], lu), 0.4)
    assert agent.discriminator_loss(batch, positives).item() == pytest.approx(expected.item(), rel=1e-6)


def test_discriminator_step_raises_eq5(demos, tiny_config):
    agent = make(demos, tiny_config, lr_disc=1e-3, adaptive_prior=False)
    for i in range(200):
        agent.buffer.add(np.random.default_rng(i).normal(size=3) * 3, [-0.8], 0.0, np.zeros(3), False, 0)
    batch, positives = agent.buffer.sample(128, "main"), agent.buffer.sample(128, "positive")
    before = -agent.discriminator_loss(batch, positives).item()
    for _ in range(30):
        agent.update(batch, positives)
    assert -agent.discriminator_loss(batch, positives).item() > before + 0.05


def add_episode(buffer, episode, n, marker):
    return [buffer.add(np.full(3, marker), [0.0], 0.0, np.zeros(3), False, episode) for _ in range(n)]


def test_adaptive_prior_promotes_fast_episodes_and_recomputes_eta(tiny_config):
    demos = {"obs": np.zeros((30, 3)), "action": np.zeros((30, 1)), "reward": np.zeros(30),
             "next_obs": np.zeros((30, 3)), "terminated": np.zeros(30, bool), "truncated": np.zeros(30, bool), "episode_id": np.repeat([0, 1, 2], 10),
             "episode_lap_time": np.array([20.0, 30.0, np.nan])}
    agent = SAC(OBS, ACT, tiny_config(variant="sac_lambda", eta=0.5), demonstrations=demos, seed=0)
    assert agent.lap_time_threshold == 25.0  # the demonstrations' mean lap time, NaN ignored
    slots = {e: add_episode(agent.buffer, e, n, marker=e + 1) for e, n in ((0, 10), (1, 5), (2, 7), (3, 8))}
    assert agent.end_episode(0, 24.0) == 10  # faster than 25 s: promoted
    assert agent.end_episode(1, 26.0) == 0  # slower
    assert agent.end_episode(2, None) == 0  # no lap completed
    assert agent.end_episode(3, 25.0) == 0  # not faster: equal
    labels = agent.buffer.label
    assert (labels[slots[0]] == PROMOTED).all() and (labels[slots[1] + slots[2] + slots[3]] == AGENT).all()
    assert (labels[:30] == DEMO).all()

    assert agent.eta == 0.5  # the initial prior until the first update
    agent.update(*agent.sample_batches())  # Algorithm 1: η is recomputed after each gradient step
    assert agent.eta == pytest.approx((30 + 10) / (30 + 30))
    # the positive batches now come from the demonstrations and episode 0 only
    markers = agent.buffer.sample(2000, "positive")["obs"][:, 0]
    assert set(markers.tolist()) == {0.0, 1.0}
    # the pure function of Sec. IV-B (exercise 8.3) says the same of these four episodes
    promoted, eta = adaptive_prior([24.0, 26.0, None, 25.0], [10, 5, 7, 8], agent.lap_time_threshold, n_demo=30)
    assert promoted.tolist() == [True, False, False, False] and eta == agent.eta


def test_fixed_prior_and_no_promotion_without_adaptive_prior(demos, tiny_config):
    agent = make(demos, tiny_config, eta=0.3, adaptive_prior=False)
    add_episode(agent.buffer, 0, 20, marker=1.0)
    assert agent.end_episode(0, 1.0) == 0
    agent.update(*agent.sample_batches())
    assert agent.eta == 0.3


def test_custom_lap_time_threshold(demos, tiny_config):
    agent = make(demos, tiny_config, lap_time_threshold=10.0)
    add_episode(agent.buffer, 0, 5, marker=1.0)
    add_episode(agent.buffer, 1, 5, marker=2.0)
    assert agent.lap_time_threshold == 10.0
    assert agent.end_episode(0, 12.0) == 0 and agent.end_episode(1, 9.5) == 5


def test_augmented_target_stays_finite_where_log_of_one_minus_d_overflows():
    """With a confident discriminator (U = 200, D = 1 in float32) log(1 − D) is −inf; the softplus
    form of eq. (4) gives Q̃ = Q + λ·U instead."""
    one = torch.ones(1)
    assert torch.isinf(torch.log(1 - torch.sigmoid(torch.tensor(200.0))))
    y = augmented_critic_target(0 * one, 0 * one, one, 2 * one, 200 * one, 0 * one, gamma=0.5, alpha=0.0, lam=0.1)
    assert y.item() == pytest.approx(0.5 * (1.0 + 0.1 * 200.0))


def test_normalized_discriminator_reads_observations_standardised_by_the_demonstrations(demos, tiny_config, tmp_path):
    agent = make(demos, tiny_config, disc_normalize=True)
    obs = np.asarray(demos["obs"], np.float32)
    torch.testing.assert_close(agent.disc.obs_mean, torch.as_tensor(obs.mean(0)))
    x, a, logp = random_obs(8), torch.zeros(8, 1), torch.zeros(8)
    standardised = (x - agent.disc.obs_mean) / agent.disc.obs_std
    with torch.no_grad():
        expected = agent.disc.net(torch.cat([standardised, a, logp.unsqueeze(-1)], -1)).squeeze(-1)
        torch.testing.assert_close(agent.disc(x, a, logp), expected)
    agent.save(tmp_path / "m.pt")
    loaded = SAC.load(tmp_path / "m.pt")  # the statistics travel with the weights
    torch.testing.assert_close(loaded.disc.obs_std, agent.disc.obs_std)
    assert not hasattr(make(demos, tiny_config).disc, "obs_mean")  # eq. (5) as written reads raw observations


def test_bounded_log_pi_input_stays_within_the_bound_and_keeps_its_order(demos, tiny_config):
    from racelab.agents.sac import LOGP_BOUND

    agent = make(demos, tiny_config, disc_logp="bounded")
    raw = make(demos, tiny_config)
    x, a = random_obs(3), torch.zeros(3, 1)
    logp = torch.tensor([-6e6, -3.0, 2.0])
    with torch.no_grad():
        squashed = LOGP_BOUND * torch.tanh(logp / LOGP_BOUND)
        assert squashed.abs().max() <= LOGP_BOUND and squashed[0] < squashed[1] < squashed[2]
        expected = agent.disc.net(torch.cat([x, a, squashed.unsqueeze(-1)], -1)).squeeze(-1)
        torch.testing.assert_close(agent.disc(x, a, logp), expected)
        assert raw.disc(x, a, logp)[0].abs() > 1e3  # the raw input swamps the logit
