"""What the chapters' reports share: reading evaluation files, a table cell over evaluation
episodes, percentages as text, and saving figures (`racelab.experiments.chapter05`, `chapter06`
and the chapter 08 report in `racelab.experiments.sweep`)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def read_json(path: Path) -> dict | None:
    """The JSON document at ``path``, None when there is no such file (an evaluation not made yet)."""
    return json.loads(path.read_text()) if path.exists() else None


def percent(x: float) -> str:
    """A share as "42 %", "-" for NaN."""
    return "-" if x != x else f"{100 * x:.0f} %"


def cell(evaluations: list[dict]) -> dict:
    """Completion, progress and lap time over the episodes of several evaluations (seeds)."""
    episodes = [e for ev in evaluations for e in ev["episodes"]]
    laps = [e["lap_time_s"] for e in episodes if e["completed"]]
    return {"episodes": len(episodes), "completion": len(laps) / len(episodes) if episodes else float("nan"),
            # share of a lap driven forwards (0 to 1): a car that turns round runs up negative progress
            "progress": float(np.mean([min(max(e["progress"], 0.0), 1.0) for e in episodes])) if episodes else float("nan"),
            "wrong_way": sum(e["progress"] < 0 for e in episodes),
            "lap_time_s": float(np.mean(laps)) if laps else None,
            "lap_time_sd": float(np.std(laps)) if len(laps) > 1 else None,
            "crashed": float(np.mean([e["crashed"] for e in episodes])) if episodes else float("nan"),
            "seeds_lapping": sum(any(e["completed"] for e in ev["episodes"]) for ev in evaluations),
            "seeds": len(evaluations)}


def smoothed_returns(run: dict, window: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """(env step, mean return of the last ``window`` episodes) along a recorded run's log.csv."""
    steps = np.array([int(row["env_step"]) for row in run["log"]])
    returns = np.array([float(row["return"]) for row in run["log"]])
    kernel = np.ones(min(window, len(returns))) / min(window, len(returns))
    return steps[len(kernel) - 1:], np.convolve(returns, kernel, mode="valid")


def save_figure(fig, path: Path) -> None:
    """Write ``fig`` to ``path`` (its folder made if needed) and close it."""
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
