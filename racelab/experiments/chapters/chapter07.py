"""`python -m racelab report chapter07`: Dreamer on lidar (paper 001), beside chapter 06's TD3 and
Follow the Gap at the same 3 m/s, in the nominal simulator and in the real-car variant, rebuilt
from the recorded runs of `python -m racelab sweep chapter07` (``data/runs/chapter07/``).

Every number comes from a file: each run's ``model.json`` (budget, wall time), ``log.csv`` (one
row per training episode, with its env step and wall-clock seconds), ``eval_on_TRACK.json`` and
``eval_real_on_TRACK.json`` (the final model on each paper track, 5 episodes, in the nominal sim
and in `racelab.envs.setups.REAL_CAR`); chapter 06's 3 m/s TD3 runs (``data/runs/chapter06/
td3_3mps_*``); Follow the Gap at 3 m/s (``data/results/baseline_paper001_3mps.json``); and
``data/results/sim_to_real.json`` (`racelab.experiments.sim_to_real`: Table 7.1's analog for Follow
the Gap and TD3, and the degradation sweep). The world model's diagnostics
(`racelab.experiments.imagination`) are computed from each Dreamer checkpoint on one episode.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from racelab.envs.setups import DOMAIN_RANDOMIZED, REAL_CAR
from racelab.experiments import stress
from racelab.experiments.chapters import chapter06
from racelab.experiments.chapters.chapter06 import (F1TENTH_ID, PAPER001_TRACKS, SLOW_ENV, SLOW_LIMIT_MPS, SLOW_STEPS,
                                                    SLOW_TAG, TD3_CONFIG)
from racelab.experiments.records import read_json, unrecorded_runs
from racelab.experiments.reporting import (budget_lines, cell, cross_track_lines, cross_track_rows, plot_cross_track,
                                           percent, read_runs, save_figure, smoothed, summary)
from racelab.experiments.runner import HEADLINE_SEEDS, Run
from racelab.experiments.sim_to_real import PAPER001_TABLE71, degradation_markdown, markdown, plot_degradation
from racelab.paths import DATA_DIR

EXPERIMENT = "chapter07"
REAL = "real"  # the evaluation setting name of the real-car variant (eval_real_on_TRACK.json)

# ----------------------------------------------------------------------------------------------
# The grid (`python -m racelab sweep chapter07`)
# ----------------------------------------------------------------------------------------------
# Dreamer's budget: the first Dreamer (Treitlstrasse, seed 0, a 50k-step run lost with its session's
# machine at 47k) lapped its track from 14,000 env steps, in 16.8 s by 17,000. A run must finish within
# one working session: 20k env steps and the evaluation took 14-24 minutes of one core on session 11's
# machine, and would take about 100 on the earlier, slower one.
CHAPTER07_STEPS = 20_000
# Dreamer on chapter 06's 3 m/s set-up (`SLOW_ENV`, so the tables compare with its TD3), but one scan:
# Dreamer's recurrent state sees the motion, and its Follow the Gap prefill reads the lidar alone.
DREAMER_ENV = {k: v for k, v in SLOW_ENV.items() if k != "frame_stack"}
# The compact CPU configuration (DreamerConfig's defaults), imagining from 128 of the batch's 512
# posterior states, and one update per 4 env steps (250 every 1,000) after the 5,000-step prefill: 3,750
# updates in 20k steps.
DREAMER_CONFIG = {"imagine_starts": 128, "gradient_steps": 250}
# Paper 001's Dreamers that did most: Treitlstrasse's lapped Columbia (its 7.4.2), CIIRC's drove the real car.
CHAPTER07_TRACKS = ("treitlstrasse", "ciirc")
DOMAIN_RANDOMIZED_TAG = f"{SLOW_TAG}dr"


def grid(steps: int = CHAPTER07_STEPS) -> list[Run]:
    """Paper 001's Dreamer study on a CPU: Dreamer on two of the four tracks x five seeds at 3 m/s,
    ``steps`` env steps each, evaluated on all four tracks in the nominal sim and in the real-car
    variant (`racelab.envs.setups.REAL_CAR`, 5 episodes each); then Dreamer and TD3 trained with domain
    randomisation (`racelab.envs.setups.DOMAIN_RANDOMIZED`) on CIIRC, evaluated the same way, TD3 with
    chapter 06's 3 m/s budget (`SLOW_STEPS`) so that it compares with td3_3mps_ciirc_s0."""
    real = tuple((t, REAL, REAL_CAR) for t in PAPER001_TRACKS)
    common = dict(env_id=F1TENTH_ID, cross_tracks=PAPER001_TRACKS, eval_episodes=5, cross_settings=real,
                  default_steps=CHAPTER07_STEPS)
    dreamer = [Run("dreamer", t, s, steps, env_kwargs=DREAMER_ENV, config=DREAMER_CONFIG, tag=SLOW_TAG, **common)
               for s in HEADLINE_SEEDS for t in CHAPTER07_TRACKS]
    randomized = [Run("dreamer", "ciirc", 0, steps, env_kwargs={**DREAMER_ENV, **DOMAIN_RANDOMIZED},
                      config=DREAMER_CONFIG, tag=DOMAIN_RANDOMIZED_TAG, **common),
                  Run("td3", "ciirc", 0, SLOW_STEPS, env_kwargs={**SLOW_ENV, **DOMAIN_RANDOMIZED},
                      config=TD3_CONFIG, tag=DOMAIN_RANDOMIZED_TAG, **{**common, "default_steps": SLOW_STEPS})]
    # Seed 0 of both tracks first, so a sweep cut short has both; then the randomised runs (TD3's, an
    # hour of CPU, before Dreamer's, about two), then seeds 1-4.
    return dreamer[:2] + randomized[::-1] + dreamer[2:]


# ----------------------------------------------------------------------------------------------
# The report (`python -m racelab report chapter07`)
# ----------------------------------------------------------------------------------------------
TAGS = (DOMAIN_RANDOMIZED_TAG, SLOW_TAG)
SIM_TO_REAL = DATA_DIR / "results" / "sim_to_real.json"
STRESS_FILE = DATA_DIR / "results" / "chapter07_stress.json"
STRESS_COMMAND = ("python -m racelab stress data/runs/chapter07/dreamer_3mps_*_s[0-4]/model.pt "
                  "data/runs/chapter07/*_3mpsdr_ciirc_s0/model.pt --ftg --out data/results/chapter07_stress.json")
FIGURES = {"curves": "chapter07_learning_curves.png", "cross_track": "chapter07_cross_track.png",
           "sim_to_real": "chapter07_sim_to_real.png", "degradation": "chapter07_degradation.png",
           "imagination": "chapter07_imagination.png"}
PAPER_FINDINGS = (
    "A Dreamer trained on Treitlstrasse completed all 5 laps on Columbia, the only lap on an unseen track (7.4.2).",
    "Dreamers crawled at about 1 m/s on narrow unseen tracks (7.2.2).",
    "On the real car (CIIRC, 1-3 m/s): FTG 23.95 s, TD3 22.54 s, Dreamer 22.35 s (Table 7.1); the CIIRC agents "
    "crashed twice in the last hairpin before a lap.",
    "The sim-to-real gap came from the simulator's traction set too high (7.6.1).",
)


# ----------------------------------------------------------------------------------------------
# Reading the runs
# ----------------------------------------------------------------------------------------------
def runs() -> list[dict]:
    """Chapter 07's recorded runs, each with its tag (3mps, or 3mpsdr: domain-randomised) and its
    evaluations on every track, nominal ``cross[track]`` and real car ``settings["real"][track]``."""
    return read_runs(EXPERIMENT, TAGS, PAPER001_TRACKS, settings=(REAL,))


def td3_runs() -> list[dict]:
    """Chapter 06's TD3 at 3 m/s (the same set-up as chapter 07's Dreamer, two scans stacked)."""
    return [r for r in chapter06.runs() if r["tag"] == SLOW_TAG]


def sim_to_real_result() -> dict | None:
    """`SIM_TO_REAL`, ``data/results/sim_to_real.json`` (`python -m racelab sim2real`), None before it is made."""
    return read_json(SIM_TO_REAL)


# ----------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------
def report(diagnostics: bool = True) -> str:
    """The chapter's Markdown report; `diagnostics`: also run each Dreamer checkpoint's world-model
    diagnostics (one episode each)."""
    all_runs = runs()
    dreamer = [r for r in all_runs if r["algorithm"] == "dreamer" and r["tag"] == SLOW_TAG]
    randomized = [r for r in all_runs if r["tag"] == DOMAIN_RANDOMIZED_TAG]
    td3 = td3_runs()
    lines = [f"# Chapter 07: Dreamer on lidar ({len(all_runs)} recorded runs)", "",
             f"Every car is limited to {SLOW_LIMIT_MPS:g} m/s, as chapter 06's 3 m/s grid and paper 001's real car.", ""]
    missing = unrecorded_runs(EXPERIMENT, all_runs, grid())
    if missing:
        lines += [f"Not recorded yet: {', '.join(m['name'] + ' (' + m['state'] + ')' for m in missing)}.", ""]
    lines += budget_lines(all_runs, {"best.pt on its own track": best_on_own_track})
    lines += cross_table(dreamer, td3) + real_car_table(dreamer + randomized)
    lines += table71_lines(sim_to_real_result())
    lines += stress.report_lines(read_json(STRESS_FILE), STRESS_COMMAND)
    if diagnostics:
        lines += diagnostics_lines(dreamer)
    lines += ["## Paper 001's findings", ""] + [f"- {finding}" for finding in PAPER_FINDINGS]
    return "\n".join(lines)


def best_on_own_track(run: dict) -> str:
    """The checkpoint of the run's fastest training lap (best.pt) on its own track, completion /
    progress / lap (eval_best.json): Dreamer's policy changes with every batch of updates, and the
    final model can crash where the training episodes just before lapped."""
    return "-" if run["eval_best"] is None else summary(cell([run["eval_best"]]))


def cross_rows(dreamer: list[dict], td3: list[dict]) -> tuple[list[str], list[list]]:
    """The cross-track table's rows (`reporting.cross_track_rows`): Dreamer's and chapter 06's TD3's in
    the nominal sim, one per (algorithm, training track), and Follow the Gap's at 3 m/s."""
    return cross_track_rows({"Dreamer": dreamer, "TD3 (chapter 06)": td3}, PAPER001_TRACKS,
                            chapter06.ftg_baselines(SLOW_LIMIT_MPS))


def cross_table(dreamer: list[dict], td3: list[dict]) -> list[str]:
    """`cross_rows` as Markdown: completion / progress / lap time over seeds."""
    return cross_track_lines(f"Cross-track at {SLOW_LIMIT_MPS:g} m/s", *cross_rows(dreamer, td3), PAPER001_TRACKS) + [""]


def real_car_table(chosen: list[dict]) -> list[str]:
    """Each chapter 07 run's final model on CIIRC (paper 001's real track) and on its own track, in
    the nominal sim and in the real-car variant (chapter 06's TD3: `table71_lines`)."""
    if not chosen:
        return []
    lines = ["## Nominal sim against the real-car variant (5 episodes each)", "",
             "| run | track | nominal: completion / progress / lap | real car: completion / progress / lap |",
             "| --- | --- | --- | --- |"]
    for r in chosen:
        for track in dict.fromkeys(("ciirc", r["track"])):
            nominal, real = r["cross"][track], r["settings"][REAL][track]
            lines.append(f"| {r['name']} | {track} | {'-' if nominal is None else summary(cell([nominal]))} "
                         f"| {'-' if real is None else summary(cell([real]))} |")
    return lines + [""]


def table71_lines(result: dict | None) -> list[str]:
    """Table 7.1's analog (`racelab.experiments.sim_to_real.markdown`) and its command."""
    if result is None:
        return ["## Table 7.1 analog", "", "Not made yet: `python -m racelab sim2real` writes "
                "data/results/sim_to_real.json.", ""]

    lines = ["## Table 7.1 analog: each driver in the nominal sim and in the real-car variant", "",
             f"`{result['provenance']['command']}` (commit {result['provenance']['commit'][:8]}); drivers: "
             + ", ".join(f"{k} ({v or 'no checkpoint'})" for k, v in result["drivers"].items()) + ".", "",
             markdown(result), "",
             "Paper 001's real-car lap times are of agents trained on CIIRC; " + ", ".join(
                 f"{k} {v:.2f} s" for k, v in PAPER001_TABLE71.items()) + ".", ""]
    if "degradation" in result:
        lines += [f"## Degradation on {result['degradation'][0]['track']}: each real-car effect alone at "
                  f"{SLOW_LIMIT_MPS:g} m/s", "", degradation_markdown(result), ""]
    return lines


def diagnostics_lines(dreamer: list[dict]) -> list[str]:
    """The world model's open-loop errors (`racelab.experiments.imagination.diagnose`) of each
    Dreamer's final model, on one episode of its own env."""
    if not dreamer:
        return []
    from racelab.experiments.imagination import diagnose

    lines = ["## What the world model foresees (one episode each, 5 steps filtered, 15 imagined)", "",
             "| run | windows | filtered lidar RMSE | lidar RMSE 1 / 5 / 15 steps ahead | reward MAE 1 / 5 / 15 |",
             "| --- | --- | --- | --- | --- |"]
    for r in dreamer:
        d = diagnose(r["directory"] / "model.pt")
        rmse, mae = d["lidar_rmse"], d["reward_mae"]
        lines.append(f"| {r['name']} | {d['windows']} | {d['filtered_lidar_rmse']:.3f} | "
                     f"{rmse[0]:.3f} / {rmse[4]:.3f} / {rmse[-1]:.3f} | {mae[0]:.3f} / {mae[4]:.3f} / {mae[-1]:.3f} |")
    return lines + ["", "Lidar errors in shares of the 10 m range; reward errors in the reward's units.", ""]


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------
def figures(out: str | Path) -> dict[str, Path]:
    """Draw the chapter's figures into ``out``; returns {name: path} of those drawn (a figure whose
    data is not recorded yet is left out)."""
    out = Path(out)
    all_runs = runs()
    dreamer = [r for r in all_runs if r["algorithm"] == "dreamer" and r["tag"] == SLOW_TAG]
    paths = {name: out / file for name, file in FIGURES.items()}
    td3 = td3_runs()
    plot_curves(all_runs + td3, paths["curves"])
    if dreamer or td3:
        plot_cross_track(paths["cross_track"], SLOW_LIMIT_MPS, *cross_rows(dreamer, td3), PAPER001_TRACKS)
    result = sim_to_real_result()
    if result is not None:
        plot_sim_to_real(result, paths["sim_to_real"])
        if "degradation" in result:
            paths["degradation"].parent.mkdir(parents=True, exist_ok=True)
            plot_degradation(result, paths["degradation"])
    if dreamer:
        from racelab.experiments.imagination import diagnose, plot_imagination

        plot_imagination(diagnose(dreamer[0]["directory"] / "model.pt"), paths["imagination"],
                         f"{dreamer[0]['name']}: imagined against real lidar")
    return {k: v for k, v in paths.items() if v.exists()}


def plot_curves(chosen: list[dict], path: Path) -> None:
    """Each run's training return (20-episode mean) against env steps and against wall-clock minutes."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not chosen:
        return
    fig, (by_step, by_time) = plt.subplots(1, 2, figsize=(12, 4))
    for r in sorted(chosen, key=lambda r: r["name"]):
        style = "-" if r["algorithm"] == "dreamer" else ":"
        steps, returns = smoothed(r)
        seconds, _ = smoothed(r, x="wall_s")
        by_step.plot(steps, returns, style, lw=1.0, label=r["name"])
        by_time.plot(seconds / 60, returns, style, lw=1.0, label=r["name"])
    by_step.set_xlabel("env steps")
    by_time.set_xlabel("wall-clock minutes of training")
    by_step.set_ylabel("episode return (20-episode mean)")
    by_time.legend(fontsize=6)
    fig.suptitle(f"Dreamer (solid) and chapter 06's TD3 (dotted) at {SLOW_LIMIT_MPS:g} m/s")
    save_figure(fig, path)


def plot_sim_to_real(result: dict, path: Path) -> None:
    """Table 7.1's analog as bars: each driver's mean progress (bars) and lap time (labels) on each
    track, nominal sim beside the real-car variant."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["table71"]
    pairs = list(dict.fromkeys((r["driver"], r["track"]) for r in rows))
    cells = {(r["driver"], r["track"], r["setting"]): r for r in rows}
    fig, ax = plt.subplots(figsize=(1.8 + 1.4 * len(pairs), 3.6))
    for k, setting in enumerate(("sim", "real")):
        x = np.arange(len(pairs)) + (k - 0.5) * 0.38
        values = [min(max(cells[p + (setting,)]["mean_progress"], 0.0), 1.0) for p in pairs]  # forwards only
        bars = ax.bar(x, values, 0.38, label="nominal sim" if setting == "sim" else "real-car variant")
        for bar, p in zip(bars, pairs):
            c = cells[p + (setting,)]
            lap = c["mean_lap_time_s"]
            ax.text(bar.get_x() + bar.get_width() / 2, bar.get_height() + 0.02,
                    f"{percent(c['completion_rate'])}\n{'-' if lap is None else f'{lap:.1f} s'}", ha="center", fontsize=7)
    ax.set_xticks(range(len(pairs)), [f"{d}\n{t}" for d, t in pairs])
    ax.set_ylim(0, 1.35)
    ax.set_ylabel("mean progress (share of a lap)")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title("nominal sim against the real-car variant (labels: episodes lapped, mean lap)")
    save_figure(fig, path)

