"""Replaying a recorded evaluation (``eval*.json``) on today's code: the same checkpoint, track, seeds and
env arguments, episode by episode (`python -m racelab replay FILE...`; tests/test_replay.py replays one
evaluation of every shipped checkpoint). The tables of ``racelab sim2real`` and ``racelab stress``
(``data/results/sim_to_real.json``, ``*_stress.json``) replay row by row: each row's driver, track,
setting and episodes driven again, its completion, mean progress and mean lap time compared.

A recorded episode replays when its return agrees to the recorded 3 decimals (`RETURN_TOLERANCE`), its
lap completes or not as recorded, and its lap time agrees to 1 ms. A file that does not replay went stale: the simulator changed its episodes
after it was recorded (the determinism traces of `racelab trace` say which ids changed), or it was
recorded on another kind of CPU, whose floating point can steer a continuous policy into another
episode (the same code and weights; replays are bit for bit within one kind of CPU and the pinned
libraries). `--write` re-makes it from today's code on this machine, with the settings it records.
"""
from __future__ import annotations

import json
from pathlib import Path

from racelab.atomic import write_text
from racelab.experiments.sim_to_real import NOMINAL, SETTINGS, evaluate_driver, row
from racelab.experiments.stress import base_env
from racelab.experiments.training import evaluate_checkpoint
from racelab.paths import REPO_DIR

RETURN_TOLERANCE = 1.5e-3  # returns are recorded to 3 decimals
LAP_TOLERANCE_S = 1e-3
DEFAULT_SEED = 10_000  # the evaluations recorded before files named their seed used it


def read_record(path: str | Path) -> dict:
    """A recorded JSON file: an evaluation, or a sim-to-real or stress table."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"cannot read the evaluation {path}: {error}") from None


def read_evaluation(path: str | Path) -> dict:
    """A recorded evaluation file, checked for what a replay needs."""
    recorded = read_record(path)
    missing = [k for k in ("checkpoint", "returns", "episodes", "track") if k not in recorded]
    if missing:
        raise ValueError(f"{path} is not a checkpoint's evaluation (nor a sim2real or stress table): it has no "
                         f"{', '.join(missing)}")
    return recorded


def checkpoint_path(recorded: dict) -> Path:
    """The recorded checkpoint, relative to the repository (as `evaluate` records it)."""
    path = Path(recorded["checkpoint"])
    return path if path.is_absolute() else REPO_DIR / path


def replay(path: str | Path, episodes: int | None = None) -> dict:
    """Evaluate the recorded checkpoint again with the file's own settings: all its episodes, or the first
    ``episodes`` of them."""
    recorded = read_evaluation(path)
    return evaluate_checkpoint(checkpoint_path(recorded), episodes=len(recorded["returns"]),
                               seed=recorded.get("seed", DEFAULT_SEED), track=recorded["track"],
                               env_kwargs=recorded.get("env_kwargs"), sampled=recorded.get("sampled", False),
                               distinct_tracks=recorded.get("distinct_tracks", False), only_first=episodes)


def differences(recorded: dict, replayed: dict) -> list[str]:
    """How the replayed episodes differ from the recorded ones (empty: they replay)."""
    found = []
    if recorded.get("track_seeds") and replayed.get("track_seeds"):
        if recorded["track_seeds"][:len(replayed["track_seeds"])] != replayed["track_seeds"]:
            found.append("the episodes drive other tracks")
    for k, (then, now) in enumerate(zip(recorded["episodes"], replayed["episodes"])):
        if abs(recorded["returns"][k] - replayed["returns"][k]) > RETURN_TOLERANCE:
            found.append(f"episode {k}: return {recorded['returns'][k]} recorded, {replayed['returns'][k]} today")
        if bool(then.get("completed")) != bool(now.get("completed")):
            found.append(f"episode {k}: {'a lap' if then.get('completed') else 'no lap'} recorded, "
                         f"{'a lap' if now.get('completed') else 'no lap'} today")
        elif then.get("lap_time_s") is not None and abs(then["lap_time_s"] - now["lap_time_s"]) > LAP_TOLERANCE_S:
            found.append(f"episode {k}: lap {then['lap_time_s']:.3f} s recorded, {now['lap_time_s']:.3f} s today")
    return found


def table_rows(recorded: dict) -> list[tuple[dict, str | None, dict, int | None]]:
    """Each row of a sim-to-real or stress file with what drives it again: (row, checkpoint or None for
    Follow the Gap, env arguments, first reset seed or None for `sim_to_real.evaluate_driver`'s)."""
    drivers = recorded["drivers"]
    if "points" in recorded:  # racelab stress
        checkpoints = {name: d["checkpoint"] for name, d in drivers.items()}
        return [(r, checkpoints[r["driver"]], {**base_env(checkpoints[r["driver"]]), r["setting"]: r["value"]},
                 recorded["seed"]) for r in recorded["points"]]
    settings = recorded.get("settings", SETTINGS)
    return ([(r, drivers[r["driver"]], settings[r["setting"]], None) for r in recorded["table71"]]
            + [(r, drivers[r["driver"]], {**NOMINAL, r["setting"]: r["value"]}, None)
               for r in recorded.get("degradation", [])])


def is_table(recorded: dict) -> bool:
    return "drivers" in recorded and ("table71" in recorded or "points" in recorded)


def replay_row(entry: tuple[dict, str | None, dict, int | None]) -> dict:
    """One table row driven again on today's code, as the row it records."""
    recorded, checkpoint, kwargs, seed = entry
    path = None if checkpoint is None else checkpoint_path({"checkpoint": checkpoint})
    extra = {"value": recorded["value"]} if "value" in recorded else {}
    return row(recorded["driver"], recorded["track"], recorded["setting"],
               evaluate_driver(recorded["driver"], path, recorded["track"], kwargs, recorded["episodes"], seed), **extra)


def row_differences(recorded: dict, replayed: dict) -> list[str]:
    """How a table row driven again differs from the recorded one (empty: it replays)."""
    where = f"{recorded['driver']} on {recorded['track']}, {recorded['setting']}" + (
        f" {recorded['value']:g}" if "value" in recorded else "")
    found = [f"{where}: {key} {recorded[key]} recorded, {replayed[key]} today"
             for key, tolerance in (("completion_rate", 1e-9), ("mean_progress", RETURN_TOLERANCE))
             if abs(recorded[key] - replayed[key]) > tolerance]
    then, now = recorded["mean_lap_time_s"], replayed["mean_lap_time_s"]
    if (then is None) != (now is None) or (then is not None and abs(then - now) > LAP_TOLERANCE_S):
        found.append(f"{where}: mean lap {then} recorded, {now} today")
    return found


def remake(path: str | Path) -> list[str]:
    """Replay the whole file and, where it differs, write today's evaluation over it; returns the
    differences it had."""
    recorded = read_evaluation(path)
    replayed = replay(path)
    found = differences(recorded, replayed)
    if found:
        write_text(Path(path), json.dumps(replayed, indent=2) + "\n")  # as `evaluate --json` prints it
    return found


def check(path: str | Path, episodes: int | None = None, rows: int | None = None, write: bool = False) -> list[str]:
    """What differs when a recorded file is driven again (empty: it replays): an evaluation's first
    ``episodes`` (all with None), a table's first ``rows``. ``write``: replay all of it and write today's
    numbers over a file that differs."""
    recorded = read_record(path)
    if not is_table(recorded):
        if write:
            return remake(path)
        return differences(read_evaluation(path), replay(path, episodes))
    entries = table_rows(recorded)[:None if write else rows]
    found = []
    for entry in entries:
        today = replay_row(entry)
        changed = row_differences(entry[0], today)
        found += changed
        if changed:
            entry[0].update(today)  # the row of `recorded` itself
    if write and found:
        write_text(Path(path), json.dumps(recorded, indent=2) + "\n")
    return found
