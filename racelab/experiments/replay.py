"""Replaying a recorded evaluation (``eval*.json``) on today's code: the same checkpoint, track, seeds and
env arguments, episode by episode (`python -m racelab replay FILE...`; tests/test_replay.py replays one
evaluation of every shipped checkpoint).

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
from racelab.paths import REPO_DIR

RETURN_TOLERANCE = 1.5e-3  # returns are recorded to 3 decimals
LAP_TOLERANCE_S = 1e-3
DEFAULT_SEED = 10_000  # the evaluations recorded before files named their seed used it


def read_evaluation(path: str | Path) -> dict:
    """A recorded evaluation file, checked for what a replay needs."""
    path = Path(path)
    try:
        recorded = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"cannot read the evaluation {path}: {error}") from None
    missing = [k for k in ("checkpoint", "returns", "episodes", "track") if k not in recorded]
    if missing:
        raise ValueError(f"{path} is not a checkpoint's evaluation: it has no {', '.join(missing)}")
    return recorded


def checkpoint_path(recorded: dict) -> Path:
    """The recorded checkpoint, relative to the repository (as `evaluate` records it)."""
    path = Path(recorded["checkpoint"])
    return path if path.is_absolute() else REPO_DIR / path


def replay(path: str | Path, episodes: int | None = None) -> dict:
    """Evaluate the recorded checkpoint again with the file's own settings: all its episodes, or the first
    ``episodes`` of them."""
    from racelab.experiments.training import evaluate_checkpoint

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


def remake(path: str | Path) -> list[str]:
    """Replay the whole file and, where it differs, write today's evaluation over it; returns the
    differences it had."""
    recorded = read_evaluation(path)
    replayed = replay(path)
    found = differences(recorded, replayed)
    if found:
        write_text(Path(path), json.dumps(replayed, indent=2) + "\n")  # as `evaluate --json` prints it
    return found
