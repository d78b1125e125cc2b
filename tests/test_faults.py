"""Fault injection: a sweep killed with SIGKILL at 20 random moments, then run to the end, records
exactly what a sweep never interrupted records, and never leaves a file that does not parse."""
import csv
import json
import os
import random
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

from racelab.events import EVENTS_DIR

# A sweep of three tiny runs, two at a time (800 env steps, 100 gradient steps each, a resume checkpoint
# at every episode's end), on a short track, evaluated over one episode, in its own process so it can be
# killed. The third run is there so that 20 kills never reach the sweep's end: with two, CI's sweep once
# finished after 17.
SEEDS = (0, 1, 2)
DRIVER = f"""
import sys
from pathlib import Path

import racelab.experiments.records as records
import racelab.experiments.runner as s

records.RUNS_DIR = Path(sys.argv[1])
s.TRAIN_OPTIONS = ("--learning-starts", "700", "--checkpoint-every", "100")
s.sweep("faults", [s.Run("sac", "reinvent2019_wide", seed, 800, config={{"hidden": (8, 8), "batch_size": 8}}, eval_episodes=1)
                   for seed in {SEEDS}], jobs=2)
"""
KILLS = 20


def start_sweep(runs_dir: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", DRIVER, str(runs_dir)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": "1"})


def processes_mentioning(text: str) -> list[int]:
    found = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and text in (proc / "cmdline").read_bytes().decode(errors="replace"):
                found.append(int(proc.name))
        except OSError:
            continue
    return found


def check_every_file_parses(runs_dir: Path) -> None:
    for path in runs_dir.rglob("*"):
        if not path.is_file() or path.name == "train.log" or path.name.endswith(".tmp"):
            continue  # train.log is the children's console output; .tmp files are writes a kill cut short
        if path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".csv":
            rows = list(csv.reader(open(path)))
            assert rows and all(len(row) == len(rows[0]) for row in rows), path
        elif path.suffix == ".pt":
            torch.load(path, weights_only=True)
        elif path.parent.name == EVENTS_DIR and path.name.startswith("events.out.tfevents."):
            list(EventFileLoader(str(path)).Load())  # reads to the end; a last record a kill cut short is skipped
        else:
            raise AssertionError(f"unexpected file {path}")


def recorded(runs_dir: Path) -> dict:
    """What a run directory records, minus wall times and paths (which differ between the two sweeps)."""
    result = {}
    for run in sorted((runs_dir / "faults").iterdir()):
        files = sorted(p.name for p in run.iterdir() if p.name != "train.log")
        log = [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(open(run / "log.csv"))]
        model = torch.load(run / "model.pt", weights_only=True)
        record = json.loads((run / "model.json").read_text())
        evaluation = json.loads((run / "eval.json").read_text())
        evaluation.pop("checkpoint")
        result[run.name] = {"files": files, "log": log, "losses": (run / "losses.csv").read_text(), "eval": evaluation,
                            "record": {k: record[k] for k in ("run", "episodes", "first_lap_step", "fastest_training_lap")},
                            "weights": {f"{net}.{k}": v for net, sd in model["state_dicts"].items() if "opt" not in net
                                        for k, v in sd.items()}}
    return result


def snapshot(runs_dir: Path) -> set:
    """(file, size) of what marks a sweep's progress: a new file or a longer one (a restart rewrites
    run.json and the logs' headers as they were)."""
    found = set()
    for path in runs_dir.rglob("*"):
        try:
            if path.is_file() and path.name != "train.log" and not path.name.endswith(".tmp"):  # .tmp: in flight
                found.add((str(path), path.stat().st_size))
        except FileNotFoundError:  # renamed or removed while we looked
            continue
    return found


def stage(runs_dir: Path) -> str:
    """How far the sweep had got when it was killed."""
    if list(runs_dir.rglob("eval.json")):
        return "a run evaluated"
    if list(runs_dir.rglob("model.json")):
        return "a run trained"
    return "training, resume.pt written" if list(runs_dir.rglob("resume.pt")) else "starting"


def timed_sweep(runs_dir: Path) -> tuple[float, float]:
    """Run a sweep to its end; return (s to its first recorded progress, s in all) on this machine now."""
    t0, sweep, before, first = time.perf_counter(), start_sweep(runs_dir), snapshot(runs_dir), None
    while sweep.poll() is None:
        if first is None and snapshot(runs_dir) != before:
            first = time.perf_counter() - t0
        time.sleep(0.02)
    assert sweep.returncode == 0 and first is not None
    return first, time.perf_counter() - t0


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_sweep_killed_20_times_at_random_moments_records_what_an_uninterrupted_sweep_does(tmp_path):
    # The kills' moments are in units of the uninterrupted sweep's start-up (launch to its first recorded
    # progress, mostly imports), measured here, so they land in the same stages on a fast or slow machine.
    startup, whole = timed_sweep(tmp_path / "reference")
    killed, rng, stages, t0 = tmp_path / "killed", random.Random(11), [], time.perf_counter()
    for kill in range(KILLS):
        before, sweep = snapshot(killed), start_sweep(killed)
        # Every third kill comes just after the sweep recorded progress; never once a run is evaluated, when
        # the next progress may be the sweep's last, nor does any kill then come after start-up.
        evaluated = bool(stages) and stages[-1] == "a run evaluated"
        after_progress = kill % 3 == 2 and not evaluated
        if after_progress:
            deadline = time.time() + 60
            while snapshot(killed) == before and sweep.poll() is None and time.time() < deadline:
                time.sleep(0.02)
        time.sleep(startup * (rng.uniform(0.0, 0.1) if after_progress else rng.uniform(0.1, 0.7) if evaluated
                              else rng.uniform(0.3, 1.3)))
        assert sweep.poll() is None, (f"the sweep finished after {kill} kills ({startup:.1f} s start-up, "
                                      f"{whole:.1f} s uninterrupted); shorten the delays")
        sweep.kill()  # SIGKILL: no handler runs; the children must die through PR_SET_PDEATHSIG
        sweep.wait()
        stages.append(stage(killed))
        deadline = time.time() + 10
        while processes_mentioning(str(killed)) and time.time() < deadline:
            time.sleep(0.05)
        assert processes_mentioning(str(killed)) == [], "a child of the killed sweep outlived it"
        check_every_file_parses(killed)
    kill_phase = time.perf_counter() - t0
    assert "training, resume.pt written" in stages  # some kills interrupted training, after a resume checkpoint
    assert subprocess.run([sys.executable, "-c", DRIVER, str(killed)], capture_output=True).returncode == 0
    check_every_file_parses(killed)
    assert not list(killed.rglob("*.tmp")) and not list(killed.rglob("in_progress"))
    ours, theirs = recorded(killed), recorded(tmp_path / "reference")
    assert list(ours) == [f"sac_reinvent2019_wide_s{seed}" for seed in SEEDS] == list(theirs)
    for name in ours:
        weights_ours, weights_theirs = ours[name].pop("weights"), theirs[name].pop("weights")
        assert ours[name] == theirs[name], name
        assert weights_ours.keys() == weights_theirs.keys()
        assert all(torch.equal(weights_ours[k], weights_theirs[k]) for k in weights_ours), name
    print(f"uninterrupted: {whole:.1f} s, {startup:.1f} s to start; {KILLS} kills in {kill_phase:.1f} s, at: {dict(Counter(stages))}; whole test {time.perf_counter() - t0:.1f} s")
