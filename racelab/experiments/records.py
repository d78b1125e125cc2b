"""What a sweep's run directory holds, read back: ``data/runs/EXPERIMENT/RUN/`` with its ``model.json``
(provenance and budget), ``log.csv`` (one row per training episode), ``eval.json`` (the final model's
evaluation, written last: a run is recorded once it exists), ``eval_best.json`` (the best model's) and,
while it trains, ``in_progress/``. Every chapter's report reads runs through this module; the runner
(`racelab.experiments.runner`) writes them."""
from __future__ import annotations

import csv
import json
from pathlib import Path

from racelab.paths import DATA_DIR

RUNS_DIR = DATA_DIR / "runs"
IN_PROGRESS, RUN_FILE = "in_progress", "run.json"  # a run in training, and the record of what it trains


def recorded_config(directory: Path) -> dict | None:
    """The configuration of the run recorded in ``directory`` (model.json): its ``run`` entry, or for a
    run recorded before that entry existed, its algorithm, env, track, steps and seed."""
    path = Path(directory) / "model.json"
    if not path.exists():
        return None
    record = json.loads(path.read_text())
    if "run" in record:
        return record["run"]
    return {"algorithm": record["algorithm"], "env_id": record["env_id"], "track": record["env_kwargs"]["track"],
            "steps": record["steps"], "seed": record["seed"]}


def differences(recorded: dict, wanted: dict) -> list[str]:
    """The fields (of those ``recorded`` has) where the two configurations differ, e.g. 'steps 100000 != 3000'."""
    return [f"{key} {value!r} != {wanted.get(key)!r}" for key, value in recorded.items() if wanted.get(key) != value]


def read_json(path: Path) -> dict | None:
    """The JSON document at `path`, None if there is none (an evaluation not made yet)."""
    return json.loads(path.read_text()) if path.exists() else None


def read_csv(path: Path) -> list[dict]:
    """The rows of the CSV file at `path` (a run's log.csv or losses.csv), each a dict by column."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def recorded_runs(experiment: str) -> list[dict]:
    """Every finished run: its name, provenance (model.json), evaluations of the final model
    (eval.json) and of the best model (eval_best.json, None without one) and training log."""
    runs = []
    for evaluation in sorted((RUNS_DIR / experiment).glob("*/eval.json")):
        directory = evaluation.parent
        record = json.loads((directory / "model.json").read_text())
        lam = record["command"].split("--lam ")[1].split()[0] if "--lam " in record["command"] else None
        runs.append({"name": directory.name, "directory": directory, "record": record,
                     "log": read_csv(directory / "log.csv"), "track": record["env_kwargs"]["track"],
                     "algorithm": record["algorithm"], "steps": record["steps"],
                     "lam": None if lam is None else float(lam), "eval": json.loads(evaluation.read_text()),
                     "eval_best": read_json(directory / "eval_best.json")})
    return runs


def eval_laps(evaluation: dict | None) -> list[float]:
    """The lap times of an evaluation's episodes that completed a lap."""
    return [e["lap_time_s"] for e in evaluation["episodes"] if e["completed"]] if evaluation else []


def unrecorded_runs(experiment: str, recorded: list[dict], grid: list) -> list[dict]:
    """The runs of ``grid`` (the experiment's `racelab.experiments.runner.Run` list) and any other run
    directory with no eval.json; each as {name, track, algorithm, steps, seed, lam, state}, state saying
    how far it got."""
    done = {r["name"] for r in recorded}
    grid = {r.name: r for r in grid}
    directories = {p.name: p for p in (RUNS_DIR / experiment).glob("*") if p.is_dir()}
    missing = []
    for name in sorted((set(grid) | set(directories)) - done):
        directory = RUNS_DIR / experiment / name
        config = recorded_config(directory) or _in_progress(directory / IN_PROGRESS) or {}
        run = grid.get(name)
        fields = ({"track": run.track, "algorithm": run.algorithm, "steps": run.steps, "seed": run.seed, "lam": run.lam}
                  if run else {"track": config.get("track"), "algorithm": config.get("algorithm"),
                               "steps": config.get("steps"), "seed": config.get("seed"), "lam": _lam_of(name)})
        state = ("trained, not evaluated" if (directory / "model.json").exists() else
                 "in progress" if (directory / IN_PROGRESS).exists() else "not run")
        missing.append({"name": name, **fields, "state": state})
    return missing


def _in_progress(partial: Path) -> dict | None:
    return json.loads((partial / RUN_FILE).read_text()) if (partial / RUN_FILE).exists() else None


def _lam_of(name: str) -> float | None:
    part = next((p for p in name.split("_") if p.startswith("lam")), None)
    return float(part[3:]) if part else None


def seeds_text(members: list[dict], missing: list[dict]) -> str:
    """'3', or '2 of 3 (missing: s2, in progress)' when some of the grid's seeds have no evaluation."""
    if not missing:
        return str(len(members))
    gaps = ", ".join(f"s{m['seed']} {m['state']}" for m in sorted(missing, key=lambda m: m["seed"] or 0))
    return f"{len(members)} of {len(members) + len(missing)} (missing: {gaps})"
