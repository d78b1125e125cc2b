"""TD3 on Pendulum-v1: its three fixes as functions, the delayed update, learning, determinism,
resuming and checkpoints."""
import copy
import csv

import gymnasium as gym
import numpy as np
import pytest
import torch

from racelab.agents.common import evaluate, exploration_action
from racelab.agents.td3 import (LOSS_COLUMNS, TD3, TD3Config, clipped_double_q_target,
                                smoothed_target_action, train)

TINY = dict(hidden=(32, 32), batch_size=64, learning_starts=100)
OBS, ACT = gym.spaces.Box(-8, 8, (3,)), gym.spaces.Box(-2, 2, (1,))


def filled(agent, n=200, seed=0):
    rng = np.random.default_rng(seed)
    for i in range(n):
        agent.buffer.add(rng.normal(size=3), rng.uniform(-1, 1, 1), rng.normal(), rng.normal(size=3), i % 50 == 49, i)
    return agent


def parameters(net):
    return [p.detach().clone() for p in net.parameters()]


def same(a, b):
    return all(torch.equal(x, y) for x, y in zip(a, b))


def test_clipped_double_q_target_takes_the_smaller_critic_and_stops_at_terminal_states():
    reward, q1, q2 = torch.tensor([1.0, 1.0, -2.0]), torch.tensor([5.0, 3.0, 10.0]), torch.tensor([4.0, 7.0, 10.0])
    y = clipped_double_q_target(reward, torch.tensor([0.0, 0.0, 1.0]), q1, q2, gamma=0.5)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.5 * 4.0, 1.0 + 0.5 * 3.0, -2.0]))


def test_target_smoothing_clips_the_noise_then_the_action():
    mu = torch.tensor([0.0, 0.9, -0.2, 0.0])
    noise = torch.tensor([0.3, 0.4, -2.0, -0.1])
    torch.testing.assert_close(smoothed_target_action(mu, noise, noise_clip=0.5), torch.tensor([0.3, 1.0, -0.7, -0.1]))
    torch.testing.assert_close(smoothed_target_action(mu, noise, noise_clip=0.0), mu)


def test_exploration_noise_has_the_given_spread_and_stays_in_the_box():
    rng = np.random.default_rng(0)
    samples = np.array([exploration_action(np.zeros(2, np.float32), 0.1, rng) for _ in range(4000)])
    assert abs(samples.std() - 0.1) < 0.005 and abs(samples.mean()) < 0.005
    edge = np.array([exploration_action(np.ones(2, np.float32), 0.5, rng) for _ in range(200)])
    assert edge.max() == 1.0 and edge.min() < 0.5
    a = np.array([0.3, -0.2], np.float32)
    assert exploration_action(a, 0.0, rng) is a  # σ = 0: the deterministic action, no draw


def test_the_actor_and_the_targets_move_only_every_policy_delay_critic_steps():
    agent = filled(TD3(OBS, ACT, TD3Config(**TINY, policy_delay=3), seed=0))
    actor, targets = parameters(agent.actor), [parameters(n) for n in (agent.actor_target, agent.q1_target)]
    critic = parameters(agent.q1)
    infos = []
    for step in range(1, 4):
        infos.append(agent.update(*agent.sample_batches()))
        moved = step == 3
        assert same(actor, parameters(agent.actor)) != moved
        assert same(targets[0], parameters(agent.actor_target)) != moved
        assert same(targets[1], parameters(agent.q1_target)) != moved
    assert not same(critic, parameters(agent.q1))  # the critics step every time
    assert ["loss_pi" in info for info in infos] == [False, False, True]
    assert all(set(info) >= {"loss_q", "q_mean"} for info in infos) and agent.n_updates == 3


def test_the_actor_step_writes_no_gradient_into_the_critics():
    agent = filled(TD3(OBS, ACT, TD3Config(**TINY, policy_delay=1), seed=0))
    batch, _ = agent.sample_batches()
    alone = copy.deepcopy(agent)
    torch.manual_seed(0)
    agent.update(batch)
    torch.manual_seed(0)
    loss, _ = alone.critic_loss(batch)
    alone.critic_opt.zero_grad()
    loss.backward()
    for net in ("q1", "q2"):
        for p, q in zip(getattr(agent, net).parameters(), getattr(alone, net).parameters()):
            assert torch.equal(p.grad, q.grad)
    assert all(p.grad is not None for p in agent.actor.parameters())


def test_the_preactivation_penalty_adds_w_times_the_mean_square_of_u_to_the_actor_loss():
    obs = torch.randn(16, 3)
    plain = TD3(OBS, ACT, TD3Config(**TINY), seed=0)
    penalised = TD3(OBS, ACT, TD3Config(**TINY, preactivation_penalty=0.5), seed=0)
    penalised.actor.load_state_dict(plain.actor.state_dict())
    penalised.q1.load_state_dict(plain.q1.state_dict())
    u = plain.actor.preactivation(obs)
    torch.testing.assert_close(penalised.actor_loss(obs), plain.actor_loss(obs) + 0.5 * u.pow(2).mean())
    torch.testing.assert_close(plain.actor(obs), torch.tanh(u))
    penalised.config.preactivation_free = 0.3
    torch.testing.assert_close(penalised.actor_loss(obs),
                               plain.actor_loss(obs) + 0.5 * (u.abs() - 0.3).clamp(min=0).pow(2).mean())


def test_polyak_averaging_moves_each_target_weight_by_one_minus_rho():
    agent = filled(TD3(OBS, ACT, TD3Config(**TINY, policy_delay=1, polyak=0.9), seed=0))
    before = parameters(agent.q1_target)
    agent.update(*agent.sample_batches())
    for old, new, online in zip(before, agent.q1_target.parameters(), agent.q1.parameters()):
        torch.testing.assert_close(new, 0.9 * old + 0.1 * online.detach())


def test_td3_learns_pendulum_a_little():
    # With these settings 3,000 steps gave an evaluation return of -181 (seed 0); a random policy: about -1250.
    config = TD3Config(hidden=(64, 64), batch_size=128, learning_starts=250, gamma=0.95, lr_actor=3e-3,
                       lr_critic=3e-3, gradient_steps=2)
    agent, history = train(gym.make("Pendulum-v1"), config, total_steps=3000, seed=0, progress=False)
    returns = evaluate(lambda o: agent.act(o), gym.make("Pendulum-v1"), episodes=5, seed=1000)
    assert np.mean(returns) > -700, returns
    assert len(history) == 15


def test_a_run_crashed_part_way_and_resumed_equals_the_uninterrupted_run(tmp_path):
    common = dict(config=TD3Config(**{**TINY, "learning_starts": 150}), total_steps=800, seed=5, progress=False,
                  resume_every=200)
    whole, _ = train(gym.make("Pendulum-v1"), log_csv=tmp_path / "whole" / "log.csv",
                     resume_file=tmp_path / "whole" / "resume.pt", **common)

    def crash_at_step_600(agent, row):
        if row["env_step"] == 600:
            raise RuntimeError("crash")
    with pytest.raises(RuntimeError):
        train(gym.make("Pendulum-v1"), log_csv=tmp_path / "cut" / "log.csv", resume_file=tmp_path / "cut" / "resume.pt",
              callback=crash_at_step_600, **common)
    resumed, _ = train(gym.make("Pendulum-v1"), log_csv=tmp_path / "cut" / "log.csv",
                       resume_file=tmp_path / "cut" / "resume.pt", **common)
    for name in ("log.csv", "losses.csv"):
        rows = [[{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(open(tmp_path / d / name))]
                for d in ("whole", "cut")]
        assert rows[0] == rows[1] and len(rows[0]) == 4
    assert (tmp_path / "cut" / "losses.csv").read_text().splitlines()[0] == ",".join(LOSS_COLUMNS)
    for net in TD3.NETWORKS:
        assert same(parameters(getattr(whole, net)), parameters(getattr(resumed, net)))
    assert whole.n_updates == resumed.n_updates == 650


def test_an_evaluation_only_checkpoint_acts_the_same_without_the_optimisers_and_targets(tmp_path, save_tampered):
    agent = filled(TD3(OBS, ACT, TD3Config(**TINY), seed=0))
    for _ in range(4):
        agent.update(*agent.sample_batches())
    full = agent.save(tmp_path / "full.pt", metadata={"env": "Pendulum-v1"})
    slim = agent.save(tmp_path / "slim.pt", metadata={"env": "Pendulum-v1"}, evaluation_only=True)
    ckpt = torch.load(slim, weights_only=True)
    assert ckpt["evaluation_only"] and set(ckpt["state_dicts"]) == {"actor", "q1", "q2"}
    assert slim.stat().st_size < 0.3 * full.stat().st_size
    loaded = TD3.load(slim)
    for o in np.random.default_rng(1).normal(size=(5, 3)).astype(np.float32):
        np.testing.assert_array_equal(agent.act(o), loaded.act(o))
    assert not same(parameters(agent.q1), parameters(agent.q1_target))  # the trained target trails q1...
    for target, online in TD3.TARGETS.items():  # ...the loaded one starts from it
        assert same(parameters(getattr(loaded, target)), parameters(getattr(loaded, online)))
        assert same(parameters(getattr(loaded, online)), parameters(getattr(agent, online)))
    # Only the optimisers and targets may be left out, and only by an evaluation-only checkpoint.
    del ckpt["state_dicts"]["q2"]
    save_tampered(ckpt, tmp_path / "no_q2.pt")
    with pytest.raises(ValueError, match="no_q2.pt is missing the key 'state_dicts.q2'"):
        TD3.load(tmp_path / "no_q2.pt")
    for left_out in ("critic_opt", "q1_target"):
        ckpt = torch.load(full, weights_only=True)
        del ckpt["state_dicts"][left_out]
        save_tampered(ckpt, tmp_path / "partial.pt")
        with pytest.raises(ValueError, match=f"partial.pt is missing the key 'state_dicts.{left_out}'"):
            TD3.load(tmp_path / "partial.pt")


def test_save_load_round_trip_and_bad_checkpoints(tmp_path, save_tampered):
    agent = filled(TD3(OBS, ACT, TD3Config(**TINY), seed=0))
    for _ in range(4):
        agent.update(*agent.sample_batches())
    path = agent.save(tmp_path / "td3.pt", metadata={"env": "Pendulum-v1"})
    loaded = TD3.load(path)
    for o in np.random.default_rng(1).normal(size=(5, 3)).astype(np.float32):
        np.testing.assert_array_equal(agent.act(o), loaded.act(o))
    assert loaded.config == agent.config and loaded.n_updates == 4 and loaded.metadata == {"env": "Pendulum-v1"}

    ckpt = torch.load(path, weights_only=True)
    ckpt["config"]["policy_delay"] = 0
    save_tampered(ckpt, tmp_path / "delay.pt")
    with pytest.raises(ValueError, match=r"delay.pt: config policy_delay = 0 is not a valid int within \[1, 10000\]"):
        TD3.load(tmp_path / "delay.pt")
    ckpt = torch.load(path, weights_only=True)
    ckpt["state_dicts"]["actor_target"]["net.0.weight"][0, 0] = float("nan")
    save_tampered(ckpt, tmp_path / "nan.pt")
    with pytest.raises(ValueError, match="nan.pt: actor_target.net.0.weight holds NaN"):
        TD3.load(tmp_path / "nan.pt")
    from racelab.agents.sac import SAC
    with pytest.raises(ValueError, match="holds a 'td3' checkpoint, expected 'sac'"):
        SAC.load(path)
