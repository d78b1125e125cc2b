"""The speed benchmarks measure what they say: chapter 04's CNN variants against the default network,
and a pixel agent's training loop split into env, acting, learning and the loop's own time."""
import numpy as np
import pytest

from racelab.experiments import bench


def test_cnn_variants_compute_the_default_networks_outputs():
    fp32, nhwc = bench.cnn_cost("fp32", updates=3), bench.cnn_cost("channels_last", updates=3)
    assert fp32["max_output_difference"] == 0.0 and fp32["max_weight_difference_after_updates"] == 0.0
    assert nhwc["max_output_difference"] < 1e-5 and nhwc["max_weight_difference_after_updates"] < 1e-5
    bf16 = bench.cnn_cost("bf16", updates=3)
    assert 0 < bf16["max_output_difference"] < 1e-2  # lower precision: close, not equal
    assert all(r["ms_per_update"] > 0 and r["ms_per_act"] > 0 and r["torch_threads"] == 1 for r in (fp32, nhwc, bf16))
    with pytest.raises(ValueError, match="unknown CNN variant 'fp8'.*channels_last"):
        bench.cnn_cost("fp8")


@pytest.mark.timeout(300)
def test_pixel_training_cost_accounts_for_the_loops_time():
    result = bench.pixel_training_cost("ppo", decisions=50)
    parts = result["ms_per_decision"]
    assert result["decisions"] >= 50 and result["warm_up_decisions"] > 0 and result["env_id"] == "racelab/TileRace-v1"
    assert min(parts["env"], parts["act"], parts["update"]) > 0 and parts["replay"] == 0.0  # PPO has no replay
    per_decision = 1e3 / result["decisions_per_s"]
    assert sum(parts.values()) == pytest.approx(per_decision, rel=0.02)  # the parts add up to the wall time
    network_and_env = parts["env"] + parts["act"] + parts["update"]
    assert result["loop_overhead"] == pytest.approx(per_decision / network_and_env - 1, abs=0.01)
    assert result["ms_per_update_call"] >= parts["update"] and np.isfinite(result["ms_per_update_call"])


@pytest.mark.timeout(300)
def test_bench_prints_the_pixel_cases_in_one_line_each(capsys, monkeypatch):
    from racelab import cli

    monkeypatch.setattr(bench, "CNN_RUNS", {"fp32_1thread": ("fp32", 1), "channels_last_1thread": ("channels_last", 1)})
    assert cli.main(["bench", "pixels_ppo", "pixels_cnn", "--steps", "50"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and "decisions/s" in lines[0] and "loop overhead" in lines[0]
    assert "pixels_cnn channels_last_1thread" in lines[2] and "ms per batch-64 update" in lines[2]


def test_bench_prints_every_kind_of_case_as_text(capsys):
    from racelab import cli

    assert cli.main(["bench", "generated_reset", "physics_only", "controller_ftg", "--steps", "500"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == ["generated_reset", "physics_only", "controller_ftg"]
    assert "cpu_ms_per_reset_median" in lines[0] and "steps/s" in lines[1] and "us per call" in lines[2]
