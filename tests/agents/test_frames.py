"""Learning from TileRace-v0's frames: paper 003's CNN shared by DQN, PPO and SAC, the frame replay with
continuous actions, SAC's encoder (trained by the critics only), and short PPO and SAC runs on frames
that are the same run for a seed and resume bit for bit."""
import csv

import gymnasium as gym
import numpy as np
import pytest
import torch

import racelab  # noqa: F401  (registers the ids)
from racelab.agents import ppo, sac
from racelab.agents.dqn import DQN, DQNConfig
from racelab.agents.frames import FrameReplayBuffer, PaperCNN
from racelab.agents.ppo import PPO, PPOConfig
from racelab.agents.sac import SAC, SACConfig
from racelab.experiments.training import slim_checkpoint

TILES = dict(frame_skip=3, max_negative_steps=10)  # paper 003's frames; short episodes for the tests
SMALL_SAC = dict(hidden=(32, 32), frame_hidden=(64, 32), batch_size=8, buffer_size=400, learning_starts=20)
SMALL_PPO = dict(rollout_steps=64, minibatch_size=16, epochs=2, frame_hidden=(64, 32))


def tile_env(discrete: bool):
    return gym.make("racelab/TileRace-v0", discrete_actions=discrete, **TILES)


def tensors(*modules):
    return [t.clone() for m in modules for t in m.state_dict().values()]


def same(a, b):
    return len(a) == len(b) and all(torch.equal(x, y) for x, y in zip(a, b))


def layer_shapes(cnn: PaperCNN):
    return [(m.in_channels, m.out_channels, m.kernel_size, m.stride) for m in cnn.features if isinstance(m, torch.nn.Conv2d)]


def test_dqn_ppo_and_sac_read_tile_race_frames_with_one_paper_003_cnn():
    discrete, continuous = tile_env(True), tile_env(False)
    assert discrete.observation_space == continuous.observation_space == gym.spaces.Box(0, 255, (3, 96, 96), np.uint8)
    dqn = DQN(discrete.observation_space, discrete.action_space, DQNConfig(buffer_size=100))
    actor_critic = PPO(discrete.observation_space, discrete.action_space).net
    soft = SAC(continuous.observation_space, continuous.action_space, SACConfig(buffer_size=100))
    paper = [(3, 8, (7, 7), (4, 4)), (8, 16, (3, 3), (1, 1))]
    for cnn in (dqn.q, actor_critic.body, soft.encoder, soft.encoder_target):
        assert type(cnn) is PaperCNN and layer_shapes(cnn) == paper
    fc = [[(m.in_features, m.out_features) for m in cnn.head if isinstance(m, torch.nn.Linear)]
          for cnn in (dqn.q, actor_critic.body, soft.encoder)]
    assert fc == [[(256, 400), (400, 256), (256, 5)], [(256, 400), (400, 256)], [(256, 400), (400, 256)]]
    # PPO: one body for both heads, a categorical over the five actions; no dropout outside DQN.
    assert actor_critic.critic_body is None and actor_critic.actor_head.out_features == 5
    assert not any(isinstance(m, torch.nn.Dropout) for m in (*actor_critic.modules(), *soft.encoder.modules()))
    obs, _ = discrete.reset(seed=0)
    dist, value = actor_critic(torch.as_tensor(obs)[None])
    assert dist.probs.shape == (1, 5) and value.shape == (1,)
    agent = PPO(discrete.observation_space, discrete.action_space)
    assert agent.act(obs, deterministic=True) in range(5)
    # SAC: E_ψ is the critics' (in their optimiser), not the actor's; the action lies in the box.
    encoder = {id(p) for p in soft.encoder.parameters()}
    critic_params = {id(p) for g in soft.critic_opt.param_groups for p in g["params"]}
    actor_params = {id(p) for g in soft.actor_opt.param_groups for p in g["params"]}
    assert encoder <= critic_params and not encoder & actor_params
    action = soft.act(continuous.reset(seed=0)[0])
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)
    with pytest.raises(ValueError, match="variant 'sacbc' needs flat observations"):
        SAC(continuous.observation_space, continuous.action_space, SACConfig(variant="sacbc", buffer_size=100))
    with pytest.raises(ValueError, match="a uint8 image Box"):
        PPO(gym.spaces.Box(0, 1, (3, 8, 8, 2)), discrete.action_space)


def test_the_frame_buffer_gives_back_continuous_actions_and_round_trips():
    rng = np.random.default_rng(0)
    buffer = FrameReplayBuffer((2, 4, 4), capacity=12, seed=0, act_dim=2)
    frames = rng.integers(0, 256, (10, 4, 4), dtype=np.uint8)
    stored = {}
    for t in range(8):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        buffer.add(frames[t:t + 2], action, float(t), frames[t + 1:t + 3], 0.0, 0)
        stored[t] = action
    batch = buffer.sample(50)
    assert batch["action"].dtype == torch.float32 and batch["action"].shape == (50, 2)
    for i, r in enumerate(batch["reward"].tolist()):
        t = int(r)
        assert np.array_equal(batch["action"][i].numpy(), stored[t])
        assert np.array_equal(batch["obs"][i].numpy(), frames[t:t + 2])
    again = FrameReplayBuffer((2, 4, 4), capacity=12, act_dim=2)
    again.load_state_dict(buffer.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(buffer.sample(20).values(), again.sample(20).values()))
    # 150,000 slots of 96x96 frames and two action dimensions: 1.39 GB, as the SAC docstring says.
    big = FrameReplayBuffer((3, 96, 96), capacity=150_000, act_dim=2)
    assert 1.38e9 < big.nbytes < 1.39e9


def test_sacs_encoder_learns_from_the_critic_loss_only_and_its_target_follows_by_polyak():
    env = tile_env(False)
    agent = SAC(env.observation_space, env.action_space, SACConfig(**SMALL_SAC), seed=0)
    obs, _ = env.reset(seed=0)
    for _ in range(12):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        agent.buffer.add(obs, agent.normalize_action(action), reward, next_obs, terminated)
        obs = env.reset()[0] if terminated or truncated else next_obs
    batch = agent.buffer.sample(8)
    loss_pi, _, _ = agent.actor_loss(batch["obs"])
    loss_pi.backward()
    assert all(p.grad is None for p in agent.encoder.parameters())  # the actor's features are detached
    loss_q, _ = agent.critic_loss(batch)
    loss_q.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in agent.encoder.parameters())
    agent.critic_opt.zero_grad()
    agent.actor_opt.zero_grad()
    before, target_before = tensors(agent.encoder), tensors(agent.encoder_target)
    agent.update(batch)
    after, target_after = tensors(agent.encoder), tensors(agent.encoder_target)
    rho = agent.config.polyak
    for old, new, t_old, t_new in zip(before, after, target_before, target_after):
        torch.testing.assert_close(t_new, rho * t_old + (1 - rho) * new)  # ψ̄ ← ρ ψ̄ + (1 − ρ) ψ
    assert not same(before, after)


def crash_after(step):
    class Crash(Exception):
        pass

    def callback(agent, row):
        if row["env_step"] >= step:
            raise Crash
    return Crash, callback


def log_rows(path):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(open(path))]


@pytest.mark.timeout(240)
def test_sac_on_frames_is_the_same_run_for_a_seed_and_resumes_bit_for_bit(tmp_path, save_tampered):
    # Seed 2's episodes end at steps 11, 27, 38, 78, ...: a resume checkpoint at 38, the crash at 78.
    common = dict(config=SACConfig(**SMALL_SAC), total_steps=120, seed=2, progress=False, resume_every=30)
    whole, history = sac.train(tile_env(False), log_csv=tmp_path / "whole" / "log.csv", **common)
    nets = ("actor", "q1", "q2", "q1_target", "q2_target", "encoder", "encoder_target")
    assert whole.n_updates == 100 and whole.buffer.n_main == 120 and len(history) >= 3
    Crash, callback = crash_after(70)
    resume = tmp_path / "cut" / "resume.pt"
    with pytest.raises(Crash):
        sac.train(tile_env(False), log_csv=tmp_path / "cut" / "log.csv", resume_file=resume, callback=callback, **common)
    assert resume.exists()
    resumed, _ = sac.train(tile_env(False), log_csv=tmp_path / "cut" / "log.csv", resume_file=resume, **common)
    assert same(tensors(*(getattr(whole, n) for n in nets)), tensors(*(getattr(resumed, n) for n in nets)))
    assert log_rows(tmp_path / "whole" / "log.csv") == log_rows(tmp_path / "cut" / "log.csv")
    assert (tmp_path / "whole" / "losses.csv").read_text() == (tmp_path / "cut" / "losses.csv").read_text()
    # A checkpoint keeps the encoders; one without them is refused by name.
    path = whole.save(tmp_path / "sac.pt")
    back = SAC.load(path)
    obs, _ = tile_env(False).reset(seed=5)
    assert np.array_equal(back.act(obs, deterministic=True), whole.act(obs, deterministic=True))
    data = torch.load(path, weights_only=True)
    del data["state_dicts"]["encoder_target"]
    save_tampered(data, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="missing the key.*state_dicts.encoder_target"):
        SAC.load(tmp_path / "bad.pt")
    # The file to ship (`racelab slim`) leaves out the optimisers and the targets; it acts the same.
    slim = slim_checkpoint(path, tmp_path / "sac_slim.pt")
    assert set(torch.load(slim, weights_only=True)["state_dicts"]) == {"actor", "q1", "q2", "encoder"}
    assert slim.stat().st_size < 0.45 * path.stat().st_size
    small = SAC.load(slim)
    assert np.array_equal(small.act(obs, deterministic=True), whole.act(obs, deterministic=True))
    assert same(tensors(small.encoder_target, small.q1_target), tensors(whole.encoder, whole.q1))


def test_a_slim_dqn_checkpoint_holds_q_alone_and_acts_the_same(tmp_path):
    env = tile_env(True)
    agent = DQN(env.observation_space, env.action_space, DQNConfig(buffer_size=100), seed=0)
    with torch.no_grad():
        for p in agent.q_target.parameters():
            p.add_(1.0)  # a target that trails q
    full = agent.save(tmp_path / "model.pt", metadata={"note": "test"})
    slim = slim_checkpoint(full, tmp_path / "slim.pt")
    data = torch.load(slim, weights_only=True)
    assert set(data["state_dicts"]) == {"q"} and data["metadata"] == {"note": "test", "slimmed_from": "model.pt",
                                                                      "half": False}
    assert slim.stat().st_size < 0.55 * full.stat().st_size  # an untrained Adam holds no state yet
    loaded = DQN.load(slim)
    assert same(tensors(loaded.q), tensors(agent.q)) and same(tensors(loaded.q_target), tensors(agent.q))
    obs, _ = env.reset(seed=3)
    assert loaded.act(obs, deterministic=True) == agent.act(obs, deterministic=True)


@pytest.mark.timeout(240)
def test_ppo_on_frames_is_the_same_run_for_a_seed_and_resumes_bit_for_bit(tmp_path):
    make_env = lambda: tile_env(True)  # noqa: E731
    common = dict(config=PPOConfig(**SMALL_PPO), total_steps=192, seed=4, progress=False, resume_every=64)
    whole, history = ppo.train(make_env, log_csv=tmp_path / "whole" / "log.csv", **common)  # saved at 64 and 128
    assert whole.n_updates == 3 and len(history) >= 3
    Crash, callback = crash_after(150)
    resume = tmp_path / "cut" / "resume.pt"
    with pytest.raises(Crash):
        ppo.train(make_env, log_csv=tmp_path / "cut" / "log.csv", resume_file=resume, callback=callback, **common)
    assert resume.exists()
    resumed, _ = ppo.train(make_env, log_csv=tmp_path / "cut" / "log.csv", resume_file=resume, **common)
    assert same(tensors(whole.net), tensors(resumed.net))
    assert log_rows(tmp_path / "whole" / "log.csv") == log_rows(tmp_path / "cut" / "log.csv")
    assert (tmp_path / "whole" / "losses.csv").read_text() == (tmp_path / "cut" / "losses.csv").read_text()
    back = PPO.load(whole.save(tmp_path / "ppo.pt"))
    obs, _ = make_env().reset(seed=5)
    assert same(tensors(back.net), tensors(whole.net)) and back.act(obs, True) == whole.act(obs, True)


def test_stack_frames_is_what_frame_stack_observation_returns_step_by_step():
    import gymnasium as gym
    from gymnasium.wrappers import FrameStackObservation

    from racelab.agents.frames import stack_frames

    env = FrameStackObservation(gym.make("racelab/TileRace-v0", frame_stack=1, discrete_actions=True, frame_skip=3), 3)
    base = env.env  # the unstacked env underneath
    obs, _ = env.reset(seed=0)
    observations, frames = [obs], [obs[-1]]
    for action in (3, 3, 1, 3, 2):
        obs, *_ = env.step(action)
        observations.append(obs)
        frames.append(obs[-1])
    assert base.observation_space.shape == (96, 96)
    assert np.array_equal(stack_frames(np.array(frames), 3), np.array(observations))
    assert np.array_equal(stack_frames(np.array(frames), 1)[:, 0], np.array(frames))
