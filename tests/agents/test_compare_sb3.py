"""The SB3 side-by-side runs both implementations on the same env with the same budget."""
import pytest

from racelab.experiments.compare_sb3 import main


@pytest.mark.timeout(120)
def test_both_implementations_train_and_report_on_a_racelab_env():
    results = main(["--env", "racelab/SparseRace-v0", "--env-kwargs", '{"reward": "progress"}', "--steps", "300",
                    "--seeds", "0", "--eval-episodes", "1", "--hidden", "16", "16", "--batch-size", "16",
                    "--learning-starts", "100", "--json"])
    assert results["env_kwargs"] == {"reward": "progress"}
    assert results["provenance"]["command"].startswith("python -m racelab.experiments.compare_sb3 --env racelab/SparseRace-v0")
    assert [r["impl"] for r in results["runs"]] == ["racelab", "sb3"]
    for run in results["runs"]:
        assert run["steps_per_s"] > 0 and run["mean_return"] == run["mean_return"]  # finite, not NaN
