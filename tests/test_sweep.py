import json

import pytest

import racelab.experiments.sweep as sweep_module
from racelab.experiments.sweep import Run, chapter08, pending, report, sweep


def test_chapter08_grid_has_every_algorithm_track_and_seed_and_a_lambda_sweep():
    runs = chapter08(steps=1000)
    names = {r.name for r in runs}
    for algorithm in ("sac_lambda", "sac", "sacfd", "sacbc", "sac_d"):
        for track in ("silverstone1967", "monza"):
            assert {f"{algorithm}_{track}_s{s}" for s in (0, 1, 2)} <= names
    assert {r.lam for r in runs if r.lam is not None} == {0.0, 0.01, 1.0, 20.0}
    assert len(names) == len(runs)


@pytest.mark.timeout(300)
def test_sweep_records_runs_skips_recorded_ones_and_reports(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep_module, "RUNS_DIR", tmp_path)
    monkeypatch.setitem(sweep_module.EXPERIMENTS, "tiny", lambda steps=150: [Run("sacfd", "silverstone1967", 0, steps)])
    assert sweep("tiny", jobs=1) == ["sacfd_silverstone1967_s0"]
    run_dir = tmp_path / "tiny" / "sacfd_silverstone1967_s0"
    assert (run_dir / "model.pt").exists() and (run_dir / "model.json").exists() and (run_dir / "eval.json").exists()
    assert not (run_dir / "eval_best.json").exists()  # 150 steps never lap: no best.pt to evaluate
    (run_dir / "best.pt").write_bytes((run_dir / "model.pt").read_bytes())  # as if one training episode lapped
    assert sweep("tiny", jobs=1) == []  # recorded: not trained again, but its best.pt is evaluated
    assert json.loads((run_dir / "eval_best.json").read_text())["checkpoint"].endswith("best.pt")
    assert pending("tiny", sweep_module.EXPERIMENTS["tiny"]()) == []
    table = report("tiny", figures=tmp_path / "figures")
    rows = [line for line in table.splitlines() if line.startswith("| silverstone1967 | sacfd |")]
    assert len(rows) == 1 and "99.17 ± 1.69" in rows[0] and "| 0.847 |" in rows[0]  # paper 000's entry and ratio
    assert "| silverstone1967 | demos (MPC) | 20 episodes |" in table
    assert "| sacfd_silverstone1967_s0 |" in table  # the per-run cost table
    for name in ("chapter08_fig4_learning_curves.png", "chapter08_fig6_best_laps.png",
                 "chapter08_fig6_speed_along_track.png"):
        assert (tmp_path / "figures" / name).stat().st_size > 5000


def test_report_takes_the_best_model_of_the_best_seed(tmp_path, monkeypatch):
    """Table I reports the best.pt evaluation (not the final model's) of the seed that laps most often."""
    monkeypatch.setattr(sweep_module, "RUNS_DIR", tmp_path)

    def record(name, seed, best_laps, final_laps, lam=None):
        directory = tmp_path / "fake" / name
        directory.mkdir(parents=True)
        command = "python -m racelab train sac_lambda" + ("" if lam is None else f" --lam {lam}")
        (directory / "model.json").write_text(json.dumps(
            {"command": command, "algorithm": "sac_lambda", "env_id": "racelab/SparseRace-v0", "seed": seed,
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
    lambda_rows = [line for line in table.split("### λ sweep")[1].splitlines() if line.startswith("| 0.1 |")
                   or line.startswith("| 1 |")]
    assert len(lambda_rows) == 2  # the default λ = 0.1 run and the λ = 1 run


def test_unknown_experiment_and_backend_are_clear_errors():
    with pytest.raises(ValueError, match="known: chapter08"):
        sweep("chapter09")
    with pytest.raises(ValueError, match="local or 'ray'|'local' or 'ray'"):
        sweep("chapter08", backend="slurm", only="no run has this name")
