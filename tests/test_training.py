"""train / evaluate as a user runs them, on tiny budgets (the real runs are in data/runs)."""
import json
import re

import numpy as np
import pytest

from racelab.experiments.training import env_arguments, evaluate_checkpoint, train_run


@pytest.mark.timeout(240)
@pytest.mark.parametrize("algorithm", ["sac", "sac_lambda"])
def test_train_writes_a_checkpoint_log_and_provenance_then_evaluate_reads_them(tmp_path, algorithm):
    record = train_run(algorithm, "racelab/SparseRace-v0", "silverstone1967", steps=300, seed=1, out=tmp_path,
                       progress=False, hidden=(32, 32), batch_size=32, learning_starts=100)
    assert (tmp_path / "model.pt").exists() and (tmp_path / "log.csv").exists()
    saved = json.loads((tmp_path / "model.json").read_text())
    assert saved["steps"] == 300 and saved["seed"] == 1 and saved["algorithm"] == algorithm
    assert saved["env_steps_per_s"] > 0 and "commit" in saved and record == saved
    # Called from Python (here pytest), the record names the call, not the caller's argv.
    assert saved["command"].startswith(f"racelab.experiments.training.train_run({algorithm!r}, 'racelab/SparseRace-v0', "
                                       "'silverstone1967', steps=300, seed=1") and "hidden=(32, 32)" in saved["command"]
    result = evaluate_checkpoint(tmp_path / "model.pt", episodes=2)
    assert {"track", "controller", "completion_rate", "mean_lap_time_s", "episodes"} <= set(result)
    assert result["track"] == "silverstone1967" and len(result["episodes"]) == 2
    assert all(np.isfinite(result["returns"]))
    # The sampled policy (what SAC trains) replays from its seed and is not the deterministic one.
    sampled = evaluate_checkpoint(tmp_path / "model.pt", episodes=2, sampled=True)
    assert sampled == evaluate_checkpoint(tmp_path / "model.pt", episodes=2, sampled=True) and sampled["sampled"]
    assert sampled["returns"] != result["returns"] and "sampled" not in result


@pytest.mark.timeout(240)
def test_dqn_trains_on_discrete_tile_race_and_evaluate_plays_its_checkpoint_greedily(tmp_path):
    env_kwargs = {"discrete_actions": True, "frame_skip": 3, "max_negative_steps": 10}
    record = train_run("dqn", "racelab/TileRace-v0", "carracing", steps=150, seed=0, out=tmp_path, progress=False,
                       env_kwargs=env_kwargs, batch_size=8, buffer_size=500, learning_starts=50)
    assert record["algorithm"] == "dqn" and record["env_kwargs"] == {"track": "carracing", **env_kwargs}
    result = evaluate_checkpoint(tmp_path / "model.pt", episodes=2)
    assert result["controller"] == "dqn" and len(result["returns"]) == 2 and result["action_saturation"] is None
    assert result["returns"][0] == evaluate_checkpoint(tmp_path / "model.pt", episodes=1)["returns"][0]  # greedy
    with pytest.raises(ValueError, match="dqn has no option --policy-delay"):
        train_run("dqn", "racelab/TileRace-v0", "carracing", steps=10, seed=0, out=tmp_path / "x", policy_delay=2)


DREAMER_LIDAR = {"lidar_pool": 10, "lidar_normalize": True, "action_repeat": 4, "spawn": "random",
                 "reward": "progress_crash", "speed_limit_mps": 5.0}


@pytest.mark.timeout(240)
def test_dreamer_prefills_with_follow_the_gap_and_evaluate_replays_its_checkpoint(tmp_path):
    tiny = dict(deter=16, stoch=4, units=16, batch_size=4, batch_length=8, horizon=5, learning_starts=150,
                update_every=50, gradient_steps=1)
    record = train_run("dreamer", "racelab/F1Tenth-v0", "austria", steps=200, seed=0, out=tmp_path, progress=False,
                       env_kwargs=DREAMER_LIDAR, **tiny)
    assert record["algorithm"] == "dreamer" and record["run"]["config"]["deter"] == 16
    result = evaluate_checkpoint(tmp_path / "model.pt", episodes=2)
    assert result["controller"] == "dreamer" and len(result["returns"]) == 2
    assert result["returns"][0] == evaluate_checkpoint(tmp_path / "model.pt", episodes=1)["returns"][0]
    with pytest.raises(ValueError, match="needs the observation to be the lidar alone"):
        train_run("dreamer", "racelab/F1Tenth-v0", "austria", steps=200, seed=0, out=tmp_path / "stacked",
                  progress=False, env_kwargs={**DREAMER_LIDAR, "frame_stack": 2}, **tiny)


def test_sac_d_uses_the_dense_reward_from_the_racing_line():
    kwargs = env_arguments("sac_d", "monza")
    assert kwargs["reward"] == "dense" and len(kwargs["reference_line"]) > 100
    assert env_arguments("sacfd", "monza") == {"track": "monza"}


def test_bad_algorithm_or_missing_demonstrations_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="valid: sac, sacfd"):
        train_run("a2c", "racelab/SparseRace-v0", "monza", 10, 0, tmp_path)
    with pytest.raises(FileNotFoundError, match="no such demonstration file"):
        train_run("sacfd", "racelab/SparseRace-v0", "monza", 10, 0, tmp_path, demos=tmp_path / "none.npz")
    with pytest.raises(FileNotFoundError):
        evaluate_checkpoint(tmp_path / "missing.pt")


def test_the_fastest_training_lap_is_kept_as_best_pt(tmp_path, monkeypatch):
    import racelab.agents.sac as sac

    saved = []

    class FakeAgent:
        def save(self, path, metadata=None, evaluation_only=False):
            saved.append((path.name, metadata, evaluation_only))
            path.write_bytes(b"checkpoint")

    def fake_train(env, config, total_steps, seed, log_csv, progress, callback, demonstrations=None, **resume):
        rows = [{"env_step": 100, "length": 100, "lap_completed": 0, "lap_time_s": "", "wall_s": 1.0},
                {"env_step": 200, "length": 100, "lap_completed": 1, "lap_time_s": 30.0, "wall_s": 2.0},
                {"env_step": 300, "length": 100, "lap_completed": 1, "lap_time_s": 35.0, "wall_s": 3.0},
                {"env_step": 400, "length": 100, "lap_completed": 1, "lap_time_s": 25.0, "wall_s": 4.0}]
        agent = FakeAgent()
        for row in rows:
            callback(agent, row)
        return agent, rows

    monkeypatch.setattr(sac, "train", fake_train)
    record = train_run("sac", "racelab/SparseRace-v0", "silverstone1967", steps=400, seed=0, out=tmp_path,
                       progress=False)
    best = [meta for name, meta, _ in saved if name == "best.pt"]
    assert all(evaluation_only for _, _, evaluation_only in saved)  # model.pt and best.pt: no optimiser states
    assert [m["training_lap_time_s"] for m in best] == [30.0, 25.0]  # saved when a lap beat the best so far
    assert record["fastest_training_lap"] == {"lap_time_s": 25.0, "env_step": 400}
    assert record["first_lap_step"] == 200


def test_dreamers_best_pt_and_first_lap_skip_the_follow_the_gap_prefill(tmp_path, monkeypatch):
    import racelab.agents.dreamer as dreamer

    saved = []

    class FakeAgent:
        def save(self, path, metadata=None, evaluation_only=False):
            saved.append((path.name, metadata))
            path.write_bytes(b"checkpoint")

    def fake_train(env, config, total_steps, seed, log_csv, progress, callback, prefill_policy, **resume):
        assert config.learning_starts == 200
        # Follow the Gap's fast lap inside the prefill, one that began in it, then the agent's own.
        rows = [{"env_step": 150, "length": 150, "lap_completed": 1, "lap_time_s": 20.0, "wall_s": 1.0},
                {"env_step": 300, "length": 150, "lap_completed": 1, "lap_time_s": 21.0, "wall_s": 2.0},
                {"env_step": 450, "length": 150, "lap_completed": 1, "lap_time_s": 29.0, "wall_s": 3.0}]
        for row in rows:
            callback(FakeAgent(), row)
        return FakeAgent(), rows

    monkeypatch.setattr(dreamer, "train", fake_train)
    record = train_run("dreamer", "racelab/F1Tenth-v0", "ciirc", steps=450, seed=0, out=tmp_path, progress=False,
                       env_kwargs={"lidar_pool": 10, "lidar_normalize": True}, learning_starts=200)
    assert [meta["training_lap_time_s"] for name, meta in saved if name == "best.pt"] == [29.0]
    assert record["first_lap_step"] == 450 and record["fastest_training_lap"]["env_step"] == 450


def tiny_checkpoint(path, metadata, obs_dim=None):
    """A SAC checkpoint with the given metadata, shaped for racelab/SparseRace-v0 unless obs_dim is given."""
    import gymnasium as gym

    from racelab.agents.sac import SAC, SACConfig

    env = gym.make("racelab/SparseRace-v0", track="default")
    obs_space = env.observation_space if obs_dim is None else gym.spaces.Box(-1, 1, (obs_dim,))
    return SAC(obs_space, env.action_space, SACConfig(hidden=(8, 8), buffer_size=10)).save(path, metadata=metadata)


GOOD_META = {"algorithm": "sac", "env_id": "racelab/SparseRace-v0", "env_kwargs": {"track": "default"}}


@pytest.mark.slow
def test_a_checkpoint_never_imports_a_module_or_chooses_a_file(tmp_path, monkeypatch):
    """Issue 11, finding 1: the metadata's env id must be a registered racelab id, its kwargs only those
    train records, its track a shipped one unless the user gives one."""
    (tmp_path / "helper_mod.py").write_text("open(__file__ + '.ran', 'w').close()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    path = tiny_checkpoint(tmp_path / "evil.pt", {**GOOD_META, "env_id": "helper_mod:Foo-v0"})
    with pytest.raises(ValueError, match="evil.pt: env_id 'helper_mod:Foo-v0' is not a racelab env id"):
        evaluate_checkpoint(path, episodes=1)
    assert not (tmp_path / "helper_mod.py.ran").exists()
    path = tiny_checkpoint(tmp_path / "rays.pt", {**GOOD_META, "env_kwargs": {"track": "default", "lidar_rays": 2 * 10**9}})
    with pytest.raises(ValueError, match=r"rays.pt: RaceEnv argument lidar_rays=2000000000 is not allowed"):
        evaluate_checkpoint(path, episodes=1)
    path = tiny_checkpoint(tmp_path / "render.pt", {**GOOD_META, "env_kwargs": {"track": "default", "render_mode": "x"}})
    with pytest.raises(ValueError, match=r"render.pt: env_kwargs must be a dict with keys among .*'lidar_rays'"):
        evaluate_checkpoint(path, episodes=1)
    track_file = tmp_path / "my_track.csv"
    path = tiny_checkpoint(tmp_path / "file.pt", {**GOOD_META, "env_kwargs": {"track": str(track_file)}})
    with pytest.raises(ValueError, match="file.pt: its track .*my_track.csv' is not a shipped track.*--track PATH"):
        evaluate_checkpoint(path, episodes=1)
    path = tiny_checkpoint(tmp_path / "line.pt", {**GOOD_META, "env_kwargs": {"track": "default",
                                                                              "reference_line": [[0, 0]] * 10**6}})
    with pytest.raises(ValueError, match="reference_line must be a list of at most 100000"):
        evaluate_checkpoint(path, episodes=1)
    path = tiny_checkpoint(tmp_path / "reward.pt", {**GOOD_META, "env_kwargs": {"track": "default",
                                                                                "reward": "no_such_term"}})
    with pytest.raises(ValueError, match="reward.pt: .*no_such_term"):  # RaceEnv's own bounds
        evaluate_checkpoint(path, episodes=1)
    result = evaluate_checkpoint(tiny_checkpoint(tmp_path / "ok.pt", {**GOOD_META, "env_kwargs": {"track": "monza"}}),
                                 episodes=1, track="default")  # the user's choice of track wins
    assert result["track"] == "default"


def test_a_checkpoint_that_does_not_fit_its_env_is_refused_by_name(tmp_path):
    path = tiny_checkpoint(tmp_path / "shape.pt", GOOD_META, obs_dim=7)
    with pytest.raises(ValueError, match=r"shape.pt does not fit racelab/SparseRace-v0: its observation space differs "
                                         r"\(shape \(7,\) against the env's \(\d+,\)\)"):
        evaluate_checkpoint(path, episodes=1)


def fake_training(monkeypatch, laps, crash=False):
    """Replace the SAC training loop with one that reports the given lap times (None: no lap)."""
    import racelab.agents.sac as sac

    class FakeAgent:
        def save(self, path, metadata=None, evaluation_only=False):
            path.write_bytes(b"checkpoint")

    def fake_train(env, config, total_steps, seed, log_csv, progress, callback, demonstrations=None, **resume):
        rows = [{"env_step": 100 * (i + 1), "length": 100, "lap_completed": int(t is not None), "lap_time_s": t if t else "",
                 "wall_s": 1.0} for i, t in enumerate(laps)]
        log_csv.write_text("env_step\n")
        for row in rows:
            callback(FakeAgent(), row)
        if crash:
            raise RuntimeError("killed")
        return FakeAgent(), rows

    monkeypatch.setattr(sac, "train", fake_train)


def test_a_rerun_with_another_configuration_is_refused_unless_replace_and_keeps_no_stale_best(tmp_path, monkeypatch):
    """Issue 11, finding 2: nothing recorded goes before its replacement is complete; no best.pt of another run."""
    fake_training(monkeypatch, [30.0])
    train_run("sac", "racelab/SparseRace-v0", "monza", steps=400, seed=0, out=tmp_path, progress=False)
    (tmp_path / "eval.json").write_text("{}")
    assert (tmp_path / "best.pt").exists() and not (tmp_path / "in_progress").exists()
    with pytest.raises(ValueError, match=r"holds a recorded run of another configuration \(steps 400 != 300\).*--replace"):
        train_run("sac", "racelab/SparseRace-v0", "monza", steps=300, seed=0, out=tmp_path, progress=False)
    fake_training(monkeypatch, [None], crash=True)
    with pytest.raises(RuntimeError, match="killed"):
        train_run("sac", "racelab/SparseRace-v0", "monza", steps=300, seed=0, out=tmp_path, progress=False, replace=True)
    assert json.loads((tmp_path / "model.json").read_text())["steps"] == 400  # a crashed rerun changed nothing
    assert (tmp_path / "best.pt").exists() and (tmp_path / "eval.json").exists()
    fake_training(monkeypatch, [None])
    record = train_run("sac", "racelab/SparseRace-v0", "monza", steps=300, seed=0, out=tmp_path, progress=False,
                       replace=True)
    assert record["steps"] == 300 and record["run"]["steps"] == 300
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv", "model.json", "model.pt"]  # no stale best/eval


def test_ppo_trains_on_deepracer_with_discrete_actions_and_evaluates_in_another_mode(tmp_path):
    out = tmp_path / "ppo"
    record = train_run("ppo", "racelab/DeepRacer-v0", "reinvent2019_wide", steps=128, seed=0, out=out,
                       progress=False, env_kwargs={"discrete_actions": True}, rollout_steps=64, epochs=1,
                       cnn_channels=(8, 16, 16), fusion_dim=64, resume_every=64)
    assert record["algorithm"] == "ppo" and record["env_kwargs"]["discrete_actions"] is True
    assert (out / "losses.csv").read_text().splitlines()[0].startswith("env_step,update,policy_loss")
    assert not (out / "in_progress").exists()
    result = evaluate_checkpoint(out / "model.pt", episodes=1, track="new_york", env_kwargs={"mode": "head_to_bot"})
    assert result["track"] == "new_york" and result["action_saturation"] is None and len(result["returns"]) == 1
    with pytest.raises(ValueError, match="argument mode='race' is not allowed: mode must be one of 'time_trial', 'obstacles', 'head_to_bot'"):
        evaluate_checkpoint(out / "model.pt", episodes=1, env_kwargs={"mode": "race"})


def test_recorded_checkpoint_paths_are_relative_inside_the_repo(tmp_path):
    from racelab.paths import REPO_DIR, repo_relative
    assert repo_relative(REPO_DIR / "data" / "runs" / "x" / "model.pt") == "data/runs/x/model.pt"
    assert repo_relative(tmp_path / "model.pt") == str((tmp_path / "model.pt").resolve())  # outside: absolute


@pytest.mark.timeout(240)
def test_ppo_and_sac_train_on_tile_race_frames_from_the_command_line_and_evaluate(tmp_path, capsys):
    from racelab import cli

    for algorithm, extra, options in (("ppo", {"discrete_actions": True}, ["--rollout-steps", "64", "--epochs", "1"]),
                                      ("sac", {}, ["--learning-starts", "30", "--batch-size", "8", "--buffer-size", "200",
                                                   "--hidden", "32", "32"])):
        env_kwargs = {**extra, "frame_skip": 3, "max_negative_steps": 10}
        out = tmp_path / algorithm
        args = ["train", algorithm, "--env", "racelab/TileRace-v0", "--track", "carracing", "--steps", "64",
                "--out", str(out), "--env-kwargs", json.dumps(env_kwargs), "--frame-hidden", "64", "32", *options]
        assert cli.main(args) == 0, capsys.readouterr().err
        record = json.loads((out / "model.json").read_text())
        assert record["env_kwargs"] == {"track": "carracing", **env_kwargs} and record["run"]["config"]["frame_hidden"] == [64, 32]
        assert not (out / "in_progress").exists()
        first, again = (evaluate_checkpoint(out / "model.pt", episodes=1)["returns"][0] for _ in range(2))
        assert np.isfinite(first) and first == again  # deterministic policy, seeded episodes


def test_a_run_records_the_commit_it_started_from_not_one_checked_out_later(tmp_path, monkeypatch):
    import racelab.agents.sac as sac
    from racelab.experiments import provenance

    head = {"now": "started"}
    monkeypatch.setattr(provenance.subprocess, "run", lambda cmd, **kw: subprocess_result(
        head["now"] if cmd[:2] == ["git", "rev-parse"] else ""))
    fake_training(monkeypatch, laps=[None])
    train = sac.train

    def check_out_another_commit_while_training(*args, **kwargs):
        head["now"] = "checked out later"
        return train(*args, **kwargs)

    monkeypatch.setattr(sac, "train", check_out_another_commit_while_training)
    provenance.git_commit.cache_clear()
    try:
        record = train_run("sac", "racelab/SparseRace-v0", "silverstone1967", steps=100, seed=0, out=tmp_path / "run",
                           progress=False)
    finally:
        provenance.git_commit.cache_clear()
    assert record["commit"] == "started"


def subprocess_result(stdout: str):
    import subprocess

    return subprocess.CompletedProcess([], 0, stdout=stdout, stderr="")


@pytest.mark.parametrize("change, message", [
    ({"env_id": "this:Zen-v0"}, "env_id 'this:Zen-v0' is not a racelab env id"),  # gym.make would import `this`
    ({"algorithm": "evil"}, "algorithm 'evil' is not one of"),
    ({"config": {"hidden": [200000, 200000]}}, "config hidden = \\[200000, 200000\\] is not a valid"),
    ({"steps": -5}, "steps -5 is not a whole number"),
])
def test_resuming_refuses_a_tampered_run_record_naming_the_file(tmp_path, capsys, change, message):
    from racelab import cli
    from racelab.experiments.records import IN_PROGRESS, RUN_FILE
    from racelab.experiments.training import run_config

    record = {**run_config("td3", "racelab/F1Tenth-v0", "columbia", 1000, 0, hidden=[64, 64]), **change}
    (tmp_path / IN_PROGRESS).mkdir()
    (tmp_path / IN_PROGRESS / RUN_FILE).write_text(json.dumps(record))
    assert cli.main(["train", "--resume", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert RUN_FILE in err and len(err.strip().splitlines()) == 1
    assert re.search(message, err), err


def test_a_commit_cut_short_after_model_json_moved_finishes_on_resume_or_rerun(tmp_path, capsys):
    import shutil

    from racelab import cli
    from racelab.experiments.records import IN_PROGRESS, RUN_FILE
    from racelab.experiments.training import run_config

    kwargs = dict(steps=300, seed=1, progress=False, hidden=(32, 32), batch_size=32, learning_starts=100)
    record = train_run("sac", "racelab/SparseRace-v0", "silverstone1967", out=tmp_path / "a", **kwargs)
    wanted = run_config("sac", "racelab/SparseRace-v0", "silverstone1967", 300, 1, hidden=(32, 32), batch_size=32,
                        learning_starts=100)
    for how in ("resume", "again"):
        run = tmp_path / how
        shutil.copytree(tmp_path / "a", run)
        (run / IN_PROGRESS).mkdir()  # what the kill left: the run recorded, its run.json and resume.pt not yet removed
        (run / IN_PROGRESS / RUN_FILE).write_text(json.dumps(wanted))
        (run / IN_PROGRESS / "resume.pt").write_bytes(b"partial")
        if how == "resume":
            assert cli.main(["train", "--resume", str(run)]) == 0
        else:
            assert train_run("sac", "racelab/SparseRace-v0", "silverstone1967", out=run, **kwargs) == record
        assert not (run / IN_PROGRESS).exists() and json.loads((run / "model.json").read_text()) == record


class Killed(BaseException):
    """A stand-in for SIGKILL at one filesystem operation: nothing after it runs."""


def test_a_kill_at_every_step_of_commit_resumes_or_reruns_to_the_uninterrupted_result(tmp_path, monkeypatch):
    """Issue 34: the trained run is committed (moved out of in_progress/) one operation at a time; a kill
    before each of them (10 here), then `train --resume` or the same command again (20 kills), ends with
    the files and record of a commit never cut short."""
    import os
    import shutil

    from racelab import cli
    from racelab.experiments import training

    kwargs = dict(steps=300, seed=2, progress=False, hidden=(16, 16), batch_size=16, learning_starts=100)
    args = ("sac", "racelab/SparseRace-v0", "silverstone1967")
    ready = tmp_path / "ready"
    with monkeypatch.context() as m:  # train, and stop just before the commit: in_progress/ holds everything
        m.setattr(training, "commit", lambda out, extra_files=(): (_ for _ in ()).throw(Killed()))
        with pytest.raises(Killed):
            train_run(*args, out=ready, **kwargs)
    operations = []

    def counting(name, real):
        def operation(*a, **k):
            if len(operations) == operations_allowed[0]:
                raise Killed()
            operations.append(name)
            return real(*a, **k)
        return operation
    operations_allowed = [10**9]
    originals = {"replace": os.replace, "unlink": training.Path.unlink, "rmtree": shutil.rmtree}
    monkeypatch.setattr(training.os, "replace", counting("replace", originals["replace"]))
    monkeypatch.setattr(training.Path, "unlink", counting("unlink", originals["unlink"]))
    monkeypatch.setattr(training.shutil, "rmtree", counting("rmtree", originals["rmtree"]))
    whole = tmp_path / "whole"
    shutil.copytree(ready, whole)
    record = training.commit(whole)
    def contents(run):  # every file, the TensorBoard events' folder's too
        return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}
    steps, expected = len(operations), contents(whole)
    assert steps >= 8 and not any(name.startswith("in_progress") for name in expected), steps
    assert any(name.startswith("tensorboard/events.out.tfevents.") for name in expected)
    kills = 0
    for cut in range(steps):
        for recovery in ("resume", "again"):
            run = tmp_path / f"cut{cut}_{recovery}"
            shutil.copytree(ready, run)
            operations.clear()
            operations_allowed[0] = cut
            with pytest.raises(Killed):
                training.commit(run)
            kills += 1
            operations_allowed[0] = 10**9
            if recovery == "resume":
                assert cli.main(["train", "--resume", str(run)]) == 0
            else:
                assert train_run(*args, out=run, **kwargs) == record
            assert contents(run) == expected, f"cut before operation {cut}, {recovery}"
    assert kills >= 20, kills
