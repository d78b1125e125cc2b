"""SAC and its demonstration variants on Pendulum-v1: learning, variants, determinism, logs, checkpoints."""
import csv

import gymnasium as gym
import numpy as np
import pytest
import torch

from racelab.agents.common import DEMO, PROMOTED, evaluate, save_checkpoint
from racelab.agents.off_policy import CSV_COLUMNS
from racelab.agents.sac import SAC, VARIANT_CLASSES, VARIANTS, SACConfig, SACLambda, train

RANDOM_PENDULUM_RETURN = -1247  # mean of a uniform random policy over 20 episodes (seeds 1000..1019)


def params_finite(agent):
    nets = [agent.actor, agent.q1, agent.q2, agent.q1_target, agent.q2_target] + ([agent.disc] if isinstance(agent, SACLambda) else [])
    return all(torch.isfinite(p).all() for net in nets for p in net.parameters())


@pytest.mark.slow
def test_sac_learns_pendulum_a_little():
    # Tuned for speed: with these settings 2,500 steps gave evaluation returns between -631 and -144
    # over seeds 0-5 (a random policy: about -1250); the bar leaves a margin of about 270.
    config = SACConfig(hidden=(64, 64), batch_size=128, learning_starts=250, gradient_steps=2, gamma=0.95,
                       lr_actor=3e-3, lr_critic=3e-3, lr_alpha=3e-3)
    agent, history = train(gym.make("Pendulum-v1"), config, total_steps=2500, seed=0, progress=False)
    returns = evaluate(lambda o: agent.act(o, deterministic=True), gym.make("Pendulum-v1"), episodes=5, seed=1000)
    assert np.mean(returns) > -900, returns
    assert len(history) == 12  # 2,500 steps of 200-step episodes


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_runs_without_nans(variant, demos, tiny_config):
    agent, history = train(gym.make("Pendulum-v1"), tiny_config(variant=variant, learning_starts=200), total_steps=400,
                           seed=1, demonstrations=demos, progress=False)
    assert len(history) == 2 and all(np.isfinite(row["return"]) for row in history)
    assert params_finite(agent)
    info = agent.update(*agent.sample_batches())
    assert all(np.isfinite(v) for v in info.values()), info
    extra = {"sacbc": {"loss_bc"}, "sac_lambda": {"loss_disc"}}.get(variant, set())
    assert set(info) == {"loss_q", "loss_pi", "alpha", "loss_alpha", "q_mean"} | extra


def test_demonstrations_variant_needs_demos(tiny_config):
    with pytest.raises(ValueError, match="needs demonstrations"):
        train(gym.make("Pendulum-v1"), tiny_config(variant="sacbc"), total_steps=10, progress=False)


def test_non_box_spaces_and_unknown_variant_are_refused(tiny_config):
    box = gym.spaces.Box(-1, 1, (2,))
    with pytest.raises(ValueError, match="Box action space"):
        SAC(box, gym.spaces.Discrete(3), tiny_config())
    with pytest.raises(ValueError, match="unknown variant"):
        SAC(box, box, tiny_config(variant="td3"))


def test_actions_are_rescaled_to_the_env_bounds(tiny_config):
    space = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 10.0], np.float32))
    agent = SAC(gym.spaces.Box(-1, 1, (3,)), space, tiny_config())
    actions = np.array([agent.act(np.random.default_rng(i).normal(size=3)) for i in range(200)])
    assert space.contains(actions[0].astype(np.float32)) and actions.shape == (200, 2)
    assert actions[:, 1].max() > 5.5 and actions[:, 1].min() < 4.5  # spread over [0, 10], not [-1, 1]
    np.testing.assert_allclose(agent.normalize_action(np.array([2.0, 0.0])), [1.0, -1.0])
    np.testing.assert_allclose(agent.to_env_action(np.array([0.0, 0.5], np.float32)), [0.0, 7.5])


def test_sacfd_starts_with_the_demos_in_the_buffer_and_overwrites_them(demos, tiny_config):
    n = len(demos["obs"])
    agent = SAC(gym.spaces.Box(-8, 8, (3,)), gym.spaces.Box(-2, 2, (1,)), tiny_config(variant="sacfd",
                buffer_size=n + 50), demonstrations=demos)
    b = agent.buffer
    assert b.n_main == n and b.n_demo == 0 and (b.label[:n] == DEMO).all()
    np.testing.assert_array_equal(b.obs[:n], demos["obs"].astype(np.float32))
    np.testing.assert_allclose(b.action[:n, 0], demos["action"][:, 0] / 2.0, atol=1e-6)  # stored in [-1, 1]
    batch, demo_batch = agent.sample_batches()
    assert demo_batch is None and batch["obs"].shape == (64, 3)
    for i in range(100):  # the ring has 50 free slots: the 50 oldest demonstrations are then overwritten
        b.add(np.full(3, 9.0), [0.0], 0.0, np.zeros(3), False, episode=i)
    assert (b.label[:b.n_main] == DEMO).sum() == n - 50


def test_every_demo_variant_starts_with_the_demos_in_the_critics_buffer(demos, tiny_config):
    """Paper 000 Table II: the replay buffer starts with the demonstrations; SACBC keeps a fixed copy too."""
    space_o, space_a = gym.spaces.Box(-8, 8, (3,)), gym.spaces.Box(-2, 2, (1,))
    n = len(demos["obs"])
    plain = SAC(space_o, space_a, tiny_config(variant="sac"), demonstrations=demos)
    assert plain.buffer.n_main == 0 and plain.buffer.n_demo == 0
    sacbc = SAC(space_o, space_a, tiny_config(variant="sacbc"), demonstrations=demos)
    assert sacbc.buffer.n_main == n and sacbc.buffer.n_demo == n
    sac_lambda = SAC(space_o, space_a, tiny_config(variant="sac_lambda"), demonstrations=demos)
    b = sac_lambda.buffer
    assert b.n_main == n and b.n_demo == 0 and b.n_positive == n  # the ring's DEMO slots are the positives


def test_sacbc_loss_decreases_on_a_fixed_demo_batch(tiny_config):
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(200, 3))
    demos = {"obs": obs, "action": np.where(obs[:, :1] > 0, 1.6, -1.6), "reward": np.zeros(200),
             "next_obs": rng.normal(size=(200, 3)), "terminated": np.zeros(200, bool),
             "truncated": np.zeros(200, bool), "episode_id": np.zeros(200, int)}

    def bc_losses(bc_weight, updates=80):
        torch.manual_seed(0)
        agent = SAC(gym.spaces.Box(-8, 8, (3,)), gym.spaces.Box(-2, 2, (1,)),
                    tiny_config(variant="sacbc", bc_weight=bc_weight, lr_actor=1e-3), demonstrations=demos, seed=0)
        for i in range(200):
            agent.buffer.add(rng.normal(size=3), [0.3], -1.0, np.zeros(3), False, 0)
        batch, demo = agent.buffer.sample(64, "main"), agent.buffer.sample(64, "demo")
        first = agent.update(batch, demo)["loss_bc"]
        return first, [agent.update(batch, demo)["loss_bc"] for _ in range(updates)][-1]

    first, last = bc_losses(1.0)  # about 0.6 -> 0.06
    assert last < 0.4 * first, (first, last)
    assert last < 0.4 * bc_losses(0.0)[1]  # the decrease comes from the BC term, not from the SAC losses


class FakeLaps(gym.Wrapper):
    """Pendulum that reports a lap time in info at the end of each episode (as racelab envs do)."""

    def __init__(self, env, lap_times):
        super().__init__(env)
        self.lap_times, self.episode = list(lap_times), -1

    def reset(self, **kw):
        self.episode += 1
        return self.env.reset(**kw)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        lap = self.lap_times[self.episode]
        info["lap_times"] = [lap] if (terminated or truncated) and lap is not None else []
        return obs, reward, terminated, truncated, info


def test_csv_log_without_and_with_lap_information(tmp_path, demos, tiny_config):
    path = tmp_path / "logs" / "sac.csv"
    _, history = train(gym.make("Pendulum-v1"), tiny_config(learning_starts=400), total_steps=450, seed=0, log_csv=path,
                       progress=False)
    rows = list(csv.DictReader(open(path)))
    assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == 2 == len(history)
    assert [int(r["env_step"]) for r in rows] == [200, 400] and rows[1]["episode"] == "1"
    assert rows[0]["lap_completed"] == rows[0]["lap_time_s"] == ""
    assert float(rows[0]["return"]) == pytest.approx(history[0]["return"])

    env = FakeLaps(gym.make("Pendulum-v1"), [25.0, None, 35.0])  # demos' mean lap time: 30 s
    agent, history = train(env, tiny_config(variant="sac_lambda", learning_starts=500), total_steps=600, seed=0,
                           demonstrations=demos, log_csv=path, progress=False)
    rows = list(csv.DictReader(open(path)))
    assert [(r["lap_completed"], r["lap_time_s"]) for r in rows] == [("1", "25.0"), ("0", ""), ("1", "35.0")]
    b = agent.buffer
    assert agent.lap_time_threshold == 30.0
    assert set(b.episode[b.label == PROMOTED]) == {0} and (b.label == PROMOTED).sum() == 200


def test_callback_can_stop_training(tiny_config):
    seen = []
    _, history = train(gym.make("Pendulum-v1"), tiny_config(learning_starts=300), total_steps=1000, seed=0,
                       progress=False, callback=lambda agent, row: seen.append(row) or row["episode"] == 1)
    assert len(history) == 2 and seen == history


@pytest.mark.parametrize("variant", ["sac", "sac_lambda"])
def test_save_load_round_trip_gives_identical_actions(tmp_path, variant, demos, tiny_config):
    agent, _ = train(gym.make("Pendulum-v1"), tiny_config(variant=variant), total_steps=250, seed=0,
                     demonstrations=demos, progress=False)
    path = agent.save(tmp_path / "agent.pt", metadata={"env": "Pendulum-v1", "steps": 250})
    loaded = SAC.load(path)
    obs = [np.random.default_rng(i).normal(size=3).astype(np.float32) for i in range(5)]
    for o in obs:
        np.testing.assert_array_equal(agent.act(o, deterministic=True), loaded.act(o, deterministic=True))
        torch.manual_seed(7)
        a = agent.act(o)
        torch.manual_seed(7)
        np.testing.assert_array_equal(a, loaded.act(o))
    assert loaded.config == agent.config and loaded.metadata == {"env": "Pendulum-v1", "steps": 250}
    assert loaded.eta == agent.eta and loaded.alpha.item() == agent.alpha.item() and loaded.n_updates == agent.n_updates
    if variant == "sac_lambda":
        o, a = torch.as_tensor(np.stack(obs)), torch.zeros(5, 1)
        lp = torch.zeros(5)
        assert torch.equal(agent.disc(o, a, lp), loaded.disc(o, a, lp))


def test_loading_bad_checkpoints_raises_clear_errors(tmp_path, tiny_config, save_tampered):
    missing = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        SAC.load(missing)

    good = SAC(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (1,)), tiny_config()).save(tmp_path / "good.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="truncated.pt.*cannot be read"):
        SAC.load(truncated)

    other = save_checkpoint(tmp_path / "dqn.pt", "dqn", {}, {"q": {}})
    with pytest.raises(ValueError, match="dqn.pt holds a 'dqn' checkpoint, expected 'sac'"):
        SAC.load(other)

    foreign = tmp_path / "foreign.pt"
    save_tampered({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ValueError, match="foreign.pt is not a racelab checkpoint"):
        SAC.load(foreign)

    ckpt = torch.load(good, weights_only=True)
    del ckpt["state_dicts"]["actor"]
    save_tampered(ckpt, tmp_path / "no_actor.pt")
    with pytest.raises(ValueError, match=r"no_actor.pt is missing the key 'state_dicts.actor'"):
        SAC.load(tmp_path / "no_actor.pt")

    ckpt = torch.load(good, weights_only=True)
    del ckpt["spaces"]
    save_tampered(ckpt, tmp_path / "no_spaces.pt")
    with pytest.raises(ValueError, match=r"no_spaces.pt is missing the key 'spaces'"):
        SAC.load(tmp_path / "no_spaces.pt")


def test_tanh_gaussian_log_prob_matches_torch_distributions(tiny_config):
    from torch.distributions import Normal, TransformedDistribution
    from torch.distributions.transforms import TanhTransform

    agent = SAC(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (2,)), tiny_config())
    obs = torch.randn(32, 3)
    with torch.no_grad():
        action, logp = agent.actor(obs)
        mu, log_std = agent.actor._dist(obs)
        reference = TransformedDistribution(Normal(mu, log_std.exp()), TanhTransform()).log_prob(action).sum(-1)
        again = agent.actor.log_prob(obs, action)
    inside = action.abs().max(-1).values < 0.99  # away from the atanh clip of log_prob
    assert inside.sum() > 16
    torch.testing.assert_close(logp, reference, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(again[inside], logp[inside], rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize("variant", ["sac", "sac_lambda"])
def test_the_actor_step_writes_no_gradient_into_the_critics_or_discriminator(variant, demos, tiny_config):
    """After `update`, the critics' (and D's) .grad are exactly those of their own losses: L_π moved only θ."""
    import copy

    agent = SAC(gym.spaces.Box(-8, 8, (3,)), gym.spaces.Box(-2, 2, (1,)), tiny_config(variant=variant),
                demonstrations=demos, seed=0)
    rng = np.random.default_rng(0)
    for i in range(100):
        agent.buffer.add(rng.normal(size=3), rng.uniform(-1, 1, 1), -1.0, rng.normal(size=3), False, i)
    batch, demo = agent.buffer.sample(64, "main"), agent.buffer.sample(64, "positive") if variant != "sac" else None
    alone = copy.deepcopy(agent)
    torch.manual_seed(0)
    agent.update(batch, demo)
    torch.manual_seed(0)
    if isinstance(alone, SACLambda):  # update's first step, which the critic loss then sees
        alone.discriminator_loss(batch, demo).backward()
        alone.disc_opt.step()
    alone.critic_loss(batch)[0].backward()
    for name in ("q1", "q2") + (("disc",) if variant == "sac_lambda" else ()):
        for p, q in zip(getattr(agent, name).parameters(), getattr(alone, name).parameters()):
            assert torch.equal(p.grad, q.grad), name
    assert all(p.requires_grad for p in agent.q1.parameters())  # unfrozen again for the next critic step


def test_checkpoints_with_non_finite_weights_or_out_of_bounds_configs_are_refused_by_name(tmp_path, tiny_config,
                                                                                        save_tampered):
    agent = SAC(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (1,)), tiny_config())
    with torch.no_grad():
        agent.actor.mu.weight[0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"nan.pt: actor.mu.weight holds NaN or infinite weights"):
        SAC.load(agent.save(tmp_path / "nan.pt"))
    with torch.no_grad():
        agent.actor.mu.weight[0, 0] = 3e38  # finite, but a diverged run's (it overflows at the first act)
    with pytest.raises(ValueError, match=r"huge.pt: actor.mu.weight holds weights of size 3e\+38, beyond 1e\+06"):
        SAC.load(agent.save(tmp_path / "huge.pt"))
    data = torch.load(agent.save(tmp_path / "ints.pt"), weights_only=True)
    data["state_dicts"]["actor"]["mu.weight"] = data["state_dicts"]["actor"]["mu.weight"].long()
    save_tampered(data, tmp_path / "ints.pt")
    with pytest.raises(ValueError, match=r"ints.pt: actor.mu.weight is stored as torch.int64, not floating point"):
        SAC.load(tmp_path / "ints.pt")

    good = SAC(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (1,)), tiny_config()).save(tmp_path / "good.pt")
    for change, message in (({"config": {"hidden": [10**9]}}, r"wide.pt: config hidden = \[1000000000\]"),
                            ({"config": {"buffer_size": 10**12}}, "wide.pt: config buffer_size"),
                            ({"spaces": {"low": [0.0] * 2, "high": [1.0] * 3, "dtype": "float32"}}, "observation space"),
                            ({"state_dicts": {"save": {}}}, r"state dicts \['save'\]")):
        ckpt = torch.load(good, weights_only=True)
        key, value = next(iter(change.items()))
        if key == "spaces":
            ckpt["spaces"]["observation"] = value
        else:
            ckpt[key].update(value)
        save_tampered(ckpt, tmp_path / "wide.pt")
        with pytest.raises(ValueError, match=message):
            SAC.load(tmp_path / "wide.pt")


def test_a_pickle_a_directory_a_pipe_or_a_text_file_is_refused_saying_what_it_is(tmp_path, save_tampered):
    import os

    from racelab.agents.common import FORMAT, load_checkpoint

    class Runs:
        def __reduce__(self):
            return (os.remove, (str(tmp_path / "canary"),))

    (tmp_path / "canary").write_text("still here")
    save_tampered({"format": FORMAT, "payload": Runs()}, tmp_path / "pickle.pt")
    with pytest.raises(ValueError, match="holds Python objects beyond tensors.*nothing in it was run") as refused:
        load_checkpoint(tmp_path / "pickle.pt", None)
    assert "weights_only=False" not in str(refused.value) and (tmp_path / "canary").exists()
    with pytest.raises(ValueError, match="is not a file \\(a directory\\)"):
        load_checkpoint(tmp_path, None)
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(ValueError, match="is not a file \\(a device or pipe\\)"):
        load_checkpoint(tmp_path / "fifo", None)
    (tmp_path / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    os.symlink(tmp_path / "passwd", tmp_path / "link.pt")
    with pytest.raises(ValueError, match="link.pt cannot be read: it is not a file torch.save wrote"):
        load_checkpoint(tmp_path / "link.pt", None)


def test_a_full_disk_is_named_as_such_and_the_previous_checkpoint_stays(tmp_path, monkeypatch, tiny_config):
    agent = SAC(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (1,)), tiny_config())
    path = agent.save(tmp_path / "model.pt")
    before = path.read_bytes()

    def full(*args, **kwargs):  # what torch's zip writer raises when the disk fills
        raise RuntimeError("[enforce fail at inline_container.cc:778] . PytorchStreamWriter failed writing file data/3: "
                           "file write failed")
    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(OSError, match="no space left on the device writing .*model.pt"):
        agent.save(path)
    assert path.read_bytes() == before


def test_a_checkpoint_that_would_need_a_huge_network_or_replay_is_refused_before_allocating(tmp_path, tiny_config,
                                                                                            save_tampered):
    from racelab.agents.td3 import TD3, TD3Config

    good = TD3(gym.spaces.Box(-1, 1, (100,)), gym.spaces.Box(-1, 1, (1,)), TD3Config(hidden=(8, 8), buffer_size=10))
    data = torch.load(good.save(tmp_path / "good.pt"), weights_only=True)
    wide = {**data, "spaces": {**data["spaces"], "observation": {"low": [-1.0] * 10**6, "high": [1.0] * 10**6,
                                                                 "dtype": "float32"}},
            "config": {**data["config"], "hidden": [4096, 8]}}
    save_tampered(wide, tmp_path / "wide.pt")
    with pytest.raises(ValueError, match=r"wide.pt: a first layer of 1,000,000 inputs x 4,096 units"):
        TD3.load(tmp_path / "wide.pt")
    save_tampered({**data, "config": {**data["config"], "buffer_size": 10**8}}, tmp_path / "replay.pt")
    with pytest.raises(ValueError, match=r"replay.pt: a replay buffer of 100,000,000 slots needs .* GiB"):
        TD3.load(tmp_path / "replay.pt")


def test_a_small_checkpoint_whose_config_asks_for_large_networks_is_refused_before_they_are_built(tmp_path,
                                                                                                  save_tampered):
    """Issue 34: the networks are built on torch's meta device first and the file's tensors compared with
    them; a 4 KB file asking for four 4096-unit layers (1 GB of SAC networks) is refused, and the process
    never holds them."""
    import subprocess
    import sys

    small = SAC(gym.spaces.Box(-1, 1, (4,)), gym.spaces.Box(-1, 1, (1,)), SACConfig(hidden=(8, 8), buffer_size=10))
    data = torch.load(small.save(tmp_path / "small.pt"), weights_only=True)
    save_tampered({**data, "config": {**data["config"], "hidden": [4096] * 4}}, tmp_path / "big.pt")
    probe = ("import resource, sys\nfrom racelab.agents.sac import SAC\n"
             "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\ntry:\n    SAC.load(sys.argv[1])\n"
             "except ValueError as err:\n    print(err)\n"
             "print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024)\n")
    out = subprocess.run([sys.executable, "-c", probe, str(tmp_path / "big.pt")], capture_output=True, text=True,
                         timeout=120).stdout.splitlines()
    assert "big.pt: actor.trunk.0.weight has shape (8, 4), but its config and spaces make it (4096, 4)" in out[0], out
    assert int(out[-1]) < 300  # MB of peak memory the load added: not the 1 GB of networks


@pytest.mark.parametrize("variant", VARIANTS)
def test_each_variant_is_its_own_class_built_from_its_config_and_loaded_as_itself(variant, tmp_path):
    """SAC(..., config) builds the variant's class, a subclass of SAC that overrides what it changes;
    a checkpoint loads as that class again, and a class refuses another variant's config."""
    import gymnasium as gym

    obs, act = gym.spaces.Box(-1, 1, (4,), np.float32), gym.spaces.Box(-1, 1, (2,), np.float32)
    agent = SAC(obs, act, SACConfig(variant=variant, hidden=(8, 8), disc_hidden=(8, 8)))
    assert type(agent) is VARIANT_CLASSES[variant] and isinstance(agent, SAC) and agent.variant == variant
    agent.save(tmp_path / "a.pt")
    assert type(SAC.load(tmp_path / "a.pt")) is VARIANT_CLASSES[variant]
    other = next(v for v in VARIANTS if v != variant)
    if variant == "sac":  # SAC itself builds whichever variant its config names
        assert type(SAC(obs, act, SACConfig(variant=other))) is VARIANT_CLASSES[other]
    else:
        with pytest.raises(ValueError, match=f"is the variant {variant!r}, not {other!r}"):
            VARIANT_CLASSES[variant](obs, act, SACConfig(variant=other))
