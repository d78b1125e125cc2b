"""The SB3 side-by-side runs both implementations on the same env with the same budget and hyper-parameters."""
import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from racelab.agents.td3 import TD3, TD3Config
from racelab.experiments.compare_sb3 import ALGORITHMS, main, sb3_model


@pytest.mark.timeout(120)
def test_both_implementations_train_and_report_on_a_racelab_env():
    results = main(["--env", "racelab/SparseRace-v0", "--env-kwargs", '{"reward": "progress"}', "--steps", "300",
                    "--seeds", "0", "--eval-episodes", "1", "--hidden", "16", "16", "--batch-size", "16",
                    "--learning-starts", "100", "--json"])
    assert results["algorithm"] == "sac" and results["env_kwargs"] == {"reward": "progress"}
    assert results["provenance"]["command"].startswith("python -m racelab.experiments.compare_sb3 --env racelab/SparseRace-v0")
    assert [r["impl"] for r in results["runs"]] == ["racelab", "sb3"]
    for run in results["runs"]:
        assert run["steps_per_s"] > 0 and run["mean_return"] == run["mean_return"]  # finite, not NaN


def td3_setup():
    env = gym.make("Pendulum-v1")  # actions in [-2, 2]: a mapping that rescaled σ by the range would show
    config = TD3Config(hidden=(16, 8), gamma=0.98, polyak=0.99, lr_actor=1e-3, lr_critic=1e-3, batch_size=32,
                       buffer_size=5000, learning_starts=50, update_every=2, gradient_steps=3, exploration_noise=0.15,
                       policy_noise=0.3, noise_clip=0.4, policy_delay=3)
    return env, config, sb3_model(ALGORITHMS["td3"], config, env, seed=0)


def test_td3_hyper_parameters_map_one_to_one_to_sb3():
    env, config, model = td3_setup()
    assert (model.policy_delay, model.target_policy_noise, model.target_noise_clip) == (3, 0.3, 0.4)
    assert model.tau == pytest.approx(1 - config.polyak) and model.gamma == config.gamma
    assert (model.batch_size, model.buffer_size, model.learning_starts) == (32, 5000, 50)
    assert (model.train_freq.frequency, model.gradient_steps, model.learning_rate) == (2, 3, 1e-3)
    np.testing.assert_array_equal(model.action_noise._sigma, [0.15])
    ours = TD3(env.observation_space, env.action_space, config)
    shapes = lambda net: [tuple(p.shape) for p in net.parameters()]  # noqa: E731
    assert shapes(model.actor) == shapes(ours.actor) == [(16, 3), (16,), (8, 16), (8,), (1, 8), (1,)]
    assert shapes(model.critic.qf0) == shapes(model.critic.qf1) == shapes(ours.q1)


def test_td3_exploration_noise_has_the_same_size_in_both():
    """Both add N(0, σ²) to the tanh action in [-1, 1]: the spread around the deterministic action is σ."""
    env, config, model = td3_setup()
    ours = TD3(env.observation_space, env.action_space, config)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    with torch.no_grad():
        mean = ours.actor(torch.as_tensor(obs)).numpy()
    our_spread = np.std([ours.normalize_action(ours.explore(obs, rng)) - mean for _ in range(2000)])
    model._last_obs = obs[None]
    sb3_mean = model.policy.scale_action(model.predict(obs, deterministic=True)[0])
    sb3_spread = np.std([model._sample_action(0, model.action_noise)[1] - sb3_mean for _ in range(2000)])
    assert our_spread == pytest.approx(0.15, rel=0.1) and sb3_spread == pytest.approx(0.15, rel=0.1)


def test_one_learning_rate_for_sb3():
    env, config, _ = td3_setup()
    with pytest.raises(ValueError, match="lr_actor, lr_critic"):
        sb3_model(ALGORITHMS["td3"], dataclasses.replace(config, lr_critic=3e-4), env, seed=0)


@pytest.mark.timeout(120)
def test_td3_compare_runs_each_seed_on_both_and_writes_as_it_goes(tmp_path):
    out = tmp_path / "td3.json"
    results = main(["--algorithm", "td3", "--env", "Pendulum-v1", "--steps", "300", "--seeds", "0", "1",
                    "--eval-episodes", "1", "--hidden", "16", "16", "--batch-size", "16", "--learning-starts", "100",
                    "--json", "--out", str(out)])
    assert [(r["impl"], r["seed"]) for r in results["runs"]] == [("racelab", 0), ("sb3", 0), ("racelab", 1), ("sb3", 1)]
    assert results["algorithm"] == "td3" and results["config"]["policy_delay"] == 2
    assert set(results["provenance"]["load_average"]) == {"before", "after"}
    ratio = results["summary"]["speed_ratio"]["steps_per_cpu_s"]
    assert ratio == pytest.approx(results["summary"]["racelab"]["steps_per_cpu_s"]
                                  / results["summary"]["sb3"]["steps_per_cpu_s"])
    assert json.loads(out.read_text()) == json.loads(json.dumps(results))


def test_ppo_hyper_parameters_and_the_multimodal_network_map_one_to_one_to_sb3():
    import racelab  # noqa: F401  (registers the ids)
    from racelab.agents.ppo import PPO, PPOConfig
    from racelab.experiments.compare_sb3 import MultimodalExtractor

    config = PPOConfig(rollout_steps=256, num_envs=2, minibatch_size=32, epochs=3, gamma=0.98, gae_lambda=0.9,
                       clip_coef=0.1, ent_coef=0.02, vf_coef=0.7, max_grad_norm=1.5, lr=1e-3,
                       cnn_channels=(8, 16, 16), fusion_dim=32)
    env = gym.make("racelab/DeepRacer-v0", discrete_actions=True)
    model = sb3_model(ALGORITHMS["ppo"], config, env, seed=0)
    assert (model.n_steps, model.batch_size, model.n_epochs, model.gamma, model.gae_lambda) == (128, 32, 3, 0.98, 0.9)
    assert (model.clip_range(1.0), model.ent_coef, model.vf_coef, model.max_grad_norm) == (0.1, 0.02, 0.7, 1.5)
    assert model.learning_rate == 1e-3 and model.policy.optimizer.defaults["eps"] == 1e-8
    assert isinstance(model.policy.features_extractor, MultimodalExtractor)
    ours = PPO(env.observation_space, env.action_space, config)
    count = lambda module: sum(p.numel() for p in module.parameters())  # noqa: E731
    assert count(model.policy) == count(ours.net)  # the same layers: encoder, actor head, critic head
    flat = sb3_model(ALGORITHMS["ppo"], PPOConfig(hidden=(16, 8)), gym.make("Pendulum-v1"), seed=0)
    ours = PPO(flat.observation_space, flat.action_space, PPOConfig(hidden=(16, 8)))
    assert count(flat.policy) == count(ours.net)  # two tanh MLPs, a Gaussian head with a free log σ


def test_ppo_reward_scale_scales_sb3s_training_rewards_too():
    from racelab.agents.ppo import PPOConfig
    from racelab.experiments.compare_sb3 import sb3_env

    rewards = {}
    for scale in (1.0, 0.02):
        envs = sb3_env(ALGORITHMS["ppo"], PPOConfig(reward_scale=scale), lambda: gym.make("CartPole-v1"))
        envs.seed(0)
        envs.reset()
        rewards[scale] = float(envs.step(np.array([0]))[1][0])
    assert rewards[1.0] == 1.0 and rewards[0.02] == pytest.approx(0.02)  # float32 in the VecEnv


def test_dqn_maps_to_sb3_with_paper_003s_network_and_our_schedules():
    from racelab.agents.dqn import DQN, DQNConfig, epsilon_at

    env = gym.make("racelab/TileRace-v0", discrete_actions=True, frame_skip=3)
    config = DQNConfig(buffer_size=1000, learning_starts=10, target_update_every=7, lr_decay=0.5, lr_decay_steps=100)
    model = sb3_model(ALGORITHMS["dqn"], config, env, seed=0)
    ours = DQN(env.observation_space, env.action_space, config)
    shapes = lambda net: [tuple(p.shape) for p in net.parameters()]  # noqa: E731
    assert shapes(model.q_net) == shapes(ours.q)  # conv 8@7x7, conv 16@3x3, FC 400, FC 256, 5 Q-values
    assert sum(isinstance(m, torch.nn.Dropout) for m in model.q_net.modules()) == 2
    assert (model.tau, model.target_update_interval, model.gamma, model.batch_size) == (1.0, 7, 0.95, 64)
    model._n_updates, model._episode_num = 100, 3
    assert model.lr_schedule(0.5) == pytest.approx(5e-4 * 0.5)
    assert model.exploration_schedule(0.5) == epsilon_at(3, 1.0, 0.05, 0.995) == pytest.approx(ours.epsilon * 0.995 ** 3)
    # SB3 counts its target interval in env steps: one copy per 7 gradient steps at one update per 4 env steps
    slower = sb3_model(ALGORITHMS["dqn"], DQNConfig(buffer_size=1000, target_update_every=7, update_every=4), env, seed=0)
    assert (slower.target_update_interval, slower.train_freq.frequency) == (28, 4)


@pytest.mark.timeout(300)
def test_dqn_compare_runs_on_discrete_tile_race():
    results = main(["--algorithm", "dqn", "--env", "racelab/TileRace-v0", "--env-kwargs",
                    '{"discrete_actions": true, "frame_skip": 3, "max_negative_steps": 10}', "--steps", "120",
                    "--seeds", "0", "--eval-episodes", "1", "--batch-size", "8", "--learning-starts", "60", "--json"])
    assert tuple(results["config"]["hidden"]) == (400, 256) and results["config"]["lr"] == 5e-4  # paper 003's defaults
    assert [r["impl"] for r in results["runs"]] == ["racelab", "sb3"]
    assert all(run["steps_per_s"] > 0 and np.isfinite(run["mean_return"]) for run in results["runs"])


def test_ppo_and_sac_on_frames_map_to_sb3_with_paper_003s_encoder():
    from racelab.agents.ppo import PPO, PPOConfig
    from racelab.agents.sac import SAC, SACConfig
    from racelab.experiments.compare_sb3 import PaperFeatures

    count = lambda module: sum(p.numel() for p in module.parameters())  # noqa: E731
    env = gym.make("racelab/TileRace-v1", discrete_actions=True, frame_skip=3)
    model = sb3_model(ALGORITHMS["ppo"], PPOConfig(), env, seed=0)
    assert isinstance(model.policy.features_extractor, PaperFeatures) and model.policy.share_features_extractor
    assert count(model.policy) == count(PPO(env.observation_space, env.action_space, PPOConfig()).net)
    env = gym.make("racelab/TileRace-v1", frame_skip=3)
    config = SACConfig(batch_size=64, buffer_size=1000, update_every=4)
    model = sb3_model(ALGORITHMS["sac"], config, env, seed=0)
    ours = SAC(env.observation_space, env.action_space, config)
    assert model.policy.share_features_extractor and model.policy.actor.features_extractor is model.policy.critic.features_extractor
    # one encoder, the actor and two critics: SB3's shared extractor appears once in the policy
    assert count(model.policy.actor) + count(model.policy.critic) - count(model.policy.actor.features_extractor) == (
        count(ours.encoder) + count(ours.actor) + count(ours.q1) + count(ours.q2))
    assert (model.batch_size, model.train_freq.frequency) == (64, 4)
