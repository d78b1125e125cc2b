"""PPO (racelab/agents/ppo.py): GAE and the clipped surrogate by hand, learning on CartPole and a
continuous task, determinism, resume, checkpoints, and paper 002's multimodal network on DeepRacer-v0."""
import csv

import gymnasium as gym
import numpy as np
import pytest
import torch

import racelab  # noqa: F401  (registers the ids)
from racelab.agents import ppo
from racelab.agents.common import CSV_COLUMNS, evaluate, save_checkpoint
from racelab.agents.ppo import PPO, PPOConfig, clipped_surrogate_loss, gae_advantages


class Crash(Exception):
    pass


def rows_without_wall(path):
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(open(path))]


def weights(agent):
    return [p.detach().clone() for p in agent.net.parameters()]


def cartpole():
    return gym.make("CartPole-v1")


class MatchTheObservation(gym.Env):
    """A one-step continuous task: observe x ~ U(-1, 1), act a in [-2, 2], reward −(a − x)²."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        return self.x, {}

    def step(self, action):
        return self.x, -float((action[0] - self.x[0]) ** 2), True, False, {}


# ----------------------------------------------------------------------------------------------
# The equations, by hand
# ----------------------------------------------------------------------------------------------
def test_gae_stops_at_a_termination_and_bootstraps_a_truncation_from_the_final_state():
    gamma, lam = 0.9, 0.5
    # env 0 terminates at t = 1 and goes on after its reset; env 1 is truncated at t = 0 (V(final) = 3)
    rewards = np.array([[1, 1], [1, 0], [1, 2]], float)
    values = np.array([[0.5, 1], [0.5, 1], [0.5, 1]])
    next_values = np.array([[0.5, 3.0], [99.0, 1], [2.0, 1]])  # 99: V of a terminal state, never used
    terminated = np.array([[0, 0], [1, 0], [0, 0]], bool)
    truncated = np.array([[0, 1], [0, 0], [0, 0]], bool)
    advantages, returns = gae_advantages(rewards, values, next_values, terminated, truncated, gamma, lam)
    # env 0: δ2 = 1 + 0.9·2 − 0.5 = 2.3; δ1 = 1 − 0.5 = 0.5 (terminal); δ0 = 1 + 0.9·0.5 − 0.5 = 0.95
    #        Â1 = 0.5 (the episode ended), Â0 = 0.95 + 0.45·0.5 = 1.175
    # env 1: δ2 = 2 + 0.9 − 1 = 1.9; δ1 = −0.1, Â1 = −0.1 + 0.45·1.9 = 0.755; δ0 = 1 + 0.9·3 − 1 = 2.7 = Â0
    expected = np.array([[1.175, 2.7], [0.5, 0.755], [2.3, 1.9]], np.float32)
    np.testing.assert_allclose(advantages, expected, rtol=1e-6)
    np.testing.assert_allclose(returns, expected + values, rtol=1e-6)
    assert advantages.dtype == np.float32


def test_the_clipped_surrogate_matches_hand_values_and_has_no_gradient_where_clipped():
    ratio = torch.tensor([0.5, 1.0, 1.5, 1.5, 0.5], requires_grad=True)
    advantages = torch.tensor([1.0, 1.0, 1.0, -1.0, -1.0])
    loss = clipped_surrogate_loss(ratio, advantages, 0.2)
    # min(r·A, clip(r, 0.8, 1.2)·A): 0.5, 1, 1.2 (clipped), −1.5 (not clipped: the smaller), −0.8 (clipped)
    assert loss.item() == pytest.approx(-(0.5 + 1.0 + 1.2 - 1.5 - 0.8) / 5)
    loss.backward()
    np.testing.assert_allclose(ratio.grad.numpy(), [-0.2, -0.2, 0.0, 0.2, 0.0], atol=1e-7)
    unclipped = clipped_surrogate_loss(torch.tensor([0.9, 1.1]), torch.tensor([2.0, -1.0]), 0.2)
    assert unclipped.item() == pytest.approx(-(1.8 - 1.1) / 2)


# ----------------------------------------------------------------------------------------------
# Learning
# ----------------------------------------------------------------------------------------------
def test_ppo_learns_cartpole():
    agent, history = ppo.train(cartpole, PPOConfig(num_envs=4), total_steps=12_000, seed=0, progress=False)
    returns = evaluate(lambda o: agent.act(o, deterministic=True), cartpole(), episodes=5)
    assert np.mean(returns) > 150  # a random policy: about 22
    assert history[-1]["env_step"] <= 12_000 and [r["episode"] for r in history] == list(range(len(history)))


def test_ppo_improves_on_a_continuous_task():
    config = PPOConfig(rollout_steps=128, num_envs=2)
    agent, history = ppo.train(MatchTheObservation, config, total_steps=2048, seed=0, progress=False)
    first, last = (np.mean([r["return"] for r in part]) for part in (history[:256], history[-256:]))
    assert first < -1.1 and last > first + 0.4  # at first a ≈ N(0, 1): E[−(a − x)²] ≈ −(1 + 1/3)
    for x in (-0.8, 0.0, 0.6):  # the mean action follows x
        assert abs(agent.act(np.array([x], np.float32), deterministic=True)[0] - x) < 0.3


# ----------------------------------------------------------------------------------------------
# Determinism and resume
# ----------------------------------------------------------------------------------------------
def test_the_same_seed_gives_the_same_run_sync_or_async(tmp_path):
    runs = []
    for vector in ("sync", "sync", "async"):
        config = PPOConfig(num_envs=2, rollout_steps=256, vector=vector)
        runs.append(ppo.train(cartpole, config, total_steps=1024, seed=3, progress=False,
                              log_csv=tmp_path / f"{len(runs)}" / "log.csv"))
    strip = [[{k: v for k, v in r.items() if k != "wall_s"} for r in history] for _, history in runs]
    assert strip[0] == strip[1] == strip[2] and len(strip[0]) > 10
    assert all(all(torch.equal(a, b) for a, b in zip(weights(runs[0][0]), weights(other))) for other, _ in runs[1:])
    assert (tmp_path / "0" / "losses.csv").read_text() == (tmp_path / "2" / "losses.csv").read_text()
    other, _ = ppo.train(cartpole, PPOConfig(num_envs=2, rollout_steps=256), total_steps=1024, seed=4, progress=False)
    assert not all(torch.equal(a, b) for a, b in zip(weights(runs[0][0]), weights(other)))


def test_a_trained_agent_goes_on_training_in_a_next_stage():
    config = PPOConfig(rollout_steps=128)
    first, _ = ppo.train(cartpole, config, total_steps=256, seed=0, progress=False)
    before = weights(first)
    second, _ = ppo.train(cartpole, total_steps=128, seed=1, progress=False, agent=first)
    assert second is first and first.n_updates == 3 and not all(torch.equal(a, b) for a, b in zip(before, weights(first)))
    with pytest.raises(ValueError, match="either an agent to train further"):
        ppo.train(cartpole, config, total_steps=128, progress=False, agent=first)
    with pytest.raises(ValueError, match="the agent's spaces"):
        ppo.train(MatchTheObservation, total_steps=128, progress=False, agent=first)


def test_a_run_crashed_part_way_and_resumed_equals_the_uninterrupted_run(tmp_path, tensorboard_scalars):
    config = PPOConfig(num_envs=2, rollout_steps=128)
    common = dict(config=config, total_steps=1280, seed=5, progress=False, resume_every=256)
    whole, history = ppo.train(cartpole, log_csv=tmp_path / "whole" / "log.csv",
                               resume_file=tmp_path / "whole" / "resume.pt", **common)

    def crash_after_step_900(agent, row):  # mid-rollout, with both envs' episodes in progress
        if row["env_step"] > 900:
            raise Crash
    resume = tmp_path / "cut" / "resume.pt"
    with pytest.raises(Crash):
        ppo.train(cartpole, log_csv=tmp_path / "cut" / "log.csv", resume_file=resume, callback=crash_after_step_900,
                  **common)
    saved = torch.load(resume, weights_only=True)
    assert saved["loop"]["step"] == 768 and any(len(e["actions"]) for e in saved["episodes"])
    extra = {"mine": 1}
    resumed, resumed_history = ppo.train(cartpole, log_csv=tmp_path / "cut" / "log.csv", resume_file=resume,
                                         resume_extra=extra, **common)
    assert rows_without_wall(tmp_path / "cut" / "log.csv") == rows_without_wall(tmp_path / "whole" / "log.csv")
    assert [r["return"] for r in resumed_history] == [r["return"] for r in history]
    losses = (tmp_path / "cut" / "losses.csv").read_text()
    assert losses == (tmp_path / "whole" / "losses.csv").read_text()
    assert losses.splitlines()[0] == ",".join(ppo.LOSS_COLUMNS) and len(losses.splitlines()) == 11
    assert next(csv.reader(open(tmp_path / "cut" / "log.csv"))) == list(CSV_COLUMNS)
    assert all(torch.equal(a, b) for a, b in zip(weights(whole), weights(resumed)))
    assert whole.n_updates == resumed.n_updates == 10 and extra == {}
    events = tensorboard_scalars(tmp_path / "cut")  # what was written after step 768 before the crash is purged
    assert events == tensorboard_scalars(tmp_path / "whole")
    assert [step for step, _ in events["loss/value_loss"]] == [128 * k for k in range(1, 11)]
    assert [v for _, v in events["episode/return"]] == [r["return"] for r in history]  # whole numbers: exact


def test_a_resume_checkpoint_of_another_seed_or_a_broken_one_is_refused(tmp_path):
    resume = tmp_path / "resume.pt"
    config = PPOConfig(rollout_steps=128)
    ppo.train(cartpole, config, total_steps=384, seed=0, progress=False, resume_file=resume, resume_every=128)
    with pytest.raises(ValueError, match="resume.pt is of seed 0, not 1"):
        ppo.train(cartpole, config, total_steps=384, seed=1, progress=False, resume_file=resume)
    resume.write_bytes(resume.read_bytes()[:100])
    with pytest.raises(ValueError, match="cannot be read"):
        ppo.train(cartpole, config, total_steps=384, seed=0, progress=False, resume_file=resume)


# ----------------------------------------------------------------------------------------------
# Checkpoints
# ----------------------------------------------------------------------------------------------
def test_a_checkpoint_round_trips_and_bad_or_foreign_ones_are_refused(tmp_path):
    agent, _ = ppo.train(cartpole, PPOConfig(rollout_steps=128, hidden=(16,)), total_steps=256, seed=0,
                         progress=False)
    path = agent.save(tmp_path / "model.pt", metadata={"note": "test"})
    loaded = PPO.load(path)
    assert loaded.config == agent.config and loaded.n_updates == 2 and loaded.metadata == {"note": "test"}
    assert all(torch.equal(a, b) for a, b in zip(weights(agent), weights(loaded)))
    obs, _ = cartpole().reset(seed=1)
    assert loaded.act(obs, deterministic=True) == agent.act(obs, deterministic=True)

    data = torch.load(path, weights_only=True)

    def refused(match, **changes):
        broken = {**data, **changes}
        save_checkpoint(tmp_path / "bad.pt", broken["kind"], broken["config"], broken["state_dicts"],
                        broken["metadata"], spaces=broken["spaces"], n_updates=broken["n_updates"])
        with pytest.raises(ValueError, match=match):
            PPO.load(tmp_path / "bad.pt")
    refused("holds a 'td3' checkpoint, expected 'ppo'", kind="td3")
    refused("config hidden = \\[100000\\] is not a valid", config={**data["config"], "hidden": [100_000]})
    refused("config vector = 'gpu' is not a valid", config={**data["config"], "vector": "gpu"})
    refused("unknown config keys \\['lam'\\]", config={**data["config"], "lam": 0.1})
    refused("action space Discrete\\(0\\) needs 1 to", spaces={**data["spaces"], "action": {"discrete": 0}})
    refused("observation space is not a Box", spaces={**data["spaces"], "observation": {"low": [0]}})
    refused(r"net\..* has shape .*, but its config and spaces make it",
            spaces={**data["spaces"], "action": {"discrete": 5}})
    refused("n_updates must be a count", n_updates=-1)
    nan = {k: v.clone() for k, v in data["state_dicts"]["net"].items()}
    nan["actor_head.bias"][0] = float("nan")
    refused("NaN or infinite weights", state_dicts={**data["state_dicts"], "net": nan})
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot be read"):
        PPO.load(tmp_path / "junk.pt")
    with pytest.raises(FileNotFoundError):
        PPO.load(tmp_path / "missing.pt")


def test_a_half_precision_copy_holds_the_rounded_weights_and_no_optimiser(tmp_path, save_tampered):
    from racelab.experiments.training import slim_checkpoint

    agent, _ = ppo.train(cartpole, PPOConfig(rollout_steps=128, hidden=(16,)), total_steps=256, seed=0,
                         progress=False)
    full = agent.save(tmp_path / "model.pt", metadata={"note": "test"})
    half = slim_checkpoint(full, tmp_path / "half.pt", half=True)
    data = torch.load(half, weights_only=True)
    assert data["half"] and data["evaluation_only"] and set(data["state_dicts"]) == {"net"}
    assert all(t.dtype == torch.float16 for t in data["state_dicts"]["net"].values() if t.is_floating_point())
    assert data["metadata"] == {"note": "test", "slimmed_from": "model.pt", "half": True}
    loaded = PPO.load(half)
    assert all(torch.equal(a.half().float(), b) for a, b in zip(weights(agent), weights(loaded)))
    assert not all(torch.equal(a, b) for a, b in zip(weights(agent), weights(loaded)))  # rounded, not copied
    # A weight float16 cannot hold is refused, not written as infinity.
    big = torch.load(full, weights_only=True)
    big["state_dicts"]["net"]["actor_head.bias"][0] = 1e6
    save_tampered(big, tmp_path / "big.pt")
    with pytest.raises(ValueError, match="net.actor_head.bias holds values beyond float16's range"):
        slim_checkpoint(tmp_path / "big.pt", tmp_path / "big_half.pt", half=True)
    assert not (tmp_path / "big_half.pt").exists()
    # A training checkpoint must keep its optimiser.
    no_opt = torch.load(full, weights_only=True)
    del no_opt["state_dicts"]["optimizer"]
    save_tampered(no_opt, tmp_path / "no_opt.pt")
    with pytest.raises(ValueError, match="no_opt.pt is missing the key 'state_dicts.optimizer'"):
        PPO.load(tmp_path / "no_opt.pt")


def test_bad_spaces_and_settings_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="1-D Box, a uint8 image Box .* or a Dict of Boxes observation"):
        PPO(gym.spaces.Box(0, 1, (4, 4)), gym.spaces.Discrete(2))
    with pytest.raises(ValueError, match="bounded 1-D Box action"):
        PPO(gym.spaces.Box(0, 1, (4,)), gym.spaces.Box(-np.inf, np.inf, (2,)))
    with pytest.raises(ValueError, match="rollout_steps 100 is not a multiple of num_envs 3"):
        ppo.train(cartpole, PPOConfig(rollout_steps=100, num_envs=3), total_steps=300, progress=False)


# ----------------------------------------------------------------------------------------------
# Paper 002's multimodal network on DeepRacer-v0
# ----------------------------------------------------------------------------------------------
def test_the_multimodal_network_builds_on_deepracer_and_a_short_run_trains_and_round_trips(tmp_path):
    def deepracer():
        return gym.make("racelab/DeepRacer-v0", discrete_actions=True)
    env = deepracer()
    agent = PPO(env.observation_space, env.action_space)
    encoder = agent.net.body
    assert encoder.image_keys == ["camera"] and encoder.vector_keys == ["lidar"] and encoder.scale["camera"] == 255
    assert encoder.combiner[0].in_features == 11264 + 128 and isinstance(encoder.combiner[2], torch.nn.LayerNorm)
    assert agent.net.actor_head.out_features == 3 and agent.net.critic_body is None  # Table 2: shared, 3 actions
    obs, _ = env.reset(seed=0)
    assert agent.act(obs, deterministic=True) in (0, 1, 2)

    config = PPOConfig(rollout_steps=64, minibatch_size=32, epochs=1, cnn_channels=(8, 16, 16), fusion_dim=64)
    trained, _ = ppo.train(deepracer, config, total_steps=128, seed=0, progress=False, log_csv=tmp_path / "log.csv")
    losses = list(csv.DictReader(open(tmp_path / "losses.csv")))
    assert len(losses) == 2 and all(np.isfinite(float(row["value_loss"])) for row in losses)
    loaded = PPO.load(trained.save(tmp_path / "model.pt"))
    assert loaded.observation_space == env.observation_space and loaded.action_space == env.action_space
    assert loaded.act(obs, deterministic=True) == trained.act(obs, deterministic=True)



def test_the_reward_scale_scales_the_value_targets_and_leaves_the_logged_returns_alone(tmp_path):
    rows = {"values": [torch.zeros(1)] * 3, "terminated": [np.array([False]), np.array([True]), np.array([False])],
            "truncated": [np.array([False])] * 3, "next_values": [torch.zeros(1)] * 3,
            "rewards": [np.array([1.0]), np.array([2.0]), np.array([3.0])], "obs": [np.zeros((1, 2))] * 3,
            "actions": [torch.zeros(1)] * 3, "logprobs": [torch.zeros(1)] * 3}
    plain, scaled = (ppo.rollout_batch(rows, np.zeros(1), PPOConfig(reward_scale=k)) for k in (1.0, 0.02))
    assert torch.allclose(scaled["returns"], 0.02 * plain["returns"]) and plain["returns"][1] == 2.0
    config = PPOConfig(rollout_steps=64, minibatch_size=32, epochs=1, reward_scale=0.02)
    ppo.train(lambda: gym.make("CartPole-v1"), config, total_steps=128, seed=0, progress=False, log_csv=tmp_path / "a.csv")
    ppo.train(lambda: gym.make("CartPole-v1"), PPOConfig(rollout_steps=64, minibatch_size=32, epochs=1), total_steps=128,
              seed=0, progress=False, log_csv=tmp_path / "b.csv")
    first = [row["return"] for row in csv.DictReader(open(tmp_path / "a.csv"))][0]
    assert first == [row["return"] for row in csv.DictReader(open(tmp_path / "b.csv"))][0]  # the env's own rewards
    assert float(first) >= 1.0  # CartPole pays 1 a step: not scaled


def test_target_kl_stops_an_update_at_the_first_minibatch_past_it():
    """SB3's rule: before each gradient step, stop once the approximate KL from π_θold exceeds 1.5 target_kl."""
    steps = {}
    for target_kl in (None, 0.01):
        env = cartpole()
        torch.manual_seed(0)
        agent = PPO(env.observation_space, env.action_space, PPOConfig(rollout_steps=256, epochs=10, lr=1e-2,
                                                                       target_kl=target_kl))
        counted, step = [], agent.optimizer.step
        agent.optimizer.step = lambda *a, **k: (counted.append(1), step(*a, **k))[1]
        _, history = ppo.train(cartpole, total_steps=256, seed=0, progress=False, agent=agent)
        steps[target_kl] = len(counted)
        assert agent.n_updates == 1
    assert steps[None] == 10 * 256 // 64  # every minibatch of every epoch
    assert 1 <= steps[0.01] < steps[None]
