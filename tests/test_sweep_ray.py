"""`sweep --backend ray` on a real (local) Ray cluster: every run of a grid trained and evaluated by Ray
workers into the sweep's folder, and a failing run reported, not fatal to the others."""
import json

import pytest
import ray

import racelab.experiments.records as records_module
from racelab.experiments.runner import Run, sweep


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_sweep_on_a_ray_cluster_records_its_runs_and_reports_a_failed_one(tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)  # the workers are told where, not patched
    runs = [Run("sacfd", "silverstone1967", seed, 150, eval_episodes=1) for seed in (0, 1)]
    broken = [Run("sacfd", "silverstone1967", 5, 150, eval_episodes=1, config={"batch_size": 0})] + runs[:1]
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert sorted(sweep("tiny", runs, backend="ray")) == ["sacfd_silverstone1967_s0", "sacfd_silverstone1967_s1"]
        for seed in (0, 1):
            run_dir = tmp_path / "tiny" / f"sacfd_silverstone1967_s{seed}"
            record = json.loads((run_dir / "model.json").read_text())
            assert record["seed"] == seed and record["steps"] == 150
            assert len(json.loads((run_dir / "eval.json").read_text())["episodes"]) == 1
        assert sweep("tiny", runs, backend="ray") == []  # recorded: nothing to run again
        with pytest.raises(ValueError, match=r"1 of 2 runs failed: run sacfd_silverstone1967_s5 failed \(train exited"):
            sweep("broken", broken, backend="ray")
        assert (tmp_path / "broken" / "sacfd_silverstone1967_s0" / "eval.json").exists()  # the other run finished
    finally:
        ray.shutdown()
