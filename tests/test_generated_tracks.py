"""racelab/F1TenthGenerated-v0: a new generated track every episode (chapter 06)."""
import json
import re

import gymnasium as gym
import numpy as np
import pytest

import racelab  # noqa: F401  (registers the ids)
from racelab import cli
from racelab.envs.generated_tracks import ENV_ID, HELD_OUT_SEEDS, generated_track
from racelab.experiments.training import check_recorded_env_kwargs, env_from_metadata

# Short narrow tracks: each is generated and walled in a fraction of a second.
SMALL = dict(track_length_m=(40.0, 45.0), track_width_m=(1.8, 2.0))
LIDAR = dict(lidar_pool=10, lidar_normalize=True, action_repeat=4, spawn="random")


def episode(env, seed=None, steps=20):
    obs, info = env.reset(seed=seed)
    trace, track_seed = [obs], info["track_seed"]
    for k in range(steps):
        obs, reward, terminated, truncated, info = env.step(np.array([0.6, 0.3 * np.sin(0.3 * k)], dtype=np.float32))
        trace.append(np.append(obs, [reward, *info["pose"]]))
        assert info["track_seed"] == track_seed
        if terminated or truncated:
            break
    return track_seed, np.concatenate(trace)


def test_spaces_are_f1tenths_for_the_same_arguments():
    for kwargs in ({}, LIDAR):
        ours, theirs = gym.make(ENV_ID, **SMALL, **kwargs), gym.make("racelab/F1Tenth-v0", **kwargs)
        assert ours.observation_space == theirs.observation_space and ours.action_space == theirs.action_space


def test_same_seed_same_track_and_episode_and_episodes_change_track_within_the_range():
    env = gym.make(ENV_ID, track_seeds=HELD_OUT_SEEDS, **SMALL, **LIDAR)
    first = episode(env, seed=3)
    following = [episode(env)[0] for _ in range(3)]  # reset() continues the env's generator
    again = episode(env, seed=3)
    fresh = episode(gym.make(ENV_ID, track_seeds=HELD_OUT_SEEDS, **SMALL, **LIDAR), seed=3)
    assert first[0] == again[0] == fresh[0]
    assert np.array_equal(first[1], again[1]) and np.array_equal(first[1], fresh[1])
    seeds = [first[0], *following]
    assert len(set(seeds)) == 4 and all(0 <= s < 1000 for s in seeds)
    assert env.unwrapped.track.name == f"random_{first[0]}"


def test_restoring_np_random_replays_the_following_tracks():
    """What the training loop's resume checkpoint does (agents/off_policy.py load_resume)."""
    env = gym.make(ENV_ID, track_seeds=HELD_OUT_SEEDS, **SMALL)
    env.reset(seed=7)
    state = env.unwrapped.np_random.bit_generator.state
    expected = [episode(env, steps=5) for _ in range(2)]
    resumed = gym.make(ENV_ID, track_seeds=HELD_OUT_SEEDS, **SMALL)
    resumed.unwrapped.np_random = np.random.Generator(np.random.PCG64())
    resumed.unwrapped.np_random.bit_generator.state = state
    for (seed, trace), (seed2, trace2) in zip(expected, [episode(resumed, steps=5) for _ in range(2)]):
        assert seed == seed2 and np.array_equal(trace, trace2)


def test_a_track_seed_names_one_track():
    a, b = generated_track(5, *SMALL.values()), generated_track.__wrapped__(5, *SMALL.values())
    assert np.array_equal(a.xy, b.xy) and 40.0 <= a.length <= 45.0 + 0.01 and 1.8 <= 2 * a.w_left[0] <= 2.0
    assert not np.array_equal(a.xy[:50], generated_track.__wrapped__(6, *SMALL.values()).xy[:50])


def test_a_named_track_is_f1tenth_on_it_step_for_step():
    ours = gym.make(ENV_ID, track="columbia", track_seeds=[0, 10], **LIDAR)
    theirs = gym.make("racelab/F1Tenth-v0", track="columbia", **LIDAR)
    for env in (ours, theirs):
        env.reset(seed=4)
    assert type(ours.unwrapped) is type(theirs.unwrapped)
    for k in range(40):
        action = np.array([0.8, 0.2 * np.cos(0.2 * k)], dtype=np.float32)
        a, b = ours.step(action), theirs.step(action)
        assert np.array_equal(a[0], b[0]) and a[1:4] == b[1:4] and "track_seed" not in a[4]
        if a[2] or a[3]:
            break
    assert k > 10  # the comparison covered some driving


@pytest.mark.parametrize("kwargs, message", [
    ({"track_seeds": (10, 10)}, re.escape("track_seeds=(10, 10) is not allowed: the range (low, high) is half-open")),
    ({"track_seeds": (-1, 10)}, r"track_seeds=\(-1, 10\) is not allowed: track_seeds must be a pair"),
    ({"track_seeds": "0-10"}, "track_seeds='0-10' is not allowed"),
    ({"track_length_m": (80.0, 50.0)}, r"track_length_m=\(80.0, 50.0\) is not allowed: .* low <= high"),
    ({"track_width_m": (1.0, 1e9)}, "track_width_m=.* in \\[0.5, 10\\]"),
    ({"track_length_m": (20.0, 40.0)}, "its low must be at least 10 x the widest track_width_m"),
    ({"lidar_pool": 7}, "lidar_pool=7 is not allowed: it must divide lidar_rays=1080"),
    ({"reference_line": [[0, 0], [1, 0], [1, 1]]}, "reference_line is not allowed with track='generated'"),
])
def test_bad_arguments_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make(ENV_ID, **kwargs)
    if "reference_line" not in kwargs and "lidar_pool" not in kwargs:  # also with a named track
        with pytest.raises(ValueError, match=message):
            gym.make(ENV_ID, track="ciirc", **kwargs)


def test_a_misspelt_argument_is_named():
    with pytest.raises(TypeError, match="unexpected keyword argument 'track_sedes'"):
        gym.make(ENV_ID, track_sedes=(0, 10))


def test_checkpoint_metadata_may_record_the_generator_only_for_its_id():
    meta = {"env_id": ENV_ID, "algorithm": "td3", "env_kwargs": {"track": "generated", "track_seeds": [0, 1000]}}
    assert env_from_metadata("m.pt", meta) == (ENV_ID, meta["env_kwargs"])
    with pytest.raises(ValueError, match="m.pt: .*track_seeds=\\[5, 1\\] is not allowed"):
        env_from_metadata("m.pt", {**meta, "env_kwargs": {"track": "generated", "track_seeds": [5, 1]}})
    with pytest.raises(ValueError, match="its track 'generated' is not a shipped track"):
        env_from_metadata("m.pt", {**meta, "env_id": "racelab/F1Tenth-v0", "env_kwargs": {"track": "generated"}})
    with pytest.raises(ValueError, match="track_seeds are arguments of racelab/F1TenthGenerated-v0, racelab/TileRace-v0 and racelab/TileRace-v1 only"):
        check_recorded_env_kwargs("--env-kwargs", {"track": "ciirc", "track_seeds": [0, 9]}, "--env-kwargs",
                                  "racelab/F1Tenth-v0")


@pytest.mark.timeout(120)
def test_train_on_generated_tracks_then_evaluate_on_a_paper_track_and_on_held_out_tracks(capsys, tmp_path):
    env_kwargs = {**LIDAR, **SMALL, "track_seeds": [0, 2], "max_time_s": 4.0}  # two tracks: little to generate
    status = cli.main(["train", "td3", "--env", ENV_ID, "--env-kwargs", json.dumps(env_kwargs), "--steps", "300",
                       "--learning-starts", "100", "--batch", "32", "--hidden", "32", "32", "--buffer-size", "1000",
                       "--out", str(tmp_path)])
    assert status == 0
    record = json.loads(capsys.readouterr().out)
    assert record["env_kwargs"]["track"] == "generated" and record["run"]["track"] == "generated"
    model = str(tmp_path / "model.pt")
    assert cli.main(["evaluate", "--checkpoint", model, "--track", "columbia", "--episodes", "1", "--json"]) == 0
    paper = json.loads(capsys.readouterr().out)
    assert paper["track"] == "columbia" and len(paper["episodes"]) == 1 and "track_seeds" not in paper
    assert cli.main(["evaluate", "--checkpoint", model, "--env-kwargs", '{"track_seeds": [0, 1000]}',
                     "--episodes", "3", "--json"]) == 0
    held_out = json.loads(capsys.readouterr().out)
    assert held_out["track"] == "generated" and len(held_out["episodes"]) == 3
    assert len(set(held_out["track_seeds"])) == 3 and all(0 <= s < 1000 for s in held_out["track_seeds"])


def test_train_refuses_the_generated_id_on_a_named_track(capsys, tmp_path):
    status = cli.main(["train", "td3", "--env", ENV_ID, "--track", "columbia", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert status == 2 and "give --track generated (its default), or --env racelab/F1Tenth-v0" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------------------------
# racelab/TileRace-v0 with track="generated" (chapter 04: CarRacing's new track every episode)
# ----------------------------------------------------------------------------------------------
TILES_ID = "racelab/TileRace-v0"


def tiles_episode(env, seed=None, steps=6):
    obs, info = env.reset(seed=seed)
    frames, returns = [obs], []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(3)  # gas
        frames.append(obs)
        returns.append(reward)
    return info["track_seed"], np.stack(frames), returns


def test_generated_tileraces_are_carracing_sized_new_each_episode_and_replay_by_seed():
    env = gym.make(TILES_ID, track="generated", track_seeds=HELD_OUT_SEEDS, discrete_actions=True, frame_skip=3)
    seed_a, frames_a, returns_a = tiles_episode(env, seed=5)
    following = [tiles_episode(env)[0] for _ in range(2)]
    assert 0 <= seed_a < 1000 and all(0 <= k < 1000 for k in following) and len({seed_a, *following}) == 3
    assert env.unwrapped.n_tiles == 300 and abs(env.unwrapped.track.length - 150.0) < 0.01
    seed_b, frames_b, returns_b = tiles_episode(env, seed=5)
    assert seed_b == seed_a and np.array_equal(frames_a, frames_b) and returns_a == returns_b
    named = gym.make(TILES_ID, discrete_actions=True, frame_skip=3)
    assert named.observation_space == env.observation_space and named.action_space == env.action_space
    assert not np.array_equal(named.reset(seed=5)[0], frames_a[0])  # another track, another picture


def test_carracing_is_generated_track_3_at_tilerace_sizes():
    from racelab.envs.setups import TILES_TRACK_LENGTH_M, TILES_TRACK_WIDTH_M
    from racelab.sim.track import load_track

    generated, shipped = generated_track(3, TILES_TRACK_LENGTH_M, TILES_TRACK_WIDTH_M), load_track("carracing")
    start = shipped.xy[0]
    assert abs(generated.length - shipped.length) < 0.01
    assert np.min(np.linalg.norm(generated.xy - start, axis=1)) < 0.05  # the same loop (the file is resampled)


def test_tilerace_generator_arguments_are_checked_and_recorded_for_its_id():
    with pytest.raises(ValueError, match="racelab/TileRace-v0 argument track_seeds"):
        gym.make(TILES_ID, track="generated", track_seeds=(5, 5))
    with pytest.raises(ValueError, match="racelab/TileRace-v0 argument track_seeds"):
        gym.make(TILES_ID, track_seeds=(5, 5))  # checked with a named track too
    check_recorded_env_kwargs("model.json", {"track": "generated", "track_seeds": [0, 1000]}, env_id=TILES_ID)
    assert env_from_metadata("m", {"env_id": TILES_ID, "algorithm": "dqn", "env_kwargs": {"track": "generated"}})[1] == {
        "track": "generated"}
