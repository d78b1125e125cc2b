"""Chapter 04's shipped checkpoints replay their recorded evaluations on today's code: the same track seeds
and the same returns, episode by episode (what the README's Table III on TileRace-v1 rests on)."""
import json

import pytest

from racelab.experiments.training import evaluate_checkpoint
from racelab.paths import DATA_DIR

SHIPPED = ("dqn_v1_generated_s0", "dqn_v1_generated_s1", "dqn_v1_generated_s2", "sac_v1_generated_s1")  # .gitignore


@pytest.mark.timeout(300)
@pytest.mark.parametrize("run", SHIPPED)
def test_a_shipped_checkpoint_replays_its_held_out_evaluation(run):
    directory = DATA_DIR / "runs" / "chapter04" / run
    recorded = json.loads((directory / "eval_heldout.json").read_text())
    replay = evaluate_checkpoint(directory / "model.pt", episodes=len(recorded["returns"]), seed=recorded["seed"],
                                 env_kwargs=recorded["env_kwargs"], distinct_tracks=recorded["distinct_tracks"])
    assert replay["track_seeds"] == recorded["track_seeds"] and len(set(replay["track_seeds"])) == 20
    assert replay["returns"] == pytest.approx(recorded["returns"], abs=1e-9)
    assert [e["ended_by"] for e in replay["episodes"]] == [e["ended_by"] for e in recorded["episodes"]]
