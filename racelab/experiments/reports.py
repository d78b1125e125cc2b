"""What every chapter's `racelab report` shares: reading a run's files, its learning curve, saving a figure.

A run is a dict of `racelab.experiments.sweep.recorded_runs` (``record`` its model.json, ``log`` the
rows of its log.csv, one per training episode, as strings).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def read_optional(path: Path) -> dict | None:
    """The JSON file at ``path``, or None when it does not exist (an evaluation not made yet)."""
    return json.loads(path.read_text()) if path.exists() else None


def within(run: dict, steps: int) -> list[dict]:
    """The run's training episodes that ended within its first ``steps`` env steps."""
    return [row for row in run["log"] if int(row["env_step"]) <= steps]


def smoothed_returns(run: dict, window: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """(env step, mean return of the last ``window`` episodes) at each training episode's end from
    the ``window``-th on (fewer episodes: one point, their mean)."""
    steps = np.array([int(row["env_step"]) for row in run["log"]])
    returns = np.array([float(row["return"]) for row in run["log"]])
    kernel = np.ones(min(window, len(returns))) / min(window, len(returns))
    return steps[len(kernel) - 1:], np.convolve(returns, kernel, mode="valid")


def save_figure(fig, path: Path) -> None:
    """Write ``fig`` to ``path`` (its folder made), 100 dpi, and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
