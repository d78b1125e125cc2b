"""Held-out stress: where each agent stops lapping as one real-car effect grows (chapters 06 and 07).

Every driver is evaluated on its own training track at each value of `STRESS`, one effect at a time over
its recorded env (and Follow the Gap over `sim_to_real.NOMINAL`, the 3 m/s car), `episodes` episodes a
point from random spawns with reset seeds ``seed, seed + 1, ...`` (`STRESS_SEED`: disjoint from training,
whose resets draw from the run's seed 0-4, and from ``eval.json``'s 10,000-10,019). A driver *holds* at a
value where it laps at least `HOLDS` of the episodes; its **breaking point** is the first value of the
grid, from mild to harsh, at which it no longer does: it lies between the last value held before it and
that value. The whole grid is driven (a driver can break and then hold again; the points record it).

``python -m racelab stress data/runs/chapter06/td3_3mps_*_s*/model.pt --ftg --out
data/results/chapter06_stress.json`` writes every point and the breaking points.
"""
from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np

from racelab.experiments.provenance import git_commit, provenance
from racelab.experiments.sim_to_real import FTG, NOMINAL, effect_points
from racelab.experiments.training import env_from_metadata, load_agent
from racelab.paths import repo_relative

# From none to well beyond paper 001's real car (`racelab.envs.setups.REAL_CAR`); delays in whole 25 Hz
# control steps (0.04 s each), as the env rounds them.
STRESS = {"lidar_noise_std": (0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5),
          "action_delay_s": (0.0, 0.04, 0.08, 0.12, 0.16, 0.2, 0.28),
          "friction_scale": (1.0, 0.8, 0.6, 0.5, 0.45, 0.4, 0.35, 0.3)}
UNITS = {"lidar_noise_std": "m", "action_delay_s": "s", "friction_scale": "x mu"}
STRESS_SEED = 30_000
STRESS_EPISODES = 10
HOLDS = 0.5  # share of the episodes lapped


def driver_name(checkpoint: str | Path) -> str:
    """A checkpoint's driver name: its run directory, with ``:best`` for a best.pt."""
    path = Path(checkpoint)
    return path.parent.name + (":best" if path.stem == "best" else "")


def group_name(driver: str) -> str:
    """The seeds' common name: ``td3_3mps_ciirc_s3`` -> ``td3_3mps_ciirc``."""
    return re.sub(r"_s\d+(?=$|:)", "", driver)


def breaking_point(points: list[dict]) -> dict:
    """The first value of an effect's points (mild to harsh) lapped in fewer than `HOLDS` of its episodes,
    and the value held just before it (None: it broke at the first value, i.e. does not lap at all; a
    None ``breaks``: it held everywhere)."""
    held = None
    for p in points:
        if p["completion_rate"] < HOLDS:
            return {"holds": held, "breaks": p["value"]}
        held = p["value"]
    return {"holds": held, "breaks": None}


def base_env(checkpoint: str | None) -> dict:
    """What each effect is added to: an agent's own recorded env (nothing over it), Follow the Gap's 3 m/s car."""
    return NOMINAL if checkpoint is None else {}


def checkpoint_track(checkpoint: str | Path) -> str:
    """The track a checkpoint trained on (its metadata's)."""
    return env_from_metadata(f"checkpoint {checkpoint}", load_agent(checkpoint).metadata)[1]["track"]


def stress(checkpoints: list[str | Path], ftg: bool = False, episodes: int = STRESS_EPISODES,
           seed: int = STRESS_SEED, sweeps: dict | None = None) -> dict:
    """Every checkpoint on its own track (and with ``ftg`` Follow the Gap on each of those tracks) over
    `sweeps` (default `STRESS`): the points, each driver's breaking points and where they came from
    (JSON-ready)."""
    sweeps = STRESS if sweeps is None else sweeps
    git_commit()  # the code this process runs (`provenance.git_commit`)
    start = time.perf_counter()
    drivers = {driver_name(c): (repo_relative(c), checkpoint_track(c)) for c in checkpoints}
    if ftg:
        for track in dict.fromkeys(t for _, t in drivers.values()):
            drivers[f"{FTG}_{track}"] = (None, track)
    points = [p for name, (checkpoint, track) in drivers.items()
              for p in effect_points(name, checkpoint, track, episodes, sweeps, base_env(checkpoint), seed)]
    return {"sweeps": {k: list(v) for k, v in sweeps.items()}, "holds": HOLDS, "episodes": episodes, "seed": seed,
            "drivers": {name: {"checkpoint": c, "track": t} for name, (c, t) in drivers.items()},
            "points": points, "breaking_points": breaking_points(points),
            "provenance": provenance(time.perf_counter() - start, seed=seed)}


def breaking_points(points: list[dict]) -> list[dict]:
    """Per driver and effect: its track, and the values it holds and breaks at."""
    keys = dict.fromkeys((p["driver"], p["track"], p["setting"]) for p in points)
    return [{"driver": d, "track": t, "effect": e,
             **breaking_point([p for p in points if (p["driver"], p["track"], p["setting"]) == (d, t, e)])}
            for d, t, e in keys]


def _cell(found: list[dict], harshest: float) -> str:
    """The seeds' breaking points of one effect: their median and range, how many never broke and how
    many do not lap at all, e.g. "0.15 (0.1-0.2) in 4; holds to 0.5 in 1 (5 seeds)" (no counts for one
    driver, such as Follow the Gap)."""
    broke = [b["breaks"] for b in found if b["breaks"] is not None and b["holds"] is not None]
    never = sum(b["breaks"] is None for b in found)
    none = sum(b["holds"] is None for b in found)
    many = len(found) > 1

    def of(n: int) -> str:
        return f" in {n}" if many and n < len(found) else ""
    parts = []
    if broke:
        low, high = min(broke), max(broke)
        spread = f" ({low:g}-{high:g})" if low != high else ""
        parts.append(f"{float(np.median(broke)):g}{spread}{of(len(broke))}")
    if never:
        parts.append(f"holds to {harshest:g}{of(never)}")
    if none:
        parts.append(f"no lap{of(none)}")
    return "; ".join(parts) + (f" ({len(found)} seeds)" if many else "")


def markdown(result: dict) -> str:
    """Breaking points per driver group (the seeds of one run name) and track: the median of the seeds'
    breaking points and their range, and the seed count."""
    found = result["breaking_points"]
    effects = list(result["sweeps"])
    groups = list(dict.fromkeys((group_name(b["driver"]), b["track"]) for b in found))
    lines = ["| driver | track | " + " | ".join(f"{e} ({UNITS.get(e, '')})" for e in effects) + " |",
             "| --- | --- |" + " --- |" * len(effects)]
    for group, track in groups:
        mine = [b for b in found if (group_name(b["driver"]), b["track"]) == (group, track)]
        lines.append(f"| {group} | {track} | "
                     + " | ".join(_cell([b for b in mine if b["effect"] == e], result["sweeps"][e][-1]) for e in effects) + " |")
    return "\n".join(lines)


def report_lines(result: dict | None, command: str) -> list[str]:
    """A chapter report's section: the breaking points and the command that made them (``command``,
    printed when the file is not made yet)."""
    lines = ["## Breaking points: held-out stress on each agent's own track", ""]
    if result is None:
        return lines + [f"Not made yet: `{command}`.", ""]
    made = result["provenance"]
    return lines + [
        f"`{made['command']}` (commit {made['commit'][:8]}, {made['wall_s'] / 60:.0f} min). Each effect alone over the "
        f"driver's own env (Follow the Gap: the {NOMINAL['speed_limit_mps']:g} m/s car), {result['episodes']} episodes "
        f"a point from random spawns, reset seeds {result['seed']:,}-{result['seed'] + result['episodes'] - 1:,} "
        "(disjoint from training's and from eval.json's). A cell: the median over seeds of the first value at which "
        f"the driver laps fewer than {100 * result['holds']:.0f} % of the episodes, the seeds' range, the seeds that "
        "hold at every value and those that do not lap at all, and the seed count. Values tried: "
        + "; ".join(f"{e} {', '.join(f'{v:g}' for v in vs)}" for e, vs in result["sweeps"].items()) + ".", "",
        markdown(result), ""]
