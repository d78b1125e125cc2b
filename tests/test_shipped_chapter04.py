"""Chapter 04's shipped checkpoints replay their held-out evaluations whole on today's code: the same 20
distinct track seeds and the same returns and endings, episode by episode (what Table III on TileRace-v1
rests on)."""
import pytest

from racelab.experiments import replay
from racelab.paths import DATA_DIR

SHIPPED = ("dqn_v1_generated_s0", "dqn_v1_generated_s1", "dqn_v1_generated_s2", "sac_v1_generated_s1")  # .gitignore


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("run", SHIPPED)
def test_a_shipped_checkpoint_replays_its_held_out_evaluation(run):
    path = DATA_DIR / "runs" / "chapter04" / run / "eval_heldout.json"
    recorded, replayed = replay.read_evaluation(path), replay.replay(path)
    assert replayed["track_seeds"] == recorded["track_seeds"] and len(set(replayed["track_seeds"])) == 20
    assert replay.differences(recorded, replayed) == []
    assert [e["ended_by"] for e in replayed["episodes"]] == [e["ended_by"] for e in recorded["episodes"]]
