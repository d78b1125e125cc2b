"""DQN: its targets, loss and schedules by hand, the frame replay (exact, and its memory), learning
CartPole-v1, paper 003's CNN on TileRace-v0, determinism, resuming and checkpoints."""
import csv

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F

import racelab  # noqa: F401  (registers the ids)
from racelab.agents.common import evaluate
from racelab.agents.dqn import (DQN, LOSS_COLUMNS, DQNConfig, FrameReplayBuffer, PaperCNN, decayed_lr,
                                double_dqn_target, epsilon_at, huber_loss, td_target, train)
from racelab.agents.td3 import TD3, TD3Config

# CartPole settings that learn in 3,000 steps (seed 0: greedy return 261 over 10 episodes; random: about 22).
CARTPOLE = dict(hidden=(64, 64), dropout=0.0, gamma=0.99, lr=1e-3, lr_decay=1.0, buffer_size=10_000,
                learning_starts=300, update_every=2, target_update_every=100, epsilon_decay_per="step")
TILES = dict(discrete_actions=True, frame_skip=3, max_negative_steps=10)


def tile_env(**kwargs):
    return gym.make("racelab/TileRace-v0", **{**TILES, **kwargs})


def weights(agent):
    return [t.clone() for net in (agent.q, agent.q_target) for t in net.state_dict().values()]


def same(a, b):
    return len(a) == len(b) and all(torch.equal(x, y) for x, y in zip(a, b))


# ---------------------------------------------------------------------- the pieces, by hand

def test_td_target_bootstraps_through_a_truncation_but_not_a_terminal_state():
    reward = torch.tensor([1.0, 1.0, -2.0])
    next_q = torch.tensor([[3.0, 5.0], [3.0, 5.0], [4.0, -1.0]])
    terminated = torch.tensor([0.0, 1.0, 0.0])  # row 0 continues or was truncated: the same target
    torch.testing.assert_close(td_target(reward, terminated, next_q, gamma=0.9),
                               torch.tensor([1.0 + 0.9 * 5.0, 1.0, -2.0 + 0.9 * 4.0]))


def test_double_dqn_values_the_online_networks_choice_with_the_target_network():
    reward, terminated = torch.tensor([0.5, 0.5, 0.0]), torch.tensor([0.0, 0.0, 1.0])
    online = torch.tensor([[1.0, 9.0, 0.0], [7.0, 1.0, 2.0], [0.0, 1.0, 0.0]])
    target = torch.tensor([[4.0, 2.0, 6.0], [4.0, 2.0, 6.0], [4.0, 2.0, 6.0]])
    y = double_dqn_target(reward, terminated, online, target, gamma=0.5)
    torch.testing.assert_close(y, torch.tensor([0.5 + 0.5 * 2.0, 0.5 + 0.5 * 4.0, 0.0]))
    # plain DQN takes the target's own max (6) instead
    torch.testing.assert_close(td_target(reward, terminated, target, 0.5), torch.tensor([3.5, 3.5, 0.0]))


def test_huber_loss_is_quadratic_inside_delta_and_linear_outside():
    error = torch.tensor([0.5, -2.0, 3.0])
    torch.testing.assert_close(huber_loss(error), torch.tensor((0.125 + 1.5 + 2.5) / 3))
    torch.testing.assert_close(huber_loss(error, delta=1.0), F.smooth_l1_loss(error, torch.zeros(3)))


def test_epsilon_schedule_and_learning_rate_decay():
    assert epsilon_at(0, 1.0, 0.05, 0.995) == 1.0
    assert epsilon_at(1, 1.0, 0.05, 0.995) == pytest.approx(0.995)
    assert epsilon_at(100, 1.0, 0.05, 0.995) == pytest.approx(0.995 ** 100)  # 0.606
    assert epsilon_at(597, 1.0, 0.05, 0.995) > 0.05  # ln 0.05 / ln 0.995 = 597.6
    assert epsilon_at(598, 1.0, 0.05, 0.995) == epsilon_at(10**6, 1.0, 0.05, 0.995) == 0.05
    assert decayed_lr(5e-4, 0.8, 200_000, 0) == 5e-4
    assert decayed_lr(5e-4, 0.8, 200_000, 200_000) == pytest.approx(4e-4)
    assert decayed_lr(5e-4, 0.8, 200_000, 100_000) == pytest.approx(5e-4 * 0.8 ** 0.5)


def test_epsilon_counts_episodes_by_default_or_gradient_steps():
    space, actions = gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2)
    per_episode, per_step = DQN(space, actions), DQN(space, actions, DQNConfig(epsilon_decay_per="step"))
    for agent in (per_episode, per_step):
        agent.n_updates, agent.n_episodes = 10, 2
    assert per_episode.epsilon == pytest.approx(0.995 ** 2) and per_step.epsilon == pytest.approx(0.995 ** 10)
    per_episode.end_episode(2, None)
    assert per_episode.epsilon == pytest.approx(0.995 ** 3)
    rng = np.random.default_rng(0)
    per_episode.n_episodes = 10**4  # ε = 0.05: about one action in 40 is random
    obs = np.zeros(4, np.float32)
    greedy = per_episode.act(obs)
    explored = [per_episode.explore(obs, rng) for _ in range(2000)]
    assert 0.01 < np.mean([a != greedy for a in explored]) < 0.045


# ---------------------------------------------------------------------- the frame replay

def stacked_episodes(rng, lengths, k, shape=(6, 5)):
    """Transitions (o, a, r, o', d) of frame-stacked episodes (FrameStackObservation's 'reset' padding):
    r numbers the transitions, so a sampled one can be matched to what was added."""
    out, n = [], 0
    for e, length in enumerate(lengths):
        frames = list(rng.integers(0, 256, (length + 1, *shape), dtype=np.uint8))
        padded = [frames[0]] * (k - 1) + frames
        for t in range(length):
            o, o_next = np.stack(padded[t:t + k]), np.stack(padded[t + 1:t + 1 + k])
            out.append((o, t % 3, float(n), o_next, float(t == length - 1 and e % 2 == 0), e))
            n += 1
    return out


@pytest.mark.parametrize("k", [1, 3])
def test_the_frame_buffer_gives_back_exactly_the_transitions_it_stored_also_after_wrapping(k):
    rng = np.random.default_rng(0)
    transitions = stacked_episodes(rng, [7, 1, 12, 5, 9, 2, 11], k)
    buffer = FrameReplayBuffer((k, 6, 5) if k > 1 else (6, 5), capacity=30, seed=0)
    for o, a, r, o_next, d, e in transitions:
        buffer.add(o.reshape(buffer.obs_shape), np.array([a], np.float32), r, o_next.reshape(buffer.obs_shape), d, e)
    assert buffer.n_slots == 30 and 0 < buffer.n_main < 30
    batch = buffer.sample(400)
    kept = {int(r) for r in batch["reward"]}
    oldest_alive = len(transitions) - buffer.n_main
    assert kept <= set(range(oldest_alive, len(transitions))) and len(kept) > 10  # the overwritten are never drawn
    for i, r in enumerate(batch["reward"].tolist()):
        o, a, _, o_next, d, _ = transitions[int(r)]
        assert np.array_equal(batch["obs"][i].numpy(), o) and np.array_equal(batch["next_obs"][i].numpy(), o_next)
        assert batch["action"][i] == a and batch["terminated"][i] == d
    assert batch["obs"].dtype == torch.uint8 and batch["obs"].shape == (400, k, 6, 5)


def test_the_frame_buffer_refuses_observations_that_are_not_a_frame_stack():
    buffer = FrameReplayBuffer((3, 4, 4), capacity=10)
    o = np.zeros((3, 4, 4), np.uint8)
    with pytest.raises(ValueError, match="o' does not continue o"):
        buffer.add(o, [0], 0.0, np.ones((3, 4, 4), np.uint8), 0.0)
    with pytest.raises(ValueError, match="samples its stored transitions"):
        buffer.sample(4)


def test_150k_stacked_tile_race_frames_fit_in_1_4_gb():
    """Paper 003's replay of 150,000 observations of 3 stacked 96x96 frames: each frame stored once,
    1.38 GB, a third of 150,000 stacks (4.15 GB) and a sixth of (o, o') pairs (8.3 GB)."""
    env = tile_env()
    agent = DQN(env.observation_space, env.action_space)  # paper 003's config: buffer_size 150,000
    buffer = agent.buffer
    assert isinstance(buffer, FrameReplayBuffer) and buffer.capacity == 150_000
    assert buffer.frames.nbytes == 150_000 * 96 * 96 == 1_382_400_000
    assert buffer.nbytes < 1.41e9  # + a, r, d, flags, episode ids: 3.3 MB
    stacks = 150_000 * int(np.prod(env.observation_space.shape))
    assert buffer.nbytes < 0.34 * stacks and buffer.nbytes < 0.17 * 2 * stacks


# ---------------------------------------------------------------------- networks and learning

def test_the_paper_cnn_on_tile_race_frames_and_dropout_only_in_training():
    env = tile_env()
    agent = DQN(env.observation_space, env.action_space, DQNConfig(buffer_size=100), seed=0)
    assert isinstance(agent.q, PaperCNN) and env.observation_space.shape == (3, 96, 96)
    convs = [m for m in agent.q.features if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride) for c in convs] == [(3, 8, (7, 7), (4, 4)),
                                                                                       (8, 16, (3, 3), (1, 1))]
    linears = [m for m in agent.q.head if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(256, 400), (400, 256), (256, 5)]
    assert sum(isinstance(m, torch.nn.Dropout) and m.p == 0.5 for m in agent.q.head) == 2
    obs, _ = env.reset(seed=0)
    x = torch.as_tensor(obs)[None].repeat(4, 1, 1, 1)
    assert not agent.q.training and not agent.q_target.training
    torch.testing.assert_close(agent.q(x), agent.q(x))  # eval mode: no dropout
    assert agent.act(obs) in range(5) and agent.act(obs) == agent.act(obs)
    one_frame = gym.make("racelab/TileRace-v0", discrete_actions=True, frame_stack=1)
    small = DQN(one_frame.observation_space, one_frame.action_space, DQNConfig(buffer_size=100))
    assert small.q.features[0].in_channels == 1 and small.act(one_frame.reset(seed=0)[0]) in range(5)


def test_dqn_learns_cartpole():
    agent, history = train(gym.make("CartPole-v1"), DQNConfig(**CARTPOLE), total_steps=3000, seed=0, progress=False)
    returns = evaluate(lambda o: agent.act(o), gym.make("CartPole-v1"), episodes=10, seed=1000)
    assert np.mean(returns) > 100, returns  # a random policy: about 22
    assert agent.n_episodes == len(history) and agent.n_updates == (3000 - 300) // 2


@pytest.mark.slow
@pytest.mark.parametrize("track, update_every", [("carracing", 1), ("generated", 4)])  # chapter 04's: both
def test_a_short_tile_race_run_is_the_same_run_for_the_same_seed_and_resumes_bit_for_bit(tmp_path, track, update_every):
    config = DQNConfig(batch_size=8, buffer_size=500, learning_starts=60, target_update_every=25,
                       update_every=update_every)
    common = dict(config=config, total_steps=240, seed=3, progress=False, resume_every=50)

    def tile_env():
        return gym.make("racelab/TileRace-v0", **{**TILES, "track": track})
    whole, history = train(tile_env(), log_csv=tmp_path / "whole" / "log.csv", **common)
    again, _ = train(tile_env(), **common)
    assert same(weights(whole), weights(again)) and whole.n_updates == 180 // update_every
    assert len(history) >= 3 and whole.buffer.n_main == 240

    class Crash(Exception):
        pass

    def crash_after_step_150(agent, row):  # at an episode's end, after a resume checkpoint was written
        if row["env_step"] >= 150:
            raise Crash
    resume = tmp_path / "cut" / "resume.pt"
    with pytest.raises(Crash):
        train(tile_env(), log_csv=tmp_path / "cut" / "log.csv", resume_file=resume, callback=crash_after_step_150,
              **common)
    assert resume.exists()
    resumed, _ = train(tile_env(), log_csv=tmp_path / "cut" / "log.csv", resume_file=resume, **common)
    rows = [[{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(open(tmp_path / d / "log.csv"))]
            for d in ("whole", "cut")]
    assert rows[0] == rows[1] and len(rows[0]) == len(history)
    losses = (tmp_path / "cut" / "losses.csv").read_text()
    assert losses == (tmp_path / "whole" / "losses.csv").read_text() and losses.startswith(",".join(LOSS_COLUMNS))
    assert same(weights(whole), weights(resumed)) and resumed.n_episodes == whole.n_episodes
    batch = [b["obs"] for b in (whole.buffer.sample(16), resumed.buffer.sample(16))]
    assert torch.equal(*batch)  # the buffer and its sampler came back too


# ---------------------------------------------------------------------- checkpoints

def test_checkpoint_round_trip_and_refusals(tmp_path, save_tampered):
    env = tile_env()
    agent = DQN(env.observation_space, env.action_space, DQNConfig(buffer_size=100, double_dqn=True), seed=0)
    agent.n_updates, agent.n_episodes = 7, 3
    path = agent.save(tmp_path / "dqn.pt", metadata={"env_id": "racelab/TileRace-v0"})
    back = DQN.load(path)
    assert back.config == agent.config and same(weights(back), weights(agent))
    assert (back.n_updates, back.n_episodes, back.epsilon) == (7, 3, agent.epsilon)
    assert back.observation_space == env.observation_space and back.action_space == gym.spaces.Discrete(5)
    obs, _ = env.reset(seed=1)
    assert back.act(obs) == agent.act(obs)

    def broken(change):
        data = torch.load(path, weights_only=True)
        change(data)
        save_tampered(data, tmp_path / "bad.pt")
        return tmp_path / "bad.pt"
    cases = [(lambda d: d["config"].update(gamma=2.0), "config gamma = 2.0"),
             (lambda d: d["config"].update(loss="l1"), "config loss = 'l1'"),
             (lambda d: d.update(n_episodes=-1), "n_episodes must be a count"),
             (lambda d: d["spaces"].update(action={"discrete": 0}), r"Discrete\(0\) needs 1 to"),
             (lambda d: d["spaces"]["observation"].update(dtype="int64"), "is not a Box of float32, float64 or uint8"),
             (lambda d: d["spaces"]["observation"].update(high=[[[300] * 96] * 96] * 3), "uint8: 0 to 255"),
             (lambda d: d["state_dicts"]["q"].update({"head.0.weight": torch.full((400, 256), float("nan"))}),
              "NaN or infinite")]
    for change, message in cases:
        with pytest.raises(ValueError, match=message):
            DQN.load(broken(change))
    td3 = TD3(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (1,)), TD3Config(hidden=(8,), buffer_size=10))
    with pytest.raises(ValueError, match="holds a 'td3' checkpoint, expected 'dqn'"):
        DQN.load(td3.save(tmp_path / "td3.pt"))
    with pytest.raises(ValueError, match="needs a Discrete action space"):
        DQN(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (1,)))
