"""Paper 001's sim-to-real test, as a proxy: agents trained in the nominal simulator, driven in the
"real car" variant of the env (`racelab.envs.setups.REAL_CAR`: 3 m/s, lower tyre friction, lidar
noise, actuation delay), and the lap-time degradation as each effect alone is swept.

Paper 001 Table 7.1 (its real F1TENTH car on the CIIRC track, 1-3 m/s, three tries each, the agents
trained on CIIRC): Follow the Gap 23.95 s, TD3 22.54 s, Dreamer 22.35 s. Here every driver is
evaluated the same way (`racelab.experiments.training.evaluate_checkpoint` for the agents, with
their recorded env and the setting's arguments over it; `racelab.experiments.drive` for Follow the
Gap, from random places at rest), in `SETTINGS`: the nominal simulator at 3 m/s and the real car.

``python -m racelab sim2real --checkpoint td3=data/runs/chapter06/td3_3mps_ciirc_s0/model.pt
--tracks ciirc columbia --sweep-track ciirc --out data/results/sim_to_real.json`` writes both
tables; ``--figure`` draws the degradation.
"""
from __future__ import annotations

import time

from racelab.envs.setups import REAL_CAR
from racelab.experiments.drive import drive, summarise
from racelab.experiments.provenance import git_commit, provenance
from racelab.experiments.training import evaluate_checkpoint
from racelab.sim.track import load_track

FTG = "ftg"  # the driver name of Follow the Gap, which needs no checkpoint
NOMINAL = {"speed_limit_mps": REAL_CAR["speed_limit_mps"]}
SETTINGS = {"sim": NOMINAL, "real": REAL_CAR}
# Paper 001's real car ran on CIIRC (its 7.6).
TRACKS = ("ciirc",)
# Each effect alone over the nominal 3 m/s car, from none to beyond the real car's (`REAL_CAR`).
DEGRADATION = {"friction_scale": (1.0, 0.8, 0.6, 0.45, 0.3),
               "action_delay_s": (0.0, 0.04, 0.08, 0.12, 0.2),
               "lidar_noise_std": (0.0, 0.02, 0.05, 0.1, 0.2)}
PAPER001_TABLE71 = {"ftg": 23.95, "td3": 22.54, "dreamer": 22.35}  # s, CIIRC, the real car


def evaluate_driver(driver: str, checkpoint: str | None, track: str, env_kwargs: dict, episodes: int,
                    seed: int | None = None) -> dict:
    """One driver's evaluation summary (completion, lap times, progress, episodes) on `track` with
    `env_kwargs`: Follow the Gap when `checkpoint` is None, else the checkpoint's agent. ``seed``: the
    first episode's (None: `drive`'s 0 for Follow the Gap, `evaluate`'s 10,000 for an agent)."""
    if checkpoint is None:
        runs = drive(FTG, track, episodes=episodes, seed=seed or 0, spawn="random", env_kwargs=env_kwargs)
        return summarise(load_track(track).name, FTG, None, runs)

    return evaluate_checkpoint(checkpoint, episodes=episodes, track=track, env_kwargs=env_kwargs,
                               **({} if seed is None else {"seed": seed}))


def row(driver: str, track: str, setting: str, result: dict, **extra) -> dict:
    """A table row: the summary's numbers without its episodes."""
    return {"driver": driver, "track": track, "setting": setting, **extra,
            "completion_rate": result["completion_rate"], "mean_lap_time_s": result["mean_lap_time_s"],
            "mean_progress": result["mean_progress"], "episodes": len(result["episodes"])}


def table71(drivers: dict[str, str | None], tracks=TRACKS, episodes: int = 5) -> list[dict]:
    """Every driver (name -> checkpoint, None for Follow the Gap) on every track in every `SETTINGS`."""
    return [row(name, track, setting, evaluate_driver(name, checkpoint, track, kwargs, episodes))
            for name, checkpoint in drivers.items() for track in tracks for setting, kwargs in SETTINGS.items()]


def effect_points(name: str, checkpoint: str | None, track: str, episodes: int, sweeps: dict,
                  base: dict = NOMINAL, seed: int | None = None) -> list[dict]:
    """One driver on `track` as each effect of `sweeps` alone, over ``base``, takes each of its values."""
    return [row(name, track, effect, evaluate_driver(name, checkpoint, track, {**base, effect: value}, episodes, seed),
                value=value)
            for effect, values in sweeps.items() for value in values]


def degradation(drivers: dict[str, str | None], track: str = TRACKS[0], episodes: int = 3,
                sweeps: dict = DEGRADATION) -> list[dict]:
    """Every driver on `track` as each effect of `sweeps` alone takes each of its values."""
    return [p for name, checkpoint in drivers.items() for p in effect_points(name, checkpoint, track, episodes, sweeps)]


def sim_to_real(drivers: dict[str, str | None], tracks=TRACKS, episodes: int = 5, sweep_episodes: int = 3,
                sweep_track: str | None = None) -> dict:
    """Both tables and where they came from (JSON-ready): Table 7.1's analog on `tracks`, the
    degradation on `sweep_track` (a track every driver laps in the nominal sim; None: no sweep)."""
    git_commit()  # the code this process runs (`provenance.git_commit`)
    start = time.perf_counter()
    result = {"settings": SETTINGS, "drivers": dict(drivers),
              "paper001_table71_s": PAPER001_TABLE71, "table71": table71(drivers, tracks, episodes)}
    if sweep_track is not None:
        result["degradation"] = degradation(drivers, sweep_track, sweep_episodes)
    result["provenance"] = provenance(time.perf_counter() - start)
    return result


def plot_degradation(result: dict, out) -> None:
    """One panel per effect: mean lap time (filled markers; none without a lap) and completion
    (the bars' share) of each driver against the effect's value."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["degradation"]
    effects = list(dict.fromkeys(r["setting"] for r in rows))
    drivers = list(dict.fromkeys(r["driver"] for r in rows))
    fig, axes = plt.subplots(2, len(effects), figsize=(4 * len(effects), 5.5), sharex="col", squeeze=False)
    for j, effect in enumerate(effects):
        for driver in drivers:
            mine = [r for r in rows if r["setting"] == effect and r["driver"] == driver]
            values = [r["value"] for r in mine]
            laps = [r["mean_lap_time_s"] if r["mean_lap_time_s"] is not None else float("nan") for r in mine]
            axes[0, j].plot(values, laps, "o-", label=driver)
            axes[1, j].plot(values, [100 * r["completion_rate"] for r in mine], "s--", label=driver)
        axes[0, j].set_title(effect)
        axes[1, j].set_xlabel(effect)
        axes[1, j].set_ylim(-5, 105)
    axes[0, 0].set_ylabel("mean lap time (s)")
    axes[1, 0].set_ylabel("episodes lapped (%)")
    axes[0, 0].legend()
    fig.suptitle(f"Lap-time degradation on {rows[0]['track']}: each real-car effect alone, at 3 m/s")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def cell(r: dict) -> str:
    """A row's completion and mean lap time, e.g. "80 % lapped, 15.30 s"."""
    lap = "-" if r["mean_lap_time_s"] is None else f"{r['mean_lap_time_s']:.2f} s"
    return f"{100 * r['completion_rate']:.0f} % lapped, {lap}"


def degradation_markdown(result: dict) -> str:
    """The degradation sweep as a table: per effect and value, each driver's completion and lap time."""
    rows = result["degradation"]
    drivers = list(dict.fromkeys(r["driver"] for r in rows))
    cells = {(r["setting"], r["value"], r["driver"]): r for r in rows}
    lines = ["| effect | value | " + " | ".join(drivers) + " |", "| --- | --- |" + " --- |" * len(drivers)]
    for effect, value in dict.fromkeys((r["setting"], r["value"]) for r in rows):
        lines.append(f"| {effect} | {value:g} | " + " | ".join(cell(cells[effect, value, d]) for d in drivers) + " |")
    return "\n".join(lines)


def markdown(result: dict) -> str:
    """Table 7.1's analog: per driver and track, completion and mean lap time in each setting."""
    cells = {(r["driver"], r["track"], r["setting"]): r for r in result["table71"]}
    pairs = list(dict.fromkeys((r["driver"], r["track"]) for r in result["table71"]))
    lines = ["| driver | track | nominal sim (3 m/s) | real-car variant | paper 001's real car |",
             "| --- | --- | --- | --- | --- |"]
    for driver, track in pairs:
        paper = PAPER001_TABLE71.get(driver) if track == "ciirc" else None
        lines.append(f"| {driver} | {track} | {cell(cells[driver, track, 'sim'])} | {cell(cells[driver, track, 'real'])} "
                     f"| {'-' if paper is None else f'{paper:.2f} s'} |")
    return "\n".join(lines)
