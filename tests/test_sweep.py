import json

import pytest

import racelab.experiments.records as records_module
import racelab.experiments.runner as runner_module
from racelab.experiments import chapters
from racelab.experiments.chapters.chapter08 import CHAPTER08_ABLATIONS, NETWORK, figures, report
from racelab.experiments.chapters.chapter08 import grid as chapter08
from racelab.experiments.runner import Run, config_options, pending, sweep


def test_chapter08_grid_has_every_algorithm_track_and_seed_and_a_lambda_sweep():
    runs = chapter08()
    names = {r.name for r in runs}
    for algorithm in ("sac_lambda", "sac", "sacfd", "sacbc", "sac_d"):
        for track in ("silverstone1967", "monza"):
            assert {f"{algorithm}_{track}_s{s}" for s in (0, 1, 2)} <= names
    assert {r.lam for r in runs if r.lam is not None} == {0.0, 0.01, 1.0, 20.0}
    assert len(names) == len(runs)
    for algorithm in ("sac_lambda", "sacfd"):  # the must-show's pair: a headline's five seeds
        assert {f"{algorithm}_{t}_s{s}" for t in ("silverstone1967", "monza") for s in range(5)} <= names
    ablations = [r for r in runs if r.tag]
    assert {r.tag for r in ablations} == set(CHAPTER08_ABLATIONS)
    assert all(r.algorithm == "sac_lambda" and r.track == "silverstone1967"
               and r.config == {**NETWORK, **CHAPTER08_ABLATIONS[r.tag]} for r in ablations)
    assert len(ablations) == 3 * len(CHAPTER08_ABLATIONS)


def test_chapter05_grid_trains_each_curriculum_on_five_seeds_and_each_ablation_and_evaluates_the_3x3_table():
    from racelab.experiments.chapters.chapter05 import CHAPTER05_CONFIG, CHAPTER05_VARIANTS, grid as chapter05
    from racelab.experiments.runner import ABLATION_SEEDS, HEADLINE_SEEDS, evaluate_command, train_command
    from racelab.experiments.records import differences
    from racelab.experiments.training import run_config

    runs = chapter05()
    names = [r.name for r in runs]
    # the headline curriculum and the hazards one first, then every ablation on three seeds
    assert names[:10] == [f"ppo_{c}_s{s}" for c in ("paper", "hazards") for s in HEADLINE_SEEDS]
    assert names[10:16] == [f"ppo_{t}_s{s}" for t in CHAPTER05_VARIANTS for s in ABLATION_SEEDS]
    assert sorted(names) == sorted(f"ppo_{t}_s{s}" for t in ("paper", "hazards", "none", *CHAPTER05_VARIANTS)
                                   for s in HEADLINE_SEEDS)
    assert {r.steps for r in runs} == {20000}
    assert all((r.env_id, r.config) == ("racelab/DeepRacer-v0", CHAPTER05_CONFIG) for r in runs if r.tag == "paper_v0")
    assert all((r.env_id, r.config) == ("racelab/DeepRacer-v1", {}) for r in runs if r.tag == "paper_unscaled")
    assert all((r.env_id, r.config) == ("racelab/DeepRacer-v1", CHAPTER05_CONFIG)
               for r in runs if r.tag in ("paper", "hazards", "none"))
    command = train_command("chapter05", runs[0])
    assert command[command.index("--curriculum") + 1] == "paper" and "--track" not in command
    assert command[command.index("--steps") + 1] == "20000"
    grid = [e for e in runs[0].evaluations if e[0] == "model.pt" and e[1] != "eval.json"]
    assert {(track, kwargs["mode"]) for _, _, track, kwargs in grid} == {
        (t, m) for t in ("reinvent2019_wide", "reinvent2019_track", "new_york")
        for m in ("time_trial", "obstacles", "head_to_bot")}
    assert "eval_obstacles_on_new_york.json" in {e[1] for e in grid}
    assert all(kwargs["spawn"] == "random" for _, _, _, kwargs in grid)  # a new start every episode
    assert evaluate_command("m.pt", 5, "new_york", grid[0][3])[-3:] == [
        "--env-kwargs", '{"mode": "time_trial", "spawn": "random"}', "--json"]
    # what a curriculum run records is what the sweep asks for, so a recorded run is skipped
    recorded = {**run_config("ppo", "racelab/DeepRacer-v1", "new_york", 20000, 0, reward_scale=0.02),
                "curriculum": "paper"}
    def differ(recorded):
        return differences({k: recorded.get(k) for k in runs[0].identity}, runs[0].identity)
    assert differ(recorded) == [] and differ({**recorded, "curriculum": "none"}) == ["curriculum 'none' != 'paper'"]


def test_chapter04_grid_is_table_iii_the_ablations_and_carracing_at_one_budget(capsys):
    from racelab import cli
    from racelab.experiments.chapters.chapter04 import CHAPTER04_STEPS, grid as chapter04
    from racelab.experiments.runner import train_command

    runs = chapter04()
    names = {r.name for r in runs}
    assert {f"{a}_generated_s{s}" for a in ("dqn", "ppo", "sac") for s in (0, 1, 2)} <= names
    assert {f"dqn_{t}_generated_s{s}" for t in ("stack1", "notarget", "noearlystop", "carracingv3") for s in (0, 1)} <= names
    assert len(runs) == 33 and {r.steps for r in runs if r.tag not in ("carracingv3", "v1", "v1fullgas")} == {CHAPTER04_STEPS}
    assert sorted((r.steps, r.seed) for r in runs if r.tag == "carracingv3") == [
        (CHAPTER04_STEPS // 2, 0), (CHAPTER04_STEPS // 2, 1), (2 * CHAPTER04_STEPS, 0), (2 * CHAPTER04_STEPS, 1),
        (2 * CHAPTER04_STEPS, 2)]  # the first two runs, and three seeds at 4x their budget
    v1 = [r for r in runs if r.tag == "v1"]
    action = [r for r in runs if r.tag == "v1fullgas"]
    assert [r.name for r in action] == ["dqn_v1fullgas_generated_s0", "dqn_v1fullgas_generated_s1"]
    assert all(r.env_kwargs == {**v1[0].env_kwargs, "action_table": "full_gas"}
               and (r.steps, r.env_id, r.distinct_tracks) == (v1[0].steps, v1[0].env_id, True) for r in action)
    assert [r.name for r in v1 if r.steps != 533_333 or r.algorithm == "dqn"] == [
        f"{a}_v1_generated_s{s}" for a in ("dqn", "sac", "ppo") for s in (0, 1, 2)]
    assert all(r.env_id == "racelab/TileRace-v1" and r.distinct_tracks for r in v1)
    assert {(r.algorithm, r.steps) for r in v1} == {("dqn", 533_333), ("sac", 300_000), ("ppo", CHAPTER04_STEPS),
                                                     ("ppo", 533_333)}  # PPO also at the DQN's budget
    assert [r.name for r in v1 if r.steps == 533_333 and r.algorithm == "ppo"] == [
        f"ppo_v1_generated_s{s}_533333steps" for s in (0, 1)]
    v0_twin = {r.algorithm: r for r in runs if r.tag == "" and r.seed == 0}
    assert all((r.env_kwargs, r.config) == (v0_twin[r.algorithm].env_kwargs, v0_twin[r.algorithm].config) for r in v1)
    assert all(not r.distinct_tracks for r in runs if not r.tag.startswith("v1"))  # v0's evaluations replay as recorded
    assert {r.name for r in chapter04(1000)} == {f"{n}_1000steps" for n in names if "_v1" not in n and "steps" not in n} - {
        f"dqn_carracingv3_generated_s{s}_1000steps" for s in (0, 1)} | {
        f"dqn_carracingv3_generated_s{s}_500steps" for s in (0, 1)} | {f"dqn_v1_generated_s{s}_2666steps" for s in (0, 1, 2)} | {
        f"{a}_v1_generated_s{s}_{n}steps" for a, n in (("sac", 1500), ("ppo", 1000)) for s in (0, 1, 2)} | {
        f"dqn_v1fullgas_generated_s{s}_2666steps" for s in (0, 1)} | {f"ppo_v1_generated_s{s}_2666steps" for s in (0, 1)} | {
        f"dqn_carracingv3_generated_s{s}_2000steps" for s in (0, 1, 2)}
    by_name = {r.name: r for r in runs}
    dqn, sac = train_command("chapter04", by_name["dqn_generated_s0"]), train_command("chapter04", by_name["sac_generated_s0"])
    assert dqn[dqn.index("--update-every") + 1] == "4" and sac[sac.index("--update-every") + 1] == "4"
    assert json.loads(dqn[dqn.index("--env-kwargs") + 1]) == {"frame_skip": 3, "max_negative_steps": 50,
                                                              "discrete_actions": True}
    assert "discrete_actions" not in json.loads(sac[sac.index("--env-kwargs") + 1])
    held_out = dict(by_name["ppo_generated_s1"].other_settings)["heldout"]
    assert held_out == {"track_seeds": [0, 1000]}
    assert by_name["dqn_stack1_generated_s0"].env_kwargs["frame_stack"] == 1
    assert by_name["dqn_noearlystop_generated_s1"].env_kwargs["max_negative_steps"] == 0
    early_stop = {e[1]: e[3] for e in by_name["dqn_noearlystop_generated_s1"].evaluations}["eval_heldoutearlystop.json"]
    assert early_stop == {"track_seeds": [0, 1000], "max_negative_steps": 50}  # scored as the others are
    assert "eval_heldoutearlystop.json" not in {e[1] for e in by_name["dqn_generated_s1"].evaluations}
    assert "--target-update-every" in train_command("chapter04", by_name["dqn_notarget_generated_s0"])
    carracing = by_name["dqn_carracingv3_generated_s0"]
    assert carracing.env_id == "racelab/CarRacingFrames-v0" and carracing.eval_episodes == 50
    assert ("model.pt", "eval_fullepisodes.json", None, {"max_negative_steps": 0}) in carracing.evaluations
    order = [r.name for r in runs]  # seed 0 of all, Table III's seeds 1 and 2, then the other seed-1 runs
    assert order.index("sac_generated_s2") < order.index("dqn_stack1_generated_s1") and order[:3] == [
        "dqn_generated_s0", "ppo_generated_s0", "sac_generated_s0"]
    assert cli.main(["sweep", "chapter04", "--dry-run"]) == 0
    assert "chapter04: 33 runs" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sweep_records_runs_skips_recorded_ones_and_reports(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    tiny = [Run("sacfd", "silverstone1967", 0, 150)]
    assert sweep("tiny", tiny, jobs=1) == ["sacfd_silverstone1967_s0"]
    progress = capsys.readouterr().err
    assert "tiny: 100%" in progress and "1/1" in progress  # the progress bar
    run_dir = tmp_path / "tiny" / "sacfd_silverstone1967_s0"
    assert (run_dir / "model.pt").exists() and (run_dir / "model.json").exists() and (run_dir / "eval.json").exists()
    assert not (run_dir / "eval_best.json").exists()  # 150 steps never lap: no best.pt to evaluate
    (run_dir / "best.pt").write_bytes((run_dir / "model.pt").read_bytes())  # as if one training episode lapped
    assert sweep("tiny", tiny, jobs=1) == []  # recorded: not trained again, but its best.pt is evaluated
    assert json.loads((run_dir / "eval_best.json").read_text())["checkpoint"].endswith("best.pt")
    assert pending("tiny", tiny) == []
    table = report("tiny")
    figures(tmp_path / "figures", "tiny")
    rows = [line for line in table.splitlines() if line.startswith("| silverstone1967 | sacfd |")]
    assert len(rows) == 1 and "99.17 ± 1.69" in rows[0] and "| 0.847 |" in rows[0]  # paper 000's entry and ratio
    assert "| silverstone1967 | demos (MPC) | - | 20 episodes |" in table
    assert "| sacfd_silverstone1967_s0 |" in table  # the per-run cost table
    for name in ("chapter08_fig4_learning_curves.png", "chapter08_fig6_best_laps.png",
                 "chapter08_fig6_speed_along_track.png"):
        assert (tmp_path / "figures" / name).stat().st_size > 5000


def test_report_takes_the_best_model_of_the_best_seed(tmp_path, monkeypatch):
    """Table I reports the best.pt evaluation (not the final model's) of the seed that laps most often."""
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)

    def record(name, seed, best_laps, final_laps, lam=None):
        directory = tmp_path / "fake" / name
        directory.mkdir(parents=True)
        command = "python -m racelab train sac_lambda" + ("" if lam is None else f" --lam {lam}")
        (directory / "model.json").write_text(json.dumps(
            {"command": command, "algorithm": "sac_lambda", "env_id": "racelab/SparseRace-v0", "seed": seed, "steps": 1000,
             "env_kwargs": {"track": "silverstone1967"}, "wall_s": 600.0, "env_steps_per_s": 150.0,
             "first_lap_step": 19000}))
        (directory / "log.csv").write_text("env_step,episode,return,length,lap_completed,lap_time_s,wall_s\n"
                                           "19000,0,5.0,900,1,19.5,60.0\n")
        for file, laps in (("eval_best.json", best_laps), ("eval.json", final_laps)):
            episodes = [{"completed": t is not None, "lap_time_s": t} for t in laps]
            (directory / file).write_text(json.dumps({"episodes": episodes}))

    record("sac_lambda_silverstone1967_s0", 0, [20.0, None], [30.0, 30.0])
    record("sac_lambda_silverstone1967_s1", 1, [18.0, 18.0], [None, None])
    record("sac_lambda_silverstone1967_s0_lam1", 0, [None, None], [None, None], lam=1.0)
    table = report("fake")
    row = next(line for line in table.splitlines() if line.startswith("| silverstone1967 | sac_lambda |"))
    assert "| 2/20, 18.00 ± 0.00 |" in row and "| 1, 2 |" in row  # seed 1's best model; per-seed lap counts
    lambda_rows = [line for line in table.split("## λ sweep")[1].splitlines() if line.startswith("| 0.1 |")
                   or line.startswith("| 1 |")]
    assert len(lambda_rows) == 2  # the default λ = 0.1 run and the λ = 1 run


def test_unknown_experiment_and_backend_are_clear_errors():
    with pytest.raises(ValueError, match="known: chapter04, chapter05, chapter06, chapter07, chapter08"):
        chapters.grid("chapter09")
    with pytest.raises(ValueError, match="local or 'ray'|'local' or 'ray'"):
        sweep("chapter08", chapter08(), backend="slurm", only="no run has this name")


def test_another_budget_is_another_run():
    """Issue 11, finding 4: a --steps 3000 sweep does not write into the 100k-step runs' directories."""
    assert {r.name for r in chapter08()} == {r.name for r in chapter08(steps=100_000)}
    assert "sac_monza_s0" in {r.name for r in chapter08()}
    short = {r.name for r in chapter08(steps=3000)}
    assert "sac_monza_s0_3000steps" in short and "sac_lambda_silverstone1967_s0_lam1_3000steps" in short
    assert not short & {r.name for r in chapter08()}


def record_run(root, name, seed, steps, best_laps=(20.0,), final_laps=(None,)):
    directory = root / name
    directory.mkdir(parents=True)
    (directory / "model.json").write_text(json.dumps(
        {"command": "python -m racelab train sacfd", "algorithm": "sacfd", "env_id": "racelab/SparseRace-v0",
         "seed": seed, "steps": steps, "env_kwargs": {"track": "silverstone1967"}, "wall_s": 60.0,
         "env_steps_per_s": 150.0, "first_lap_step": 900}))
    (directory / "log.csv").write_text("env_step,episode,return,length,lap_completed,lap_time_s,wall_s\n"
                                       "900,0,5.0,900,1,19.5,6.0\n")
    for file, laps in (("eval_best.json", best_laps), ("eval.json", final_laps)):
        (directory / file).write_text(json.dumps({"episodes": [{"completed": t is not None, "lap_time_s": t}
                                                               for t in laps]}))


def test_report_states_each_rows_budget_and_marks_missing_seeds(tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    grid = [Run("sacfd", "silverstone1967", s, 1000, default_steps=1000) for s in (0, 1, 2)]
    record_run(tmp_path / "grid", "sacfd_silverstone1967_s0", 0, 1000)
    record_run(tmp_path / "grid", "sacfd_silverstone1967_s1", 1, 1000)
    record_run(tmp_path / "grid", "sacfd_silverstone1967_s0_300steps", 0, 300, best_laps=(None,))
    (tmp_path / "grid" / "sacfd_silverstone1967_s2" / "in_progress").mkdir(parents=True)
    table = report("grid", grid)
    rows = [line for line in table.splitlines() if line.startswith("| silverstone1967 | sacfd |")]
    assert len(rows) == 2  # one row per budget, never mixed
    assert rows[0].startswith("| silverstone1967 | sacfd | 1000 | 2 of 3 (missing: s2 in progress) |")
    assert rows[1].startswith("| silverstone1967 | sacfd | 300 | 1 |") and "| fail |" in rows[1]
    assert "Not recorded yet (no eval.json), so in no table: sacfd_silverstone1967_s2 (in progress)." in table
    assert "| sacfd_silverstone1967_s0_300steps | 300 |" in table


def test_a_recorded_directory_of_another_configuration_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    one = [Run("sacfd", "silverstone1967", 0, 500)]
    record_run(tmp_path / "one", "sacfd_silverstone1967_s0", 0, 1000)
    with pytest.raises(ValueError, match=r"record another configuration: .*\(steps 1000 != 500\); pass --replace"):
        sweep("one", one, dry_run=True)
    assert sweep("one", one, dry_run=True, replace=True) == ["sacfd_silverstone1967_s0"]


def test_a_failed_run_is_one_clear_error_and_deletes_nothing(tmp_path, monkeypatch):
    """Issue 11, finding 2: a failing train child used to delete eval_best.json, then raise CalledProcessError."""
    import sys

    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    monkeypatch.setattr(runner_module, "train_command", lambda experiment, run, replace=False, root=None: [
        sys.executable, "-c", "import sys; print('error: no such demonstration file'); sys.exit(2)"])
    out = tmp_path / "tiny" / "sacfd_silverstone1967_s0"
    out.mkdir(parents=True)
    (out / "eval_best.json").write_text('{"episodes": []}')
    with pytest.raises(ValueError, match=r"run sacfd_silverstone1967_s0 failed \(train exited with 2\): error: no such "
                                         r"demonstration file \(see .*train.log\)"):
        sweep("tiny", [Run("sacfd", "silverstone1967", 0, 150)], jobs=1)
    assert (out / "eval_best.json").read_text() == '{"episodes": []}'


def test_the_sweeps_children_die_with_it_even_on_sigkill(tmp_path):
    """Issue 11, finding 2: `kill -9` of the sweep used to leave its train child running."""
    import os
    import signal
    import subprocess
    import sys
    import time

    pid_file = tmp_path / "child.pid"
    code = f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); time.sleep(120)"
    driver = "\n".join(["import sys", "from pathlib import Path", "import racelab.experiments.runner as s",
                        "import racelab.experiments.records as records", f"records.RUNS_DIR = Path({str(tmp_path)!r})",
                        f"s.train_command = lambda e, r, replace=False, root=None: [sys.executable, '-c', {code!r}]",
                        "s.sweep('slow', [s.Run('sac', 'monza', 0, 1)], jobs=1)"])
    sweep_process = subprocess.Popen([sys.executable, "-c", driver])
    deadline = time.time() + 120
    while not (pid_file.exists() and pid_file.read_text()) and time.time() < deadline:
        time.sleep(0.05)
    child = int(pid_file.read_text())
    assert os.getpgid(child) == child  # its own process group
    sweep_process.send_signal(signal.SIGKILL)
    sweep_process.wait()
    deadline = time.time() + 10
    while os.path.exists(f"/proc/{child}") and time.time() < deadline:
        try:
            os.waitpid(child, os.WNOHANG)
        except ChildProcessError:
            pass
        time.sleep(0.05)
    status = open(f"/proc/{child}/stat").read().split()[2] if os.path.exists(f"/proc/{child}") else "gone"
    assert status in ("gone", "Z"), f"the child outlived the sweep (state {status})"


@pytest.mark.parametrize("name", chapters.NAMES)
def test_each_chapters_grid_renders_its_typed_values_into_options_the_cli_reads_back(name):
    """A grid holds typed values (agent config fields, env arguments as dicts); rendered into a
    `racelab train` command line, the CLI parses the very same values back."""
    from racelab import cli

    parser = cli.build_parser()
    for run in chapters.grid(name):
        command = runner_module.train_command(name, run)
        args = parser.parse_args(command[3:])  # after `python -m racelab`
        config = cli.config_from(args)
        assert config == {**run.config, **({} if run.lam is None else {"lam": run.lam})}, run.name
        assert (args.env_kwargs or {}) == json.loads(json.dumps(run.env_kwargs)), run.name


def test_config_options_renders_tuples_bools_and_numbers():
    assert config_options({"hidden": (64, 64), "disc_normalize": True, "pu_nonnegative": False, "gamma": 0.999}) == [
        "--hidden", "64", "64", "--disc-normalize", "--no-pu-nonnegative", "--gamma", "0.999"]


def test_the_demonstrations_lap_near_their_lines_plan_and_the_race_line_plans_faster():
    """Chapter 08's headroom: the MPC demonstrations lap within 5 % of the centerline's planned lap, and
    the race line plans a faster one (so beating the demonstrations takes another line)."""
    from racelab.experiments.chapters.chapter08 import demonstrations, planned_laps

    for track in ("silverstone1967", "monza"):
        plan, demos = planned_laps(track), demonstrations([track])[track]["mean_lap_time_s"]
        assert plan["race"] < 0.9 * plan["center"] and plan["center"] <= demos < 1.05 * plan["center"]
