"""train / evaluate as a user runs them, on tiny budgets (the real runs are in data/runs)."""
import json

import numpy as np
import pytest

from racelab.experiments.training import env_kwargs, evaluate_checkpoint, train_run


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


def test_sac_d_uses_the_dense_reward_from_the_racing_line():
    kwargs = env_kwargs("sac_d", "monza")
    assert kwargs["reward"] == "dense" and len(kwargs["reference_line"]) > 100
    assert env_kwargs("sacfd", "monza") == {"track": "monza"}


def test_bad_algorithm_or_missing_demonstrations_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="valid: sac, sacfd"):
        train_run("ppo", "racelab/SparseRace-v0", "monza", 10, 0, tmp_path)
    with pytest.raises(FileNotFoundError, match="no such demonstration file"):
        train_run("sacfd", "racelab/SparseRace-v0", "monza", 10, 0, tmp_path, demos=tmp_path / "none.npz")
    with pytest.raises(FileNotFoundError):
        evaluate_checkpoint(tmp_path / "missing.pt")


def test_the_fastest_training_lap_is_kept_as_best_pt(tmp_path, monkeypatch):
    import racelab.agents.sac as sac

    saved = []

    class FakeAgent:
        def save(self, path, metadata=None):
            saved.append((path.name, metadata))
            path.write_bytes(b"checkpoint")

    def fake_train(env, config, total_steps, seed, demonstrations, log_csv, progress, callback):
        rows = [{"env_step": 100, "lap_completed": 0, "lap_time_s": ""},
                {"env_step": 200, "lap_completed": 1, "lap_time_s": 30.0},
                {"env_step": 300, "lap_completed": 1, "lap_time_s": 35.0},
                {"env_step": 400, "lap_completed": 1, "lap_time_s": 25.0}]
        agent = FakeAgent()
        for row in rows:
            callback(agent, row)
        return agent, rows

    monkeypatch.setattr(sac, "train", fake_train)
    record = train_run("sac", "racelab/SparseRace-v0", "silverstone1967", steps=400, seed=0, out=tmp_path,
                       progress=False)
    best = [meta for name, meta in saved if name == "best.pt"]
    assert [m["training_lap_time_s"] for m in best] == [30.0, 25.0]  # saved when a lap beat the best so far
    assert record["fastest_training_lap"] == {"lap_time_s": 25.0, "env_step": 400}
    assert record["first_lap_step"] == 200
