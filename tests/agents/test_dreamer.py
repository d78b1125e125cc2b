"""Dreamer and its world model: λ-returns, the KL term with free nats and balancing, the RSSM step,
imagination, the sequence replay, determinism, resuming, checkpoints."""
import csv
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from racelab.agents.dreamer import (LOSS_COLUMNS, Dreamer, DreamerConfig, SequenceReplay, discount_weights,
                                    lambda_returns, train)
from racelab.agents.rssm import RSSM, Latent, WorldModel, kl_loss, symexp, symlog

TINY = dict(deter=16, stoch=4, units=16, batch_size=4, batch_length=8, horizon=5, learning_starts=100,
            update_every=50, gradient_steps=2)


def tiny(**kw) -> DreamerConfig:
    return DreamerConfig(**{**TINY, **kw})


def weights(agent):
    return [t.clone() for name in Dreamer.NETWORKS for t in getattr(agent, name).state_dict().values()]


def rows(path):
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(open(path))]


# --- returns and weights ----------------------------------------------------------------------
def test_lambda_returns_match_hand_computed_values():
    reward = torch.tensor([1.0, 2.0, 3.0])
    next_value = torch.tensor([10.0, 20.0, 30.0])
    discount = torch.tensor([0.9, 0.9, 0.5])
    # R_2 = 3 + 0.5·30 = 18; R_1 = 2 + 0.9·(0.5·20 + 0.5·18) = 19.1; R_0 = 1 + 0.9·(0.5·10 + 0.5·19.1) = 14.095
    assert torch.allclose(lambda_returns(reward, next_value, discount, 0.5), torch.tensor([14.095, 19.1, 18.0]))
    # λ = 0: one-step targets r_t + d_t·v(s_{t+1}); λ = 1: discounted rewards plus the discounted v(s_H)
    assert torch.allclose(lambda_returns(reward, next_value, discount, 0.0), torch.tensor([10.0, 20.0, 18.0]))
    assert torch.allclose(lambda_returns(reward, next_value, discount, 1.0), torch.tensor([17.38, 18.2, 18.0]))
    batched = lambda_returns(reward[:, None].repeat(1, 2), next_value[:, None].repeat(1, 2),
                             discount[:, None].repeat(1, 2), 0.5)
    assert batched.shape == (3, 2) and torch.allclose(batched[:, 1], torch.tensor([14.095, 19.1, 18.0]))


def test_discount_weights_are_the_probability_of_still_being_in_the_episode():
    continues = torch.tensor([[0.5, 1.0], [0.5, 1.0], [0.1, 1.0]])
    w = discount_weights(torch.tensor([1.0, 0.0]), continues)
    assert torch.allclose(w, torch.tensor([[1.0, 0.0], [0.5, 0.0], [0.25, 0.0]]))


# --- the KL term ------------------------------------------------------------------------------
STD_ONE = math.log(math.expm1(0.9))  # raw std whose softplus + 0.1 is 1


def gaussian(mean: float) -> torch.Tensor:
    return torch.tensor([[mean, STD_ONE]], requires_grad=True)


def test_kl_of_unit_gaussians_and_free_nats_and_balancing():
    latent = Latent(stoch=1, classes=0)
    assert torch.allclose(latent.kl(gaussian(2.0), gaussian(0.0)), torch.tensor([2.0]))  # ½·(2 − 0)²
    post, prior = gaussian(2.0), gaussian(0.0)
    loss, kl = kl_loss(latent, post, prior, balance=0.8, free_nats=3.0)
    loss.backward()
    assert loss.item() == pytest.approx(3.0) and kl.item() == pytest.approx(2.0)  # clipped up to F
    assert post.grad.abs().sum() == 0 and prior.grad.abs().sum() == 0  # below F nats: no gradient
    post, prior = gaussian(2.0), gaussian(0.0)
    loss, _ = kl_loss(latent, post, prior, balance=0.8, free_nats=1.0)
    loss.backward()
    assert loss.item() == pytest.approx(2.0)
    # ∂KL/∂μ_p = (μ_p − μ_q)/σ² = −2, taken with weight α = 0.8; ∂KL/∂μ_q = +2 with weight 1 − α = 0.2
    assert prior.grad[0, 0].item() == pytest.approx(-1.6) and post.grad[0, 0].item() == pytest.approx(0.4)


def test_categorical_kl_mixes_in_the_uniform_distribution():
    latent = Latent(stoch=2, classes=3)
    q = torch.tensor([[0.0, 50.0, 0.0, 1.0, 2.0, 3.0]])
    p = torch.tensor([[50.0, 0.0, 0.0, 3.0, 2.0, 1.0]])
    mixed = [0.99 * torch.softmax(x.view(2, 3), -1) + 0.01 / 3 for x in (q, p)]
    expected = torch.distributions.kl_divergence(torch.distributions.Categorical(mixed[0]),
                                                 torch.distributions.Categorical(mixed[1])).sum()
    assert torch.allclose(latent.kl(q, p), expected.view(1)) and torch.isfinite(expected)
    assert latent.kl(q, q).item() == pytest.approx(0.0, abs=1e-6)
    one_hot = latent.mode(q)
    assert one_hot.tolist() == [[0.0, 1.0, 0.0, 0.0, 0.0, 1.0]]
    sample = latent.sample(q)
    assert sample.shape == (1, 6) and torch.allclose(sample.view(2, 3).sum(-1), torch.ones(2))


def test_symlog_is_the_inverse_of_symexp():
    x = torch.tensor([-100.0, -1.0, 0.0, 0.5, 7.0])
    assert torch.allclose(symexp(symlog(x)), x, atol=1e-4)
    assert symlog(torch.tensor(math.e - 1)).item() == pytest.approx(1.0)


# --- the RSSM and imagination -----------------------------------------------------------------
@pytest.mark.parametrize("classes", [0, 4])
def test_one_rssm_step_and_a_filtered_sequence_have_the_documented_shapes(classes):
    rssm = RSSM(embed_dim=7, act_dim=2, deter=6, stoch=3, classes=classes, hidden=5)
    z_size = 3 * classes if classes else 3
    h, z = rssm.initial(4)
    h, z, prior, post = rssm.obs_step(h, z, torch.zeros(4, 2), torch.randn(4, 7))
    assert h.shape == (4, 6) and z.shape == (4, z_size) and rssm.feat_size == 6 + z_size
    assert prior.shape == post.shape == (4, 2 * 3 if not classes else 12)
    assert rssm.imagine_step(h, z, torch.zeros(4, 2))[1].shape == (4, z_size)
    embed, action = torch.randn(2, 5, 7), torch.randn(2, 5, 2)
    first = torch.zeros(2, 5)
    first[:, 2] = 1.0
    states = rssm.observe(embed, action, first)
    assert states["h"].shape == (2, 5, 6) and states["z"].shape == (2, 5, z_size)
    # `first` resets the state: step 2 starts afresh, as a sequence that begins there does
    fresh = rssm.observe(embed[:, 2:], action[:, 2:], first[:, 2:])
    assert torch.allclose(states["h"][:, 2], fresh["h"][:, 0])


def test_imagination_shapes_and_the_actor_gradient_through_the_dynamics():
    agent = Dreamer(gym.spaces.Box(0, 1, (9,)), gym.spaces.Box(-1, 1, (2,)), tiny())
    h, z = agent.world_model.rssm.initial(6)
    feats, actions, entropy = agent.imagine(h + 0.1, z, horizon=5)
    assert feats.shape == (6, 6, agent.world_model.rssm.feat_size) and actions.shape == (5, 6, 2)
    assert entropy.shape == (5, 6) and actions.abs().max() <= 1
    feats[-1].sum().backward()
    assert all(p.grad is not None for p in agent.actor.parameters())
    assert any(p.grad.abs().sum() > 0 for p in agent.actor.parameters())


def test_the_world_model_loss_parts_are_finite_and_sum_up():
    model = WorldModel(obs_dim=5, act_dim=2, deter=8, stoch=3, classes=0, hidden=8)
    batch = {"obs": torch.rand(3, 4, 5), "prev_action": torch.rand(3, 4, 2), "reward": torch.randn(3, 4),
             "first": torch.zeros(3, 4), "terminal": torch.zeros(3, 4)}
    loss, parts, states = model.loss(batch, kl_balance=0.8, free_nats=0.0, kl_scale=1.0)
    assert states["h"].shape == (3, 4, 8) and torch.isfinite(loss)
    assert parts["loss_model"] == pytest.approx(parts["loss_obs"] + parts["loss_reward"] + parts["loss_cont"]
                                                + parts["kl"], rel=1e-5)


# --- the sequence replay ----------------------------------------------------------------------
def test_sequence_replay_keeps_episodes_in_order_with_first_and_terminal_flags():
    replay = SequenceReplay(obs_dim=1, act_dim=1, capacity=10, seed=0)
    for episode, length in ((0, 3), (1, 4)):
        for t in range(length):
            replay.add([10 * episode + t], [t], float(t), [10 * episode + t + 1], t == length - 1, episode)
    assert replay.n == 9  # 3 + 1 first observation, 4 + 1
    assert replay.obs[:9, 0].tolist() == [0, 1, 2, 3, 10, 11, 12, 13, 14]
    assert replay.first[:9].tolist() == [1, 0, 0, 0, 1, 0, 0, 0, 0]
    assert replay.terminal[:9].tolist() == [0, 0, 0, 1, 0, 0, 0, 0, 1]
    assert replay.prev_action[:9, 0].tolist() == [0, 0, 1, 2, 0, 0, 1, 2, 3]
    replay.add([14], [0], 5.0, [15], False, 2)  # wraps round: the oldest step goes
    replay.add([15], [0], 5.0, [16], False, 2)
    batch = replay.sample(64, 10)
    assert batch["obs"].shape == (64, 10, 1)
    assert batch["obs"][0, :, 0].tolist() == [2, 3, 10, 11, 12, 13, 14, 14, 15, 16]  # the only window: in order
    copy = SequenceReplay(obs_dim=1, act_dim=1, capacity=10, seed=1)
    copy.load_state_dict(replay.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(copy.sample(4, 5).values(), replay.sample(4, 5).values()))
    with pytest.raises(ValueError, match="fewer than a sequence of 11"):
        replay.sample(1, 11)


# --- training ---------------------------------------------------------------------------------
def test_a_tiny_training_run_learns_its_world_model_and_uses_the_prefill_policy(tmp_path):
    calls = []

    def prefill(obs, info):
        calls.append(obs)
        return np.array([0.5], np.float32)
    agent, history = train(gym.make("Pendulum-v1"), tiny(), total_steps=600, seed=0, progress=False,
                           log_csv=tmp_path / "log.csv", prefill_policy=prefill)
    assert len(calls) == 100 and agent.n_updates == 20 and [r["env_step"] for r in history] == [200, 400, 600]
    assert np.allclose(agent.buffer.prev_action[1:101, 0], 0.25)  # 0.5 of Pendulum's ±2 torque, in [-1, 1]
    losses = list(csv.DictReader(open(tmp_path / "losses.csv")))
    assert list(losses[0]) == list(LOSS_COLUMNS) and [r["updates"] for r in losses] == ["4", "8", "8"]
    assert all(math.isfinite(float(v)) for r in losses for v in r.values())
    assert float(losses[-1]["loss_obs"]) < float(losses[0]["loss_obs"])


def test_training_is_deterministic_for_a_seed(tmp_path):
    runs = [train(gym.make("Pendulum-v1"), tiny(), total_steps=300, seed=s, progress=False,
                  log_csv=tmp_path / str(i) / "log.csv")[0] for i, s in enumerate((3, 3, 4))]
    assert all(torch.equal(a, b) for a, b in zip(weights(runs[0]), weights(runs[1])))
    assert (tmp_path / "0" / "losses.csv").read_text() == (tmp_path / "1" / "losses.csv").read_text()
    assert not all(torch.equal(a, b) for a, b in zip(weights(runs[0]), weights(runs[2])))


class Crash(Exception):
    pass


def test_a_run_crashed_part_way_and_resumed_equals_the_uninterrupted_run(tmp_path):
    common = dict(config=tiny(), total_steps=800, seed=5, progress=False, resume_every=200)
    whole, _ = train(gym.make("Pendulum-v1"), log_csv=tmp_path / "whole" / "log.csv",
                     resume_file=tmp_path / "whole" / "resume.pt", **common)

    def crash_at_step_600(agent, row):  # after step 600's log row, before its resume checkpoint
        if row["env_step"] == 600:
            raise Crash
    resume = tmp_path / "cut" / "resume.pt"
    with pytest.raises(Crash):
        train(gym.make("Pendulum-v1"), log_csv=tmp_path / "cut" / "log.csv", resume_file=resume,
              callback=crash_at_step_600, **common)
    resumed, history = train(gym.make("Pendulum-v1"), log_csv=tmp_path / "cut" / "log.csv", resume_file=resume,
                             **common)
    assert rows(tmp_path / "cut" / "log.csv") == rows(tmp_path / "whole" / "log.csv")
    assert (tmp_path / "cut" / "losses.csv").read_text() == (tmp_path / "whole" / "losses.csv").read_text()
    assert [r["env_step"] for r in history] == [200, 400, 600, 800]
    assert all(torch.equal(a, b) for a, b in zip(weights(whole), weights(resumed)))
    assert whole.n_updates == resumed.n_updates == 28


def test_learning_starts_shorter_than_a_sequence_is_refused():
    with pytest.raises(ValueError, match="learning_starts 4 is shorter than one sequence"):
        train(gym.make("Pendulum-v1"), tiny(learning_starts=4), total_steps=10, progress=False)


# --- checkpoints ------------------------------------------------------------------------------
def drive(agent, observations):
    agent.reset()
    return [agent.act(o, deterministic=True) for o in observations]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    agent, _ = train(gym.make("Pendulum-v1"), tiny(classes=3), total_steps=300, seed=1, progress=False)
    path = tmp_path_factory.mktemp("ckpt") / "dreamer.pt"
    agent.save(path, metadata={"note": "test"})
    return agent, path


def test_checkpoint_round_trip_acts_the_same(trained):
    agent, path = trained
    loaded = Dreamer.load(path)
    assert loaded.config == agent.config and loaded.metadata == {"note": "test"} and loaded.n_updates == 8
    assert all(torch.equal(a, b) for a, b in zip(weights(agent), weights(loaded)))
    observations = np.random.default_rng(0).uniform(-1, 1, (20, 3)).astype(np.float32)
    first = drive(loaded, observations)
    assert all(np.array_equal(a, b) for a, b in zip(first, drive(agent, observations)))
    assert all(np.array_equal(a, b) for a, b in zip(first, drive(loaded, observations)))  # reset: same again
    assert not np.array_equal(first[0], first[-1])  # the latent state moves along the episode


def test_bad_checkpoints_are_refused_with_the_reason(trained, tmp_path, save_tampered):
    _, path = trained
    data = torch.load(path, weights_only=True)
    broken = tmp_path / "broken.pt"
    broken.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match="cannot be read"):
        Dreamer.load(broken)

    def save(change, name="bad.pt"):
        bad = {**data, **change(data)}
        save_tampered(bad, tmp_path / name)
        return tmp_path / name
    with pytest.raises(ValueError, match="holds a 'td3' checkpoint, expected 'dreamer'"):
        Dreamer.load(save(lambda d: {"kind": "td3"}))
    with pytest.raises(ValueError, match="config deter = 1000000000 is not a valid int"):
        Dreamer.load(save(lambda d: {"config": {**d["config"], "deter": 10**9}}))
    with pytest.raises(ValueError, match="missing the key 'state_dicts.critic_slow'"):
        Dreamer.load(save(lambda d: {"state_dicts": {k: v for k, v in d["state_dicts"].items() if k != "critic_slow"}}))
    nan_actor = {k: torch.full_like(v, math.nan) for k, v in data["state_dicts"]["actor"].items()}
    with pytest.raises(ValueError, match="actor.* holds NaN or infinite weights"):
        Dreamer.load(save(lambda d: {"state_dicts": {**d["state_dicts"], "actor": nan_actor}}))
    with pytest.raises(ValueError, match=r"world_model.rssm.* has shape .*, but its config and spaces make it"):
        Dreamer.load(save(lambda d: {"config": {**d["config"], "deter": 17}}))


def test_open_loop_predictions_see_only_the_context_observations():
    model = WorldModel(obs_dim=5, act_dim=2, deter=8, stoch=3, classes=0, hidden=8)
    batch = {"obs": torch.rand(2, 6, 5), "prev_action": torch.rand(2, 6, 2), "reward": torch.randn(2, 6),
             "first": torch.zeros(2, 6), "terminal": torch.zeros(2, 6)}
    seen = model.open_loop(batch, context=3)
    assert seen["obs"].shape == (2, 6, 5) and seen["reward"].shape == seen["continue"].shape == (2, 6)
    changed = {**batch, "obs": batch["obs"].clone()}
    changed["obs"][:, 3:] += 1.0  # observations after the context: the open-loop prediction must not see them
    again = model.open_loop(changed, context=3)
    assert all(torch.equal(seen[k], again[k]) for k in seen)
    assert not torch.equal(model.open_loop(changed, context=6)["obs"], model.open_loop(batch, context=6)["obs"])
