"""The shared pieces: replay buffer partitions and labels, demonstrations, evaluation, MLP."""
import gymnasium as gym
import numpy as np
import pytest
import torch

from racelab.agents.common import (AGENT, DEMO, DEMO_KEYS, PROMOTED, ReplayBuffer, check_demonstrations,
                                   collect_demonstrations, evaluate, mlp, save_checkpoint)


def fake_demos(n, marker=1.0):
    return {"obs": np.full((n, 2), marker), "action": np.full((n, 1), 0.5), "reward": np.ones(n),
            "next_obs": np.zeros((n, 2)), "terminated": np.zeros(n, bool), "truncated": np.zeros(n, bool),
            "episode_id": np.zeros(n, int)}


def test_ring_overwrites_oldest_and_keeps_the_demo_partition():
    b = ReplayBuffer(2, 1, capacity=4, demo_capacity=3, seed=0)
    b.add_demonstrations(fake_demos(3, marker=-1.0), fixed=True)
    slots = [b.add(np.full(2, i), [0.0], 0.0, np.zeros(2), False, episode=i) for i in range(6)]
    assert slots == [3, 4, 5, 6, 3, 4] and b.n_main == 4 and b.n_demo == 3
    assert b.obs[3:, 0].tolist() == [4, 5, 2, 3] and (b.obs[:3] == -1).all() and (b.label[:3] == DEMO).all()
    with pytest.raises(ValueError, match="do not fit"):
        b.add_demonstrations(fake_demos(1), fixed=True)


def test_demos_in_the_ring_keep_only_the_newest_when_too_many():
    b = ReplayBuffer(2, 1, capacity=3)
    demos = fake_demos(5)
    demos["obs"][:, 0] = np.arange(5)
    b.add_demonstrations(demos, fixed=False)
    assert b.n_main == 3 and sorted(b.obs[:, 0]) == [2, 3, 4] and (b.label == DEMO).all()


def test_sampling_sources_and_labels():
    b = ReplayBuffer(2, 1, capacity=10, demo_capacity=2, seed=1)
    with pytest.raises(ValueError, match="empty 'demo'"):
        b.sample(4, "demo")
    b.add_demonstrations(fake_demos(2, marker=-1.0), fixed=True)
    for e, marker in ((0, 10.0), (1, 20.0)):
        for _ in range(3):
            b.add(np.full(2, marker), [0.0], 0.0, np.zeros(2), False, episode=e)
    assert set(b.sample(500, "main")["obs"][:, 0].tolist()) == {10.0, 20.0}
    assert set(b.sample(500, "demo")["obs"][:, 0].tolist()) == {-1.0}
    assert set(b.sample(500, "positive")["obs"][:, 0].tolist()) == {-1.0}
    assert b.label_episode(1) == 3 and b.label_episode(1) == 0  # only AGENT transitions are relabelled
    assert set(b.sample(500, "positive")["obs"][:, 0].tolist()) == {-1.0, 20.0} and b.n_positive == 5
    main_label, main_episode = b.label[2:8], b.episode[2:8]  # the demos (slots 0-1) also have episode id 0
    assert (main_label[main_episode == 0] == AGENT).all() and (main_label[main_episode == 1] == PROMOTED).all()
    batch = b.sample(7)
    assert batch["obs"].dtype == torch.float32 and batch["obs"].shape == (7, 2) and batch["terminated"].shape == (7,)
    with pytest.raises(ValueError, match="unknown source"):
        b.sample(1, "expert")


def test_overwriting_a_promoted_slot_drops_it_from_the_positives():
    b = ReplayBuffer(1, 1, capacity=2)
    b.add([5.0], [0.0], 0.0, [0.0], False, episode=0)
    b.label_episode(0)
    assert b.n_positive == 1
    b.add([6.0], [0.0], 0.0, [0.0], False, episode=1)
    b.add([7.0], [0.0], 0.0, [0.0], False, episode=1)  # overwrites episode 0's slot
    assert b.n_positive == 0


def test_collect_demonstrations_and_check_them():
    env = gym.make("Pendulum-v1", max_episode_steps=20)
    demos = collect_demonstrations(lambda o: np.array([0.5], np.float32), env, episodes=3, seed=0)
    assert check_demonstrations(demos) == 60 and set(DEMO_KEYS) < set(demos)
    assert demos["episode_id"].tolist() == [0] * 20 + [1] * 20 + [2] * 20 and demos["truncated"].sum() == 3
    assert np.isnan(demos["episode_lap_time"]).all() and len(demos["episode_lap_time"]) == 3
    np.testing.assert_array_equal(demos["obs"][1:20], demos["next_obs"][:19])
    with pytest.raises(ValueError, match="lack the key"):
        check_demonstrations({k: v for k, v in demos.items() if k != "reward"})
    with pytest.raises(ValueError, match="length"):
        check_demonstrations({**demos, "reward": demos["reward"][:5]})


def test_evaluate_is_reproducible_per_seed():
    env = gym.make("Pendulum-v1", max_episode_steps=30)
    policy = lambda o: np.array([-o[2]], np.float32)  # noqa: E731
    a, b, c = evaluate(policy, env, 3, seed=5), evaluate(policy, env, 3, seed=5), evaluate(policy, env, 3, seed=6)
    assert len(a) == 3 and a == b and a[1:] == c[:2] and a[0] != c[0]


def test_mlp_shapes_and_activations():
    net = mlp([3, 8, 2], output_activation=torch.nn.Tanh)
    assert [type(m).__name__ for m in net] == ["Linear", "ReLU", "Linear", "Tanh"]
    assert net(torch.zeros(5, 3)).shape == (5, 2)


def test_checkpoint_metadata_must_be_json_like(tmp_path):
    with pytest.raises(TypeError):
        save_checkpoint(tmp_path / "x.pt", "sac", {}, {}, metadata={"when": object()})
    assert not (tmp_path / "x.pt").exists()
