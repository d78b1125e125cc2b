"""The command line as a user runs it: python -m racelab ..."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from racelab.sim.track import load_track, track_names

ROOT = Path(__file__).resolve().parent.parent


def racelab(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "racelab", *args], cwd=cwd or ROOT, capture_output=True,
                          text=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"})


def test_tracks_json_lists_every_shipped_track():
    result = racelab("tracks", "--json")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)
    assert [r["name"] for r in rows] == track_names()
    for row in rows:
        assert set(row) == {"name", "length_m", "min_width_m", "max_width_m", "clockwise"}
        assert row["length_m"] == pytest.approx(load_track(row["name"]).length, abs=1e-3)


def test_tracks_check_accepts_a_good_file_and_names_the_line_of_a_broken_one(tmp_path):
    good = tmp_path / "good.csv"
    load_track("default").to_csv(good)
    assert racelab("tracks", "--check", str(good)).returncode == 0
    lines = good.read_text().splitlines()
    lines[5] = lines[5].replace(",", ", nan,", 1).rsplit(",", 1)[0]
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    result = racelab("tracks", "--check", str(bad))
    assert result.returncode == 1
    assert f"{bad}:6:" in result.stderr


def test_drive_json_has_the_documented_shape(tmp_path):
    out = tmp_path / "drive.png"
    result = racelab("drive", "--controller", "pure_pursuit", "--track", "ciirc", "--episodes", "2", "--json",
                     "--plot", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert {"track", "controller", "completion_rate", "mean_lap_time_s", "episodes"} <= set(summary)
    assert summary["track"] == "ciirc" and summary["completion_rate"] == 1.0
    assert len(summary["episodes"]) == 2
    assert set(summary["episodes"][0]) == {"completed", "lap_time_s", "progress", "crashed", "ended_by", "steps",
                                           "top_speed"}
    assert out.stat().st_size > 10_000


@pytest.mark.parametrize("args, message", [
    (("drive", "--controller", "lqr", "--track", "ciirc"), "valid names: ftg, pure_pursuit, mpc"),
    (("drive", "--controller", "ftg", "--track", "monaco"), "known tracks"),
    (("drive", "--controller", "pure_pursuit", "--line", "fast"), "valid lines"),
])
def test_bad_names_list_the_valid_ones(args, message):
    result = racelab(*args)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr


def test_quickstart_prints_lap_times_and_writes_the_figure(tmp_path):
    result = racelab("quickstart", "--out", "lap.png", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.count("lap time") == 2
    assert (tmp_path / "lap.png").stat().st_size > 10_000


def test_bench_prints_steps_per_second_json():
    result = racelab("bench", "physics_only", "f1tenth_lidar1080", "--steps", "300", "--json")
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    assert set(figures) == {"physics_only", "f1tenth_lidar1080"}
    assert all(np.isfinite(f["steps_per_s"]) and f["steps_per_s"] > 0 for f in figures.values())


# ----------------------------------------------------------------------------------------------
# In-process: bad input is refused before any work, in one line on stderr, with exit status 2
# ----------------------------------------------------------------------------------------------
from racelab import cli  # noqa: E402
from racelab.agents.sac import SACConfig  # noqa: E402

WORK = {  # the function each command's work starts with
    "racelab.experiments.drive": "drive", "racelab.experiments.baseline": "baseline_table",
    "racelab.experiments.demos": "collect_mpc_demonstrations", "racelab.experiments.training": "train_run",
    "racelab.experiments.bench": "run", "racelab.experiments.quickstart": "quickstart",
    "racelab.experiments.runner": "sweep",
}


@pytest.fixture
def work(monkeypatch):
    """Replace every command's work by a recorder: the list of (function, kwargs) calls it got."""
    import importlib

    calls = []
    for module, name in WORK.items():
        def record(*args, _name=name, **kwargs):
            calls.append((_name, args, kwargs))
            return {}
        monkeypatch.setattr(importlib.import_module(module), name, record)
    monkeypatch.setattr("racelab.experiments.training.evaluate_checkpoint", lambda *a, **k: calls.append(("evaluate",)))
    return calls


def run_cli(capsys, *args) -> tuple[int, str, str]:
    status = cli.main(list(args))
    out = capsys.readouterr()
    return status, out.out, out.err


def refused(capsys, work, *args) -> str:
    """Run the command; check it failed with one line on stderr, no traceback and no work done."""
    status, _, err = run_cli(capsys, *args)
    assert status == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("error:") and "Traceback" not in err, err
    assert work == [], "the work started before the input was checked"
    return err


@pytest.mark.parametrize("args, option", [
    (("drive", "--controller", "ftg", "--episodes", "0"), "--episodes"),
    (("drive", "--controller", "ftg", "--episodes", "-1"), "--episodes"),
    (("drive", "--controller", "ftg", "--seed", "-3"), "--seed"),
    (("baseline", "--runs", "0"), "--runs"),
    (("bench", "--steps", "0"), "--steps"),
    (("evaluate", "--checkpoint", "model.pt", "--episodes", "0"), "--episodes"),
    (("demos", "--track", "ciirc", "--episodes", "0", "--out", "d.npz"), "--episodes"),
    (("train", "sac", "--steps", "-5", "--out", "run"), "--steps"),
    (("train", "sac", "--steps", "0", "--out", "run"), "--steps"),
    (("sweep", "chapter08", "--jobs", "0"), "--jobs"),
    (("train", "sac", "--out", "run", "--batch", "0"), "--batch"),
    (("train", "sac", "--out", "run", "--gamma", "1.5"), "--gamma"),
    (("train", "sac", "--out", "run", "--lam", "nan"), "--lam"),
    (("train", "sac", "--out", "run", "--hidden", "64", "0"), "--hidden"),
])
def test_counts_out_of_range_are_refused_before_any_work(capsys, work, tmp_path, monkeypatch, args, option):
    monkeypatch.chdir(tmp_path)
    err = refused(capsys, work, *args)
    assert option in err
    assert list(tmp_path.iterdir()) == []  # no output file or run directory was made


def test_report_of_an_unknown_experiment_names_the_known_ones(capsys, work):
    assert "unknown experiment 'bogus'; known: chapter04, chapter05, chapter06, chapter07, chapter08" in refused(capsys, work, "report", "bogus")
    assert "unknown experiment" in refused(capsys, work, "sweep", "bogus")


@pytest.fixture
def unwritable(tmp_path):
    """A folder this process cannot write into: a read-only folder, or, for root (who writes
    anywhere), /sys (sysfs refuses new files even to root)."""
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o555)
    found = next((c for c in (folder, Path("/sys")) if cli.unwritable(c) is not None), None)
    if found is None:
        folder.chmod(0o755)
        pytest.skip("no unwritable folder here")
    yield found
    folder.chmod(0o755)


@pytest.mark.parametrize("command, option", [
    (("baseline",), "--out"), (("drive", "--controller", "ftg"), "--plot"), (("demos", "--track", "ciirc"), "--out"),
    (("quickstart",), "--out"), (("train", "sac"), "--out"), (("baseline",), "--plot"),
])
def test_an_output_that_cannot_be_written_is_refused_before_any_work(capsys, work, tmp_path, unwritable, command,
                                                                      option):
    name = {"train": "run"}.get(command[0], "out.npz" if command[0] == "demos" else "out.png")
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    err = refused(capsys, work, *command, option, str(unwritable / "new" / name))
    assert "cannot write" in err and str(unwritable) in err
    err = refused(capsys, work, *command, option, str(a_file / name))  # a file where a folder should be
    assert f"{a_file} is a file" in err


def test_train_out_that_is_a_file_is_refused_and_left_alone(capsys, work, tmp_path):
    out = tmp_path / "model.txt"
    out.write_text("keep me")
    assert f"{out} is a file" in refused(capsys, work, "train", "sac", "--out", str(out))
    assert out.read_text() == "keep me"


def test_train_with_an_unknown_track_makes_no_run_directory(capsys, work, tmp_path):
    assert "unknown track 'monaco'" in refused(capsys, work, "train", "sac", "--track", "monaco",
                                                "--out", str(tmp_path / "run"))
    assert not (tmp_path / "run").exists()


def test_outputs_go_into_new_folders(capsys, work, monkeypatch, tmp_path):
    monkeypatch.setattr("racelab.experiments.baseline.baseline_table", lambda **kwargs: [])
    out = tmp_path / "new" / "sub" / "baseline.json"
    status, _, err = run_cli(capsys, "baseline", "--out", str(out))
    assert status == 0, err
    assert json.loads(out.read_text())["rows"] == []


def test_an_unexpected_error_is_one_line_and_debug_shows_the_traceback(capsys, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("the simulator broke\nsecond line")

    monkeypatch.setattr("racelab.experiments.drive.drive", broken)
    status, _, err = run_cli(capsys, "drive", "--controller", "ftg")
    assert status == 2
    assert err == "error: RuntimeError: the simulator broke; second line (--debug shows the traceback)\n"
    for args in (("--debug", "drive", "--controller", "ftg"), ("drive", "--controller", "ftg", "--debug")):
        with pytest.raises(RuntimeError, match="the simulator broke"):
            cli.main(list(args))


def test_a_usage_error_is_one_line(capsys, work):
    assert "--controller" in refused(capsys, work, "drive")
    assert "invalid choice" in refused(capsys, work, "fly")


# ----------------------------------------------------------------------------------------------
# train: every SACConfig field is an option
# ----------------------------------------------------------------------------------------------
def test_every_sacconfig_field_is_a_train_option_with_the_dataclass_help(tmp_path):
    from dataclasses import fields

    train = cli.build_parser()._subparsers._group_actions[0].choices["train"]
    train.parse_args(["sac", "--out", str(tmp_path)])  # the SACConfig options are added on first use
    options = {action.dest: action for action in train._actions}
    for f in fields(SACConfig):
        if f.name == "variant":  # the positional algorithm sets it
            assert f"config.{f.name}" not in options
            continue
        action = options[f"config.{f.name}"]
        assert f"--{f.name.replace('_', '-')}" in action.option_strings
        assert action.help.startswith(f.metadata["help"].replace("%", "%%"))


def test_train_passes_the_given_config_fields_and_keeps_the_old_option_names(capsys, work, tmp_path):
    status, _, err = run_cli(capsys, "train", "sac_lambda", "--out", str(tmp_path / "run"), "--steps", "500",
                             "--hidden", "64", "64", "--batch", "32", "--lam", "0.5", "--disc-hidden", "16",
                             "--no-autotune", "--pu-nonnegative", "--lap-time-threshold", "21.5", "--update-every", "4")
    assert status == 0, err
    (name, args, kwargs), = work
    assert name == "train_run" and args[0] == "sac_lambda" and args[3] == 500
    config = {k: v for k, v in kwargs.items() if k not in ("demos", "replace", "env_kwargs")}
    assert config == {"hidden": (64, 64), "batch_size": 32, "lam": 0.5, "disc_hidden": (16,), "autotune": False,
                      "pu_nonnegative": True, "lap_time_threshold": 21.5, "update_every": 4}
    SACConfig(**config)  # every option maps onto a field


def test_every_td3config_field_is_a_train_option_and_a_foreign_field_is_refused(capsys, work, tmp_path):
    from dataclasses import fields

    from racelab.agents.td3 import TD3Config
    from racelab.experiments.training import agent_config

    status, _, err = run_cli(capsys, "train", "td3", "--out", str(tmp_path / "run"), "--policy-delay", "3",
                             "--exploration-noise", "0", "--hidden", "32", "--env", "racelab/F1Tenth-v0",
                             "--env-kwargs", '{"lidar_pool": 10}')
    assert status == 0, err
    (name, args, kwargs), = work
    assert kwargs["env_kwargs"] == {"lidar_pool": 10}
    config = {k: v for k, v in kwargs.items() if k not in ("demos", "replace", "env_kwargs")}
    assert agent_config("td3", config) == TD3Config(policy_delay=3, exploration_noise=0.0, hidden=(32,))
    train = cli.build_parser()._subparsers._group_actions[0].choices["train"]
    train.parse_args(["td3", "--out", str(tmp_path)])  # the config options are added on first use
    options = {action.dest for action in train._actions}
    assert {f"config.{f.name}" for f in fields(TD3Config)} <= options
    with pytest.raises(ValueError, match=r"td3 has no option --lam \(TD3Config fields: hidden, gamma"):
        agent_config("td3", {"lam": 0.5})
    with pytest.raises(ValueError, match="sac has no option --policy-delay"):
        agent_config("sac", {"policy_delay": 2})
    assert run_cli(capsys, "train", "td3", "--out", str(tmp_path / "r"), "--env-kwargs", "[1, 2]")[0] == 2


def test_every_ppoconfig_field_is_a_train_option_and_a_foreign_field_is_refused(capsys, work, tmp_path):
    from dataclasses import fields

    from racelab.agents.ppo import PPOConfig
    from racelab.experiments.training import agent_config

    status, _, err = run_cli(capsys, "train", "ppo", "--out", str(tmp_path / "run"), "--env", "racelab/DeepRacer-v0",
                             "--track", "reinvent2019_wide", "--env-kwargs", '{"discrete_actions": true}',
                             "--clip-coef", "0.1", "--rollout-steps", "256", "--cnn-channels", "16", "32", "32",
                             "--vector", "async", "--num-envs", "2", "--no-normalize-advantage")
    assert status == 0, err
    (name, args, kwargs), = work
    assert args[:3] == ("ppo", "racelab/DeepRacer-v0", "reinvent2019_wide")
    assert kwargs["env_kwargs"] == {"discrete_actions": True}
    config = {k: v for k, v in kwargs.items() if k not in ("demos", "replace", "env_kwargs")}
    assert agent_config("ppo", config) == PPOConfig(clip_coef=0.1, rollout_steps=256, cnn_channels=(16, 32, 32),
                                                    vector="async", num_envs=2, normalize_advantage=False)
    train = cli.build_parser()._subparsers._group_actions[0].choices["train"]
    train.parse_args(["ppo", "--out", str(tmp_path)])  # the config options are added on first use
    assert {f"config.{f.name}" for f in fields(PPOConfig)} <= {action.dest for action in train._actions}
    with pytest.raises(ValueError, match=r"ppo has no option --policy-delay \(PPOConfig fields: rollout_steps"):
        agent_config("ppo", {"policy_delay": 2})
    with pytest.raises(ValueError, match="td3 has no option --clip-coef"):
        agent_config("td3", {"clip_coef": 0.2})
    status, _, err = run_cli(capsys, "train", "ppo", "--out", str(tmp_path / "r"), "--vector", "gpu")
    assert status == 2 and "invalid choice: 'gpu'" in err


def test_every_dqnconfig_field_is_a_train_option_and_a_foreign_field_is_refused(capsys, work, tmp_path):
    from dataclasses import fields

    from racelab.agents.dqn import DQNConfig
    from racelab.experiments.training import agent_config

    status, _, err = run_cli(capsys, "train", "dqn", "--out", str(tmp_path / "run"), "--env", "racelab/TileRace-v0",
                             "--track", "carracing", "--env-kwargs", '{"discrete_actions": true, "frame_skip": 3}',
                             "--double-dqn", "--epsilon-decay-per", "step", "--target-update-every", "500",
                             "--batch-size", "32", "--hidden", "64")
    assert status == 0, err
    (name, args, kwargs), = work
    assert args[:3] == ("dqn", "racelab/TileRace-v0", "carracing")
    assert kwargs["env_kwargs"] == {"discrete_actions": True, "frame_skip": 3}
    config = {k: v for k, v in kwargs.items() if k not in ("demos", "replace", "env_kwargs")}
    assert agent_config("dqn", config) == DQNConfig(double_dqn=True, epsilon_decay_per="step", target_update_every=500,
                                                    batch_size=32, hidden=(64,))
    train = cli.build_parser()._subparsers._group_actions[0].choices["train"]
    train.parse_args(["dqn", "--out", str(tmp_path)])
    assert {f"config.{f.name}" for f in fields(DQNConfig)} <= {action.dest for action in train._actions}
    with pytest.raises(ValueError, match=r"dqn has no option --polyak \(DQNConfig fields: hidden, dropout"):
        agent_config("dqn", {"polyak": 0.9})
    with pytest.raises(ValueError, match="td3 has no option --double-dqn"):
        agent_config("td3", {"double_dqn": True})
    status, _, err = run_cli(capsys, "train", "dqn", "--out", str(tmp_path / "r"), "--epsilon-decay-per", "hour")
    assert status == 2 and "invalid choice: 'hour'" in err


def test_every_dreamerconfig_field_is_a_train_option(capsys, work, tmp_path):
    from dataclasses import fields

    from racelab.agents.dreamer import DreamerConfig
    from racelab.experiments.training import agent_config

    status, _, err = run_cli(capsys, "train", "dreamer", "--out", str(tmp_path / "run"), "--env", "racelab/F1Tenth-v0",
                             "--deter", "64", "--classes", "8", "--horizon", "10", "--no-return-norm")
    assert status == 0, err
    (_, args, kwargs), = work
    config = {k: v for k, v in kwargs.items() if k not in ("demos", "replace", "env_kwargs")}
    assert args[0] == "dreamer"
    assert agent_config("dreamer", config) == DreamerConfig(deter=64, classes=8, horizon=10, return_norm=False)
    train = cli.build_parser()._subparsers._group_actions[0].choices["train"]
    train.parse_args(["dreamer", "--out", str(tmp_path)])
    assert {f"config.{f.name}" for f in fields(DreamerConfig)} <= {action.dest for action in train._actions}
    with pytest.raises(ValueError, match=r"dreamer has no option --policy-delay \(DreamerConfig fields: deter"):
        agent_config("dreamer", {"policy_delay": 2})


def test_train_without_config_options_uses_the_dataclass_defaults(capsys, work, tmp_path):
    assert run_cli(capsys, "train", "sac", "--out", str(tmp_path / "run"))[0] == 0
    (_, _, kwargs), = work
    assert kwargs == {"demos": None, "replace": False, "env_kwargs": None}


def test_slim_writes_an_evaluation_copy_and_refuses_to_overwrite_its_source_or_read_junk(capsys, tmp_path):
    from racelab.agents.td3 import TD3, TD3Config
    import gymnasium as gym

    box = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    source = TD3(box, gym.spaces.Box(-1.0, 1.0, (1,), np.float32), TD3Config(hidden=(8,))).save(tmp_path / "model.pt")
    status, out, err = run_cli(capsys, "slim", str(source), "--out", str(tmp_path / "slim.pt"))
    assert status == 0 and out.startswith(f"{tmp_path / 'slim.pt'}: ") and "MB (from" in out, err
    assert TD3.load(tmp_path / "slim.pt").metadata["slimmed_from"] == "model.pt"
    before = source.read_bytes()
    status, _, err = run_cli(capsys, "slim", str(source), "--out", str(source))
    assert status == 2 and "is the checkpoint itself" in err and len(err.splitlines()) == 1
    assert source.read_bytes() == before
    (tmp_path / "junk.pt").write_bytes(b"junk")
    status, _, err = run_cli(capsys, "slim", str(tmp_path / "junk.pt"), "--out", str(tmp_path / "j.pt"))
    assert status == 2 and "cannot be read" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "j.pt").exists()


def test_recorded_commands_name_paths_inside_the_repo_relative_to_it(monkeypatch):
    from racelab.experiments.provenance import command_line
    from racelab.paths import REPO_DIR

    monkeypatch.setattr("sys.argv", ["racelab", "train", "dqn", "--out", str(REPO_DIR / "data" / "runs" / "x"),
                                     "--track", "/tmp/mine.csv"])
    assert command_line() == "python -m racelab train dqn --out data/runs/x --track /tmp/mine.csv"


def test_a_recorded_command_runs_as_printed_in_a_shell(monkeypatch):
    """A JSON argument keeps its quotes: the recorded command parses back into the same arguments."""
    import shlex

    from racelab.experiments.provenance import command_line

    argv = ["racelab", "train", "td3", "--env-kwargs", '{"lidar_pool": 10, "spawn": "random"}', "--hidden", "64", "64"]
    monkeypatch.setattr("sys.argv", argv)
    recorded = command_line()
    assert recorded.startswith("python -m racelab train td3 --env-kwargs '{")
    assert shlex.split(recorded)[3:] == argv[1:]


def test_env_args_prints_every_env_argument_with_what_it_allows(capsys):
    """`racelab env-args`: RaceEnv's arguments from its docstring table and rule table, then the setups'
    and the track generator's, one line each."""
    from racelab.envs import generated_tracks
    from racelab.envs.env import ARGUMENTS, documented_arguments
    from racelab.envs.setups import SETUP_ARGUMENTS

    assert cli.main(["env-args"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = [line.split(" (")[0] for line in lines]
    assert names == [*documented_arguments(), *SETUP_ARGUMENTS, *generated_tracks.ARGUMENTS] and set(ARGUMENTS) <= set(names)
    lidar_pool = next(line for line in lines if line.startswith("lidar_pool ("))
    assert "default 1" in lidar_pool and lidar_pool.endswith(f"Allowed: {ARGUMENTS['lidar_pool'].allowed}")
