"""What the chapters' reports share (`racelab.experiments.chapters.chapter04` to `chapter08`): a sweep's runs with
their evaluations on every track (`read_runs`, over `racelab.experiments.records`), the table cells (completion, progress, lap time over seeds), Follow the Gap's rows of a
baseline table, percentages and lap times as text, learning curves, heat maps and saving figures."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from racelab.experiments.records import read_json, recorded_runs
from racelab.experiments.training import first_lap_step, prefill_steps


def read_runs(experiment: str, tags, tracks, settings=()) -> list[dict]:
    """The recorded runs of `experiment`, each with its variant tag (the first of `tags` its name
    carries after the algorithm, "" for none), its final model's evaluation on each of `tracks`,
    ``cross[track]``, and in each other setting of `settings`, ``settings[name][track]`` (from
    ``eval_on_TRACK.json`` and ``eval_NAME_on_TRACK.json``; None where missing)."""
    found = []
    for run in recorded_runs(experiment):
        directory = run["directory"]
        run["tag"] = next((t for t in tags if run["name"].startswith(f"{run['algorithm']}_{t}_")), "")
        run["cross"] = {t: read_json(directory / f"eval_on_{t}.json") for t in tracks}
        run["settings"] = {name: {t: read_json(directory / f"eval_{name}_on_{t}.json") for t in tracks}
                           for name in settings}
        found.append(run)
    return found


def budget_lines(all_runs: list[dict], extra: dict | None = None) -> list[str]:
    """A Markdown table of each run's budget: env steps, wall time, speed, training episodes, first
    training lap (of an episode the agent drove whole, from log.csv: Dreamer's Follow the Gap prefill
    laps too), commit; ``extra`` {header: function of the run} adds columns after the run's name."""
    extra = extra or {}
    lines = ["## Budget", "", "| run | " + "".join(f"{h} | " for h in extra) + "env steps | wall (min) | env steps/s | "
             "training episodes | first training lap (step) | commit |", "| --- |" + " --- |" * (6 + len(extra))]
    for r in all_runs:
        rec = r["record"]
        first = first_lap_step(r["log"], prefill_steps(rec["algorithm"], rec.get("run", {}).get("config", {})))
        lines.append(f"| {r['name']} | " + "".join(f"{column(r)} | " for column in extra.values())
                     + f"{rec['steps']} | {rec['wall_s'] / 60:.1f} | {rec['env_steps_per_s']} | "
                     f"{rec.get('episodes', len(r['log']))} | {'never' if first is None else first} | "
                     f"{rec.get('commit', '?')[:8]} |")
    return lines + [""]


def ftg_rows(path: Path) -> dict[str, dict]:
    """Follow the Gap's row of a baseline table (`racelab baseline --out`), per track; {} if not made yet."""
    if not path.exists():
        return {}
    return {row["track"]: row for row in json.loads(path.read_text())["rows"] if row["controller"] == "ftg"}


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


def cross_track(main: list[dict], tracks) -> dict[tuple[str, str], dict]:
    """(training track, evaluation track) -> `cell` over the seeds trained on the first."""
    table = {}
    for trained in tracks:
        for evaluated in tracks:
            evaluations = [r["cross"][evaluated] for r in main if r["track"] == trained and r["cross"][evaluated]]
            if evaluations:
                table[(trained, evaluated)] = cell(evaluations)
    return table


def cross_track_rows(agents: dict[str, list[dict]], tracks, ftgs: dict[str, dict]) -> tuple[list[str], list[list]]:
    """A cross-track table's rows, for its Markdown (`cross_track_lines`) and its heat map
    (`plot_cross_track`): each agent's (label: runs) `cross_track` cells, a row per training track
    with an evaluation ("LABEL TRACK"), then each Follow the Gap (label: `ftg_rows`) as cells
    (`ftg_as_cell`). Returns (row labels, rows of cells, None where missing)."""
    labels, rows = [], []
    for label, chosen in agents.items():
        table = cross_track(chosen, tracks)
        for trained in tracks:
            cells = [table.get((trained, evaluated)) for evaluated in tracks]
            if any(cells):
                labels.append(f"{label} {trained}")
                rows.append(cells)
    for label, ftg in ftgs.items():
        if ftg:
            labels.append(label)
            rows.append([ftg_as_cell(ftg.get(t)) for t in tracks])
    return labels, rows


def cross_track_lines(title: str, labels: list[str], rows: list[list], tracks) -> list[str]:
    """`cross_track_rows` as a Markdown table under ``## title``, each cell completion / progress / lap time."""
    lines = [f"## {title}: completion / progress / lap time (s)", "",
             "| trained on \\ evaluated on | " + " | ".join(tracks) + " |", "| --- |" + " --- |" * len(tracks)]
    return lines + [f"| {label} | " + " | ".join("-" if c is None else summary(c) for c in cells) + " |"
                    for label, cells in zip(labels, rows)]


def plot_cross_track(path: Path, limit_mps: float, labels: list[str], rows: list[list], tracks) -> None:
    """`cross_track_rows` of agents limited to ``limit_mps`` as a `heat_map` with a colour bar, written to
    ``path`` (nothing without rows)."""
    import matplotlib.pyplot as plt

    if not rows:
        return
    fig, ax = plt.subplots(figsize=(7, 1.0 + 0.75 * len(rows)))
    image = heat_map(ax, rows, list(tracks), labels)
    ax.set_xlabel("evaluated on")
    fig.colorbar(image, ax=ax, label="mean progress (share of a lap)")
    ax.set_title(f"cross-track at {limit_mps:g} m/s: completion and lap time; colour: progress")
    save_figure(fig, path)


def percent(x: float) -> str:
    """A share as "42 %", "-" for NaN."""
    return "-" if x != x else f"{100 * x:.0f} %"


def lap_text(c: dict) -> str:
    """A cell's mean lap time (± its spread over episodes), "-" without a lap."""
    if c["lap_time_s"] is None:
        return "-"
    return f"{c['lap_time_s']:.2f}" + (f" ± {c['lap_time_sd']:.2f}" if c["lap_time_sd"] is not None else "")


def summary(c: dict) -> str:
    """A cell as completion / progress / lap time."""
    return f"{percent(c['completion'])} / {percent(c['progress'])} / {lap_text(c)}"


def ftg_cell(row: dict | None) -> str:
    """A Follow the Gap row as completion / lap time (with progress too: `summary` of `ftg_as_cell`)."""
    if row is None:
        return "-"
    lap = row["mean_lap_time_s"]
    return f"{percent(row['completion_rate'])} / {'-' if lap is None else f'{lap:.2f}'}"


def ftg_as_cell(row: dict | None) -> dict | None:
    """A Follow the Gap row as a `cell`'s completion, progress (forwards, at most a lap) and lap time."""
    if row is None:
        return None
    return {"completion": row["completion_rate"], "progress": min(row["mean_progress"], 1.0),
            "lap_time_s": row["mean_lap_time_s"], "lap_time_sd": None}


def heat_map(ax, cells: list[list[dict | None]], columns: list[str], rows: list[str]):
    """Draw a table on ``ax``: each cell coloured by its mean progress (0 to 1), its completion and
    mean lap time written in it; ``cells[i][j]`` has a `cell`'s completion, progress and lap_time_s
    (None: left blank). Returns the image, for a colour bar."""
    grid = np.array([[np.nan if c is None else c["progress"] for c in row] for row in cells], dtype=float)
    image = ax.imshow(grid, vmin=0, vmax=1, cmap="viridis")
    for i, row in enumerate(cells):
        for j, c in enumerate(row):
            if c is not None:
                lap = "" if c["lap_time_s"] is None else f"\n{c['lap_time_s']:.1f} s"
                ax.text(j, i, percent(c["completion"]) + lap, ha="center", va="center", fontsize=8,
                        color="w" if grid[i, j] < 0.6 else "k")
    ax.set_xticks(range(len(columns)), columns)
    ax.set_yticks(range(len(rows)), rows)
    return image


def within(run: dict, steps: int) -> list[dict]:
    """The run's training episodes that ended within its first ``steps`` env steps."""
    return [row for row in run["log"] if int(row["env_step"]) <= steps]


def save_figure(fig, path: Path) -> None:
    """Write ``fig`` to ``path`` (its folder made if needed) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def plot_groups(ax, chosen: list[dict], by: str, unnamed: str, window: int = 20, steps: int | None = None) -> None:
    """Each run's `smoothed` learning curve on ``ax`` (up to ``steps`` env steps), one colour and one
    legend entry per value of ``run[by]`` (the tag or the algorithm; ``unnamed`` labels "")."""
    groups = sorted({r[by] for r in chosen})
    for r in sorted(chosen, key=lambda r: r["name"]):
        x, y = smoothed(r, window)
        keep = x <= (steps or x.max(initial=0))
        first = r is min((q for q in chosen if q[by] == r[by]), key=lambda q: q["name"])
        ax.plot(x[keep], y[keep], lw=1.0, color=f"C{groups.index(r[by]) % 10}",
                label=(r[by] or unnamed) if first else None)
    ax.set_xlabel("env steps")


def smoothed(run: dict, window: int = 20, x: str = "env_step") -> tuple[np.ndarray, np.ndarray]:
    """The run's training-episode returns, a `window`-episode running mean, against the log's column
    `x` (``env_step``, or ``wall_s`` for wall-clock seconds)."""
    xs = np.array([float(row[x]) for row in run["log"]])
    returns = np.array([float(row["return"]) for row in run["log"]])
    kernel = np.ones(min(window, len(returns))) / min(window, len(returns))
    return xs[len(kernel) - 1:], np.convolve(returns, kernel, mode="valid")
