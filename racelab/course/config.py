"""The one place that chooses each chapter's track, and quick mode.

`notebooks/course.json` names the track of every chapter (a shipped name or a CSV path,
relative to the notebooks folder). An instructor edits that file, or sets
``RACELAB_TRACK=NAME_OR_PATH`` to run any chapter on another track for one session.
``RACELAB_QUICK=1`` shrinks every long cell (training budgets, episode counts) so a
notebook runs top to bottom in a minute or two; the analysis cells then use the results
shipped in data/.
"""
from __future__ import annotations

import json
import os

from racelab.paths import REPO_DIR
from racelab.sim.track import Track, load_track

COURSE_FILE = REPO_DIR / "notebooks" / "course.json"


def quick_mode() -> bool:
    return os.environ.get("RACELAB_QUICK", "").strip() not in ("", "0", "false", "False")


def quick(full, small):
    """`small` in quick mode, `full` otherwise: e.g. ``steps = quick(200_000, 2_000)``."""
    return small if quick_mode() else full


def chapter_track_name(chapter: int) -> str:
    override = os.environ.get("RACELAB_TRACK")
    if override:
        return override
    config = json.loads(COURSE_FILE.read_text())
    entry = config.get("chapters", {}).get(f"{chapter:02d}", {})
    name = entry.get("track", config["default_track"])
    path = COURSE_FILE.parent / name
    return str(path) if name.endswith(".csv") else name


def chapter_track(chapter: int) -> Track:
    """The track chapter `chapter` runs on (see the module docstring)."""
    return load_track(chapter_track_name(chapter))


__all__ = ["COURSE_FILE", "chapter_track", "chapter_track_name", "quick", "quick_mode"]
