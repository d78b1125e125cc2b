"""Determinism traces (racelab.experiments.determinism): today's code gives the episodes the file records,
and `racelab trace` says which ids changed."""
import json

import pytest

from racelab import cli
from racelab.experiments import determinism


def test_every_ids_traces_are_the_recorded_ones():
    recorded = determinism.recorded()
    assert set(recorded["traces"]) == {f"{i}/seed{s}" for i in determinism.traced_ids() for s in recorded["seeds"]}
    today = determinism.traces(seeds=recorded["seeds"], steps=recorded["steps"])
    differ = determinism.changed(today, recorded["traces"])
    if differ and recorded["machine"] != determinism.machine():
        pytest.skip(f"traces recorded on {recorded['machine']}, this is {determinism.machine()}: {differ} differ, "
                    "which another kind of CPU's floating point can explain")
    assert not differ, (f"{differ} give other episodes than data/results/determinism_traces.json records: give the "
                        "changed env a new version, or re-make the shipped results it touches; then `racelab trace --write`")


def test_trace_exits_1_naming_a_changed_id(tmp_path, monkeypatch, capsys):
    recorded = {"steps": 5, "seeds": [0], "machine": "m", "traces": {"racelab/Race-v0/seed0": "0" * 16}}
    path = tmp_path / "traces.json"
    path.write_text(json.dumps(recorded))
    monkeypatch.setattr(determinism, "TRACES_FILE", path)
    monkeypatch.setattr(determinism, "traced_ids", lambda: ["racelab/Race-v0"])
    monkeypatch.setattr(determinism, "SEEDS", (0,))
    assert cli.main(["trace"]) == 1
    out = capsys.readouterr().out
    assert "racelab/Race-v0/seed0" in out and "(recorded 0000000000000000)" in out and "new env version" in out
    monkeypatch.setattr(determinism, "STEPS", 5)
    assert cli.main(["trace", "--write"]) == 0 and cli.main(["trace"]) == 0
    assert json.loads(path.read_text())["traces"]["racelab/Race-v0/seed0"] == determinism.digest("racelab/Race-v0", 0, 5)


def test_an_unreadable_traces_file_is_refused_with_how_to_remake_it(tmp_path):
    bad = tmp_path / "traces.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="racelab trace --write"):
        determinism.recorded(bad)
