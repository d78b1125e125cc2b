import pytest

import racelab.sweep as sweep_module
from racelab.sweep import Run, chapter08, pending, report, sweep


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
    assert sweep("tiny", jobs=1) == []  # recorded: skipped
    assert pending("tiny", sweep_module.EXPERIMENTS["tiny"]()) == []
    table = report("tiny", plot=str(tmp_path / "curves.png"))
    rows = [line for line in table.splitlines() if line.startswith("| silverstone1967 | sacfd |")]
    assert len(rows) == 1 and "99.17 ± 1.69" in rows[0]  # beside paper 000's Table I entry
    assert "| silverstone1967 | demos (MPC) | 20 episodes |" in table
    assert (tmp_path / "curves.png").stat().st_size > 5000


def test_unknown_experiment_and_backend_are_clear_errors():
    with pytest.raises(ValueError, match="known: chapter08"):
        sweep("chapter09")
    with pytest.raises(ValueError, match="local or 'ray'|'local' or 'ray'"):
        sweep("chapter08", backend="slurm", only="no run has this name")
