"""Shipped numbers replay on today's code (racelab.experiments.replay): one recorded evaluation of every
shipped checkpoint, its first episode, against its file.

"Bit for bit" holds on one kind of CPU with the pinned libraries: the same code and weights on another CPU
can drive another episode (oneDNN's and NumPy's kernels differ by instruction set; measured: chapter 04's
`sac_generated_s2`, recorded at 234.2 on its first held-out episode, drives 633.3 here with the code of the
commit that recorded it). Every shipped evaluation is checked to replay on the machine it names (or, for a
file older than that field, the one data/results/determinism_traces.json names); on another kind of CPU a
difference is reported, not failed."""
import json
import shutil
import subprocess

import pytest

from racelab import cli
from racelab.experiments import determinism, replay
from racelab.experiments.provenance import machine
from racelab.paths import DATA_DIR, REPO_DIR

PREFERRED = ("eval.json", "eval_best.json", "eval_heldout.json")


def _shipped() -> set:
    """The files git tracks under data/runs (a clone's are all shipped; a work tree also holds runs .gitignore keeps out)."""
    listed = subprocess.run(["git", "ls-files", "data/runs"], cwd=REPO_DIR, capture_output=True, text=True)
    return {REPO_DIR / f for f in listed.stdout.split()} if listed.returncode == 0 else set((DATA_DIR / "runs").rglob("*"))


def _one_evaluation_per_checkpoint() -> list[str]:
    """For each shipped checkpoint, the evaluation file that names it (eval.json first)."""
    shipped, chosen = _shipped(), {}
    def rank(path):
        return path.parent, PREFERRED.index(path.name) if path.name in PREFERRED else len(PREFERRED), path.name

    for path in sorted((DATA_DIR / "runs").glob("*/*/eval*.json"), key=rank):
        checkpoint = replay.checkpoint_path(json.loads(path.read_text()))
        if checkpoint in shipped and checkpoint not in chosen:
            chosen[checkpoint] = path
    return [str(p.relative_to(DATA_DIR.parent)) for p in chosen.values()]


EVALUATIONS = _one_evaluation_per_checkpoint()


def test_the_shipped_checkpoints_have_evaluations_to_replay():
    assert len(EVALUATIONS) >= 90  # chapters 04-08's shipped checkpoints


@pytest.mark.timeout(120)
@pytest.mark.parametrize("path", EVALUATIONS)
def test_a_shipped_checkpoint_replays_its_recorded_evaluation(path):
    recorded = replay.read_evaluation(DATA_DIR.parent / path)
    found = replay.differences(recorded, replay.replay(DATA_DIR.parent / path, episodes=1))
    reference = recorded.get("machine", determinism.recorded()["machine"])  # files before 2026-12-24 name none
    if found and machine() != reference:
        pytest.skip(f"{path} differs here ({'; '.join(found)}); shipped evaluations replay on {reference}, "
                    f"this is {machine()}")
    assert not found, f"{path} went stale ({'; '.join(found)}): `python -m racelab replay --write {path}` re-makes it"


TABLES = sorted(str(p.relative_to(DATA_DIR.parent)) for p in (DATA_DIR / "results").glob("*.json")
                if replay.is_table(json.loads(p.read_text())))


def test_the_sim_to_real_table_is_among_the_tables_to_replay():
    assert "data/results/sim_to_real.json" in TABLES


@pytest.mark.timeout(120)
@pytest.mark.parametrize("path", TABLES)
def test_a_shipped_table_replays_its_first_rows_of_follow_the_gap_and_an_agent(path):
    recorded = replay.read_record(DATA_DIR.parent / path)
    entries = replay.table_rows(recorded)
    chosen = [next(e for e in entries if e[1] is None), next(e for e in entries if e[1] is not None)]
    found = [f for e in chosen for f in replay.row_differences(e[0], replay.replay_row(e))]
    reference = recorded["provenance"].get("machine")
    if found and machine() != reference:
        pytest.skip(f"{path} differs here ({'; '.join(found)}); it replays on {reference}, this is {machine()}")
    assert not found, f"{path} went stale ({'; '.join(found)}): `python -m racelab replay --write {path}` re-makes it"


def test_replay_names_what_differs_and_write_remakes_the_file(tmp_path, capsys):
    source = DATA_DIR / "runs" / "chapter07" / "dreamer_3mps_ciirc_s1" / "eval.json"
    tampered = json.loads(source.read_text())
    tampered["returns"][0] += 1.0
    path = tmp_path / "eval.json"
    path.write_text(json.dumps(tampered))
    assert cli.main(["replay", str(path), "--episodes", "1"]) == 1
    assert f"episode 0: return {tampered['returns'][0]} recorded" in capsys.readouterr().out
    assert cli.main(["replay", str(path), "--write"]) == 0 and "re-made" in capsys.readouterr().out
    assert json.loads(path.read_text())["returns"] == json.loads(source.read_text())["returns"]
    assert cli.main(["replay", str(path)]) == 0 and "replays" in capsys.readouterr().out


def test_a_table_row_that_differs_is_named_and_write_remakes_it(tmp_path, capsys):
    recorded = json.loads((DATA_DIR / "results" / "sim_to_real.json").read_text())
    recorded["table71"] = recorded["table71"][:1]  # Follow the Gap on CIIRC, nominal
    recorded.pop("degradation")
    truth = dict(recorded["table71"][0])
    recorded["table71"][0]["mean_lap_time_s"] += 0.5
    path = tmp_path / "sim_to_real.json"
    path.write_text(json.dumps(recorded))
    assert cli.main(["replay", str(path)]) == 1
    assert "ftg on ciirc, sim: mean lap" in capsys.readouterr().out
    assert cli.main(["replay", str(path), "--write"]) == 0
    assert json.loads(path.read_text())["table71"][0] == truth
    assert cli.main(["replay", str(path)]) == 0


def test_a_file_that_is_not_an_evaluation_is_refused_by_what_it_lacks(tmp_path):
    path = tmp_path / "eval.json"
    shutil.copy(DATA_DIR / "runs" / "chapter07" / "dreamer_3mps_ciirc_s1" / "model.json", path)
    with pytest.raises(ValueError, match=r"is not a checkpoint's evaluation \(nor a sim2real or stress table\): it has no"):
        replay.read_evaluation(path)
