"""`python -m racelab report chapter06`: TD3 on lidar against Follow the Gap (paper 001), rebuilt
from the recorded runs of `python -m racelab sweep chapter06` (``data/runs/chapter06/``).

Every number comes from a run directory: ``model.json`` (provenance, budget, wall time),
``log.csv`` (one row per training episode), ``eval_on_TRACK.json`` (the final model on each of
the four tracks, 5 episodes from random spawns: the cross-track table) and Follow the Gap's laps
from ``data/results/baseline_paper001.json`` (chapter 03's baseline, the same spawns' kind; its own
top speed is 4 m/s) and ``baseline_paper001_5mps.json`` (the same under chapter 06's speed limit,
Follow the Gap driving up to it: ``python -m racelab baseline --env-kwargs '{"speed_limit_mps": 5.0}'``).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from racelab.envs.rewards import PRESETS as REWARD_PRESETS
from racelab.experiments import stats, stress
from racelab.experiments.drive import controller_policy
from racelab.experiments.plots import plot_trajectories
from racelab.experiments.records import read_json as _read, unrecorded_runs
from racelab.experiments.reporting import budget_lines as _budget, cell, cross_track, cross_track_lines
from racelab.experiments.reporting import cross_track_rows, ftg_cell as _ftg_cell, ftg_rows, plot_cross_track, plot_groups
from racelab.experiments.reporting import lap_text as _lap, percent as _pct, read_runs
from racelab.experiments.reporting import save_figure as _save, smoothed as _smoothed, summary as _summary, within
from racelab.experiments.runner import HEADLINE_SEEDS, Run
from racelab.experiments.training import env_from_metadata, load_agent
from racelab.paths import DATA_DIR

EXPERIMENT = "chapter06"

# ----------------------------------------------------------------------------------------------
# The grid (`python -m racelab sweep chapter06`)
# ----------------------------------------------------------------------------------------------
CHAPTER06_STEPS = 150_000
COLLAPSE_STEPS = 40_000
ABLATION_STEPS = 60_000
GENERATED_STEPS = 300_000
GENERATED_ID = "racelab/F1TenthGenerated-v0"
HELD_OUT_TRACKS = {"track_seeds": [0, 1000]}  # generated tracks the many-track agent never saw
PAPER001_TRACKS = ("columbia", "austria", "treitlstrasse", "ciirc")
F1TENTH_ID = "racelab/F1Tenth-v0"
# Chapter 06's set-up (each choice measured in the chapter): ranges as a share of the 10 m range, the
# nearest of each 10 adjacent beams (108 of 1080), two scans stacked (the motion is visible), 25 Hz
# control, random spawns (every part of the track is seen from the start), paper 001's reward with a
# crash penalty (without it TD3 collapses to [1, 1]), and the car limited to 5 m/s as paper 001
# limited its real one (without the limit no run lapped reliably in 150k steps).
LIDAR_PREPROCESSING = {"lidar_pool": 10, "lidar_normalize": True, "frame_stack": 2, "action_repeat": 4,
                       "spawn": "random"}
SPEED_LIMIT_MPS = 5.0
UNLIMITED_ENV = {**LIDAR_PREPROCESSING, "reward": "progress_crash"}
CHAPTER06_ENV = {**UNLIMITED_ENV, "speed_limit_mps": SPEED_LIMIT_MPS}
# The slower limit: below sqrt(mu g R) = 3.4 m/s, the grip limit of the tightest bends of Austria and
# Treitlstrasse (R = 1.1-1.7 m), so the car never has to brake; at 5 m/s it must, and seeds 0 and 1
# never lapped those two tracks in evaluation. Paper 001's real car ran at 1-3 m/s (its 7.6).
SLOW_LIMIT_MPS = 3.0
SLOW_TAG = f"{SLOW_LIMIT_MPS:g}mps"
SLOW_ENV = {**UNLIMITED_ENV, "speed_limit_mps": SLOW_LIMIT_MPS}
SLOW_STEPS = 100_000  # the pilot at 3 m/s lapped Treitlstrasse in training from about 25k steps
# The TD3 paper's 10,000 warm-up steps (SB3's default is 100).
TD3_CONFIG = {"hidden": (64, 64), "batch_size": 64, "learning_starts": 10_000}
# Paper 001's set-up with SB3's TD3 defaults: the raw 1080 ranges in metres, 100 Hz control, the start
# line, its reward, learning rates 1e-3, 100 warm-up steps and no exploration noise (SB3 adds none).
PAPER001_ENV = {"spawn": "start", "reward": "progress"}
PAPER001_CONFIG = {"hidden": (64, 64), "batch_size": 64, "lr_actor": 1e-3, "lr_critic": 1e-3, "learning_starts": 100,
                   "exploration_noise": 0.0}
# The [1, 1] collapse study on Austria, all with paper 001's car (no speed limit): chapter 06's
# preprocessing with the crash penalty (the fix), without it (also with a penalty that keeps the
# actor's tanh out of saturation), paper 001's set-up, and paper 001's set-up with the crash penalty.
CHAPTER06_VARIANTS = {"fix": (UNLIMITED_ENV, TD3_CONFIG),
                      "nocrash": ({**LIDAR_PREPROCESSING, "reward": "progress"}, TD3_CONFIG),
                      "nocrashtanh": ({**LIDAR_PREPROCESSING, "reward": "progress"},
                                      {**TD3_CONFIG, "preactivation_penalty": 1.0, "preactivation_free": 2.0}),
                      "paper": (PAPER001_ENV, PAPER001_CONFIG),
                      "papercrash": ({**PAPER001_ENV, "reward": "progress_crash"}, PAPER001_CONFIG)}
# The ablations on Columbia: chapter 06's set-up with one choice undone each, the preprocessing's, and
# the reward's standstill penalty, paper 001's answer to agents that stood still rather than crash
# (its 7.7.1); without it, standing out the episode costs about what a crash does.
CHAPTER06_ABLATIONS = {"rawbeams": {"lidar_pool": 1}, "metres": {"lidar_normalize": False},
                       "onescan": {"frame_stack": 1}, "100hz": {"action_repeat": 1},
                       "nostill": {"reward": {term: weight for term, weight in REWARD_PRESETS["progress_crash"].items()
                                              if term != "standstill"}}}


def grid(steps: int = CHAPTER06_STEPS) -> list[Run]:
    """Paper 001's TD3 study on a CPU: TD3 on each of the four tracks x five seeds at 3 m/s
    (`SLOW_ENV`), each evaluated on all four (5 episodes); the same at 5 m/s (`CHAPTER06_ENV`, two seeds:
    a third was dropped for CPU time once seeds 0 and 1 showed the limit's effect) and without the
    speed limit (seed 0); one TD3 on a new generated track every episode, evaluated zero-shot on the
    four paper tracks and on held-out generated tracks; the [1, 1] collapse study on Austria (2 seeds,
    `COLLAPSE_STEPS`); and the preprocessing ablations on Columbia (2 seeds, `ABLATION_STEPS`)."""
    common = dict(env_id=F1TENTH_ID, cross_tracks=PAPER001_TRACKS, eval_episodes=5)
    main = [Run("td3", t, s, steps, env_kwargs=CHAPTER06_ENV, config=TD3_CONFIG, default_steps=CHAPTER06_STEPS,
                **common) for s in (0, 1) for t in PAPER001_TRACKS]
    unlimited = [Run("td3", t, 0, steps, env_kwargs=UNLIMITED_ENV, config=TD3_CONFIG, tag="nolimit",
                     default_steps=CHAPTER06_STEPS, **common) for t in PAPER001_TRACKS]
    collapse = [Run("td3", "austria", s, COLLAPSE_STEPS, env_kwargs=kwargs, config=config, tag=tag,
                    default_steps=COLLAPSE_STEPS, **common)
                for s in (0, 1) for tag, (kwargs, config) in CHAPTER06_VARIANTS.items()]
    ablations = [Run("td3", "columbia", s, ABLATION_STEPS, env_kwargs={**CHAPTER06_ENV, **change}, config=TD3_CONFIG,
                     tag=tag, default_steps=ABLATION_STEPS, **common)
                 for s in (0, 1) for tag, change in CHAPTER06_ABLATIONS.items()]
    many = Run("td3", "generated", 0, GENERATED_STEPS, env_id=GENERATED_ID, env_kwargs=CHAPTER06_ENV, config=TD3_CONFIG,
               default_steps=GENERATED_STEPS, cross_tracks=PAPER001_TRACKS, eval_episodes=5,
               other_settings=(("heldout", HELD_OUT_TRACKS),))
    slow = [Run("td3", t, s, SLOW_STEPS, env_kwargs=SLOW_ENV, config=TD3_CONFIG, tag=SLOW_TAG,
                default_steps=SLOW_STEPS, **common) for s in HEADLINE_SEEDS for t in PAPER001_TRACKS]
    # In the order they were recorded or are to run: seed 0 of every track, the collapse study, seed 1,
    # the many-track agent, the 3 m/s runs seed by seed and the ablations (the unlimited runs were
    # recorded first, before the limit).
    return main[:4] + collapse + main[4:] + [many] + slow + ablations + unlimited


# ----------------------------------------------------------------------------------------------
# The report (`python -m racelab report chapter06`)
# ----------------------------------------------------------------------------------------------
STRESS_FILE = DATA_DIR / "results" / "chapter06_stress.json"
STRESS_COMMAND = ("python -m racelab stress data/runs/chapter06/td3_3mps_*_s[0-4]/model.pt --ftg "
                  "--out data/results/chapter06_stress.json")
RESULTS_DIR = DATA_DIR / "results"  # Follow the Gap's baseline tables (`baseline_file`)
# Each speed limit's grid of runs: the tag its run names carry ("" for chapter 06's own) -> the limit.
GRIDS = {"": SPEED_LIMIT_MPS, SLOW_TAG: SLOW_LIMIT_MPS}


def suffix(tag: str) -> str:
    """What a grid's figure names and files end in: "" for chapter 06's own, "_3mps" for the 3 m/s grid."""
    return f"_{tag}" if tag else ""


def baseline_file(limit_mps: float | None) -> Path:
    """Follow the Gap's baseline table on the four tracks: chapter 03's (None: its own 4 m/s top speed),
    or under a speed limit (`python -m racelab baseline --env-kwargs '{"speed_limit_mps": ...}'`)."""
    return RESULTS_DIR / ("baseline_paper001.json" if limit_mps is None else f"baseline_paper001_{limit_mps:g}mps.json")


def ftg_baselines(*limits: float | None) -> dict[str, dict[str, dict]]:
    """{label: Follow the Gap's rows per track} of the baseline tables at each of ``limits`` (`baseline_file`)."""
    return {("FTG (chapter 03, 4 m/s)" if limit is None else f"FTG at {limit:g} m/s"): ftg_rows(baseline_file(limit))
            for limit in limits}


# The figures of each grid (the 3 m/s one's names and files end in _3mps), then the studies'.
GRID_FIGURES = {"curves": "chapter06_learning_curves", "cross_track": "chapter06_cross_track",
                "trajectories": "chapter06_td3_vs_ftg"}
FIGURES = {**{name + suffix(tag): f"{stem}{suffix(tag)}.png" for tag in GRIDS for name, stem in GRID_FIGURES.items()},
           "collapse": "chapter06_collapse.png", "ablations": "chapter06_ablations.png"}
# What paper 001 reports (Sec. 7 and 8.2), beside our numbers.
PAPER_FINDINGS = (
    "TD3 beat Follow the Gap only on Columbia; FTG failed Austria.",
    "No model-free agent completed a lap on a track it was not trained on.",
    "Agents learned to stand still rather than crash (Sec. 7.7.1).",
    "One TD3 collapsed to the action [1, 1] (full throttle, full left) and its reward fell to zero (Sec. 8.2).",
)
UNLIMITED = "nolimit"
VARIANT_TAGS = (UNLIMITED, SLOW_TAG, *CHAPTER06_VARIANTS, *CHAPTER06_ABLATIONS)
COLLAPSE_SETUPS = {"fix": "chapter 06's preprocessing and crash penalty", "nocrash": "the same, paper 001's reward",
                   "nocrashtanh": "the same, with the pre-activation penalty",
                   "paper": "paper 001's (1080 ranges in m, 100 Hz, start line, its reward, SB3 defaults)",
                   "papercrash": "paper 001's with the crash penalty"}
COLLAPSE_TRACK = "austria"
ABLATION_TRACK = "columbia"
GENERATED = "generated"  # the many-track agent's track (racelab/F1TenthGenerated-v0)


# ----------------------------------------------------------------------------------------------
# Reading the runs
# ----------------------------------------------------------------------------------------------
def runs() -> list[dict]:
    """The recorded runs, each with its variant tag ("" for the main grid) and its cross-track
    evaluations ``cross[track]`` (None where missing)."""
    return read_runs(EXPERIMENT, VARIANT_TAGS, PAPER001_TRACKS)


def grid_of(all_runs: list[dict], tag: str) -> list[dict]:
    """The runs of one speed limit's grid (`GRIDS`), chapter 06's own (tag "") or the 3 m/s one
    (`SLOW_TAG`), without the many-track agent."""
    return [r for r in all_runs if r["tag"] == tag and r["track"] != GENERATED]


def episode_limit(record: dict) -> int:
    """Agent steps in a full-length episode of the run's env: max_time_s over the control step."""
    from racelab.envs.setups import F1TENTH

    config = {**F1TENTH, **record["env_kwargs"]}
    return round(config["max_time_s"] / (config["physics_dt"] * config["action_repeat"]))


def standstill_share(run: dict) -> float:
    """Share of training episodes that ran into the time limit without a lap: the car stood still
    (or crawled) rather than crash, paper 001's Sec. 7.7.1 behaviour."""
    limit = episode_limit(run["record"])
    timed_out = [row for row in run["log"] if int(row["length"]) >= limit and row["lap_completed"] != "1"]
    return len(timed_out) / len(run["log"])


def evaluation_timeouts(run: dict) -> tuple[int, int] | None:
    """(timed out, episodes) of the run's final model evaluated on its own track: the episodes that
    ended by the time limit, neither a lap nor a crash (None: not evaluated there)."""
    evaluation = run["cross"].get(run["track"]) or run["eval"]
    if not evaluation:
        return None
    episodes = evaluation["episodes"]
    return sum(not e["completed"] and not e["crashed"] for e in episodes), len(episodes)


# ----------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------
def report() -> str:
    all_runs = runs()
    unlimited = [r for r in all_runs if r["tag"] == UNLIMITED]
    lines = [f"# Chapter 06: TD3 on lidar against Follow the Gap ({len(all_runs)} recorded runs)", "",
             f"Chapter 06's set-up limits the car to {SPEED_LIMIT_MPS:g} m/s (`speed_limit_mps`); the runs "
             f"tagged {SLOW_TAG} are limited to {SLOW_LIMIT_MPS:g} m/s, those tagged {UNLIMITED} drive paper 001's "
             "unlimited car.", ""]
    missing = unrecorded_runs(EXPERIMENT, all_runs, grid())
    if missing:
        lines += [f"Not recorded yet: {', '.join(m['name'] + ' (' + m['state'] + ')' for m in missing)}.", ""]
    lines += _budget(all_runs)
    for tag, limit in GRIDS.items():
        limit_runs, baselines = grid_of(all_runs, tag), ftg_baselines(None, limit)
        if limit_runs or not tag:
            lines += (_own_track(limit_runs, f"On the training track at {limit:g} m/s", baselines)
                      + _cross_table(limit_runs, f"Cross-track at {limit:g} m/s", baselines))
    lines += stress.report_lines(_read(STRESS_FILE), STRESS_COMMAND)
    lines += (_many_tracks(all_runs)
              + (_own_track(unlimited, "Without the speed limit (paper 001's car)", ftg_baselines(None))
                 if unlimited else [])
              + _standstill(all_runs) + _collapse(all_runs) + _ablations(all_runs))
    lines += ["## Paper 001's findings", ""] + [f"- {finding}" for finding in PAPER_FINDINGS]
    return "\n".join(lines)


def _own_track(main: list[dict], title: str, baselines: dict[str, dict]) -> list[str]:
    """Each track's runs on it against each Follow the Gap of ``baselines`` (`ftg_baselines`)."""
    lines = [f"## {title} (5 episodes per seed from random spawns)", "",
             "Final model; best model: the checkpoint of the fastest training lap (runs with one). "
             "Faster: the final model against the fastest Follow the Gap that laps there, by completion and "
             "then by the 95 % interval of the seeds' mean laps (`racelab.experiments.stats`): TD3 only where it "
             "completes as many episodes and its interval lies below.", "",
             "| track | seeds lapping | completion | progress | TD3 lap (s) | best model: completion / progress / lap | "
             + " | ".join(f"{label}: completion / lap" for label in baselines) + " | faster |",
             "| --- |" + " --- |" * (6 + len(baselines))]
    for track in PAPER001_TRACKS:
        evaluations = [r["cross"][track] for r in main if r["track"] == track and r["cross"][track]]
        if not evaluations:
            continue
        c = cell(evaluations)
        best = [r["eval_best"] for r in main if r["track"] == track and r["eval_best"]]
        ftg = [rows.get(track) for rows in baselines.values()]
        faster = _faster(evaluations, ftg)
        lines.append(f"| {track} | {c['seeds_lapping']}/{c['seeds']} | {_pct(c['completion'])} | {_pct(c['progress'])} | "
                     f"{_lap(c)} | {_summary(cell(best)) + f' (seeds: {len(best)})' if best else '-'} | "
                     + " | ".join(_ftg_cell(f) for f in ftg) + f" | {faster} |")
    return lines + [""]


def _faster(evaluations: list[dict], ftg: list[dict | None]) -> str:
    """TD3 against the fastest Follow the Gap that laps the track. TD3 is faster only where it completes at
    least the share of episodes that Follow the Gap does and the 95 % interval of its seeds' mean laps
    (`racelab.experiments.stats`) lies below Follow the Gap's lap; Follow the Gap where the interval lies
    above; neither where it holds Follow the Gap's lap, or where only one seed laps (no interval). On fewer
    than `stats.MIN_SEEDS_HEADLINE` lapping seeds the verdict is worded as an observation."""
    ftg = [f for f in ftg if f and f["mean_lap_time_s"] is not None]
    c = cell(evaluations)
    if c["lap_time_s"] is None or not ftg:
        return "-"
    rival = min(ftg, key=lambda f: f["mean_lap_time_s"])
    lap = rival["mean_lap_time_s"]
    if c["completion"] < rival["completion_rate"]:
        return f"not TD3: it completes {_pct(c['completion'])} of its episodes, Follow the Gap {_pct(rival['completion_rate'])}"
    seeds = [float(np.mean([e["lap_time_s"] for e in ev["episodes"] if e["completed"]]))
             for ev in evaluations if any(e["completed"] for e in ev["episodes"])]
    found = stats.estimate(seeds, "mean")
    if found.runs < 2:
        return f"neither: one seed laps ({found.value:.2f} s against {lap:.2f} s), no interval"
    interval = f"[{found.low:.2f}, {found.high:.2f}] s over {found.runs} seeds"
    few = (f"; an observation: a claim needs {stats.MIN_SEEDS_HEADLINE} seeds"
           if found.runs < stats.MIN_SEEDS_HEADLINE else "")
    if found.high < lap:
        return f"TD3 ({interval}, below {lap:.2f} s{few})"
    if found.low > lap:
        return f"FTG ({lap:.2f} s, below TD3's {interval}{few})"
    return f"neither ({lap:.2f} s within TD3's {interval})"


def _cross_table(main: list[dict], title: str, baselines: dict[str, dict]) -> list[str]:
    lines = cross_track_lines(title, *cross_track_rows({"TD3": main}, PAPER001_TRACKS, baselines), PAPER001_TRACKS)
    table = cross_track(main, PAPER001_TRACKS)
    unseen = [c for (a, b), c in table.items() if a != b]
    if unseen:
        lapped = sum(c["completion"] > 0 for c in unseen)
        lines += ["", f"Unseen tracks: {lapped} of {len(unseen)} (training, evaluation) pairs had a lap."]
    wrong = [f"{a} on {b} ({c['wrong_way']} of {c['episodes']})" for (a, b), c in table.items() if c["wrong_way"]]
    if wrong:
        lines += ["", "Progress counts forwards only. Episodes that ended behind their start (negative progress: the "
                  "car backed up or turned round and drove the wrong way): " + ", ".join(wrong) + "."]
    return lines + [""]


def _many_tracks(all_runs: list[dict]) -> list[str]:
    many = [r for r in all_runs if r["track"] == GENERATED]
    if not many:
        return []
    lines = ["## One TD3 on many generated tracks, zero-shot", "",
             "| run | " + " | ".join(PAPER001_TRACKS) + " | held-out generated tracks |",
             "| --- |" + " --- |" * (len(PAPER001_TRACKS) + 1)]
    for r in many:
        held_out = _read(r["directory"] / "eval_heldout.json")
        cells = [r["cross"][t] for t in PAPER001_TRACKS] + [held_out]
        lines.append(f"| {r['name']} | " + " | ".join(
            "-" if c is None else _summary(cell([c])) for c in cells) + " |")
    return lines + ["", "Each cell: completion / progress / lap time (s), 5 episodes from random spawns.", ""]


def _reach(c: dict) -> str:
    return f"{_pct(c['completion'])} / {_pct(c['progress'])}"


def _standstill(chosen: list[dict]) -> list[str]:
    if not chosen:
        return []
    lines = ["## Standing still", "", "Share of training episodes that reached the time limit without a lap, by set-up, "
             "and in brackets the final model's evaluation episodes on its own track that did (neither a lap nor "
             "a crash):", ""]
    for tag in sorted({r["tag"] for r in chosen}, key=lambda t: (t != "", t)):
        shares = ", ".join(f"{r['name']} {_pct(standstill_share(r))}{_timeouts(r)}" for r in chosen if r["tag"] == tag)
        lines.append(f"- {tag or 'chapter 06'}: {shares}")
    return lines + [""]


def _timeouts(run: dict) -> str:
    counted = evaluation_timeouts(run)
    return "" if counted is None else f" ({counted[0]} of {counted[1]})"


def _collapse(all_runs: list[dict]) -> list[str]:
    variants = [r for r in all_runs if r["tag"] in CHAPTER06_VARIANTS]
    if not variants:
        return []
    lines = [f"## The [1, 1] collapse ({COLLAPSE_TRACK}, paper 001's car)", "",
             "Saturated actions: share of evaluation steps with both actions at a bound.", "",
             "| run | set-up | saturated actions | completion | mean return, last 20 episodes |", "| --- | --- | --- | --- | --- |"]
    for r in sorted(variants, key=lambda r: (list(CHAPTER06_VARIANTS).index(r["tag"]), r["name"])):
        evaluation = r["cross"][COLLAPSE_TRACK] or r["eval"]
        saturation = evaluation.get("action_saturation")
        last = np.mean([float(row["return"]) for row in r["log"][-20:]])
        lines.append(f"| {r['name']} | {COLLAPSE_SETUPS[r['tag']]} | {'-' if saturation is None else _pct(saturation)} | "
                     f"{_pct(cell([evaluation])['completion'])} | {last:.1f} |")
    return lines + [""]


def _ablations(all_runs: list[dict]) -> list[str]:
    """Chapter 06's set-up against each one-choice ablation, over the first `ABLATION_STEPS` steps."""
    groups = {"chapter 06": [r for r in all_runs if r["tag"] == "" and r["track"] == ABLATION_TRACK]}
    groups |= {tag: [r for r in all_runs if r["tag"] == tag] for tag in CHAPTER06_ABLATIONS}
    if not any(groups[tag] for tag in CHAPTER06_ABLATIONS):
        return []
    last = 10_000
    lines = [f"## Ablations ({ABLATION_TRACK}, the first {ABLATION_STEPS} env steps)", "",
             f"Training laps and the mean return of the episodes ending in the last {last} steps, per seed; "
             "the ablations' final models evaluated on their track (5 episodes); and how many of each seed's "
             "training episodes, from the first, repeat chapter 06's same seed exactly (a change that never "
             "takes effect, such as a reward term that never pays, leaves the run the same bit for bit).", "",
             "| set-up | changed | seeds | training laps | return, last 10k steps | env steps/s | completion / progress "
             "| episodes as chapter 06's |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    baseline = {r["record"]["seed"]: r for r in groups["chapter 06"]}
    for tag, chosen in groups.items():
        if not chosen:
            continue
        laps = [sum(row["lap_completed"] == "1" for row in within(r, ABLATION_STEPS)) for r in chosen]
        horizons = [min(ABLATION_STEPS, r["record"]["steps"]) for r in chosen]
        returns = [np.mean([float(row["return"]) for row in within(r, h) if int(row["env_step"]) > h - last] or [np.nan])
                   for r, h in zip(chosen, horizons)]
        speed = np.mean([r["record"]["env_steps_per_s"] for r in chosen])
        evaluations = [r["cross"][ABLATION_TRACK] for r in chosen if tag != "chapter 06" and r["cross"][ABLATION_TRACK]]
        shared = "-" if tag == "chapter 06" else ", ".join(
            _shared_episodes(r, baseline.get(r["record"]["seed"])) for r in chosen)
        lines.append(f"| {tag} | {json.dumps(CHAPTER06_ABLATIONS.get(tag, {}))} | {len(chosen)} | "
                     f"{', '.join(map(str, laps))} | {', '.join(f'{x:.1f}' for x in returns)} | {speed:.0f} | "
                     f"{_reach(cell(evaluations)) if evaluations else '-'} | {shared} |")
    return lines + [""]


def _shared_episodes(run: dict, baseline: dict | None) -> str:
    """"k of n": the first k of ``run``'s n training episodes within `ABLATION_STEPS` have the length
    and return of ``baseline``'s (chapter 06's run of the same seed; "-" without one)."""
    if baseline is None:
        return "-"
    mine, theirs = within(run, ABLATION_STEPS), within(baseline, ABLATION_STEPS)
    key = ("length", "return")
    same = next((i for i, (a, b) in enumerate(zip(mine, theirs)) if [a[k] for k in key] != [b[k] for k in key]),
                min(len(mine), len(theirs)))
    return f"{same} of {len(mine)}"


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------
def figures(out: str | Path) -> dict[str, Path]:
    """Draw the chapter's figures into ``out``; returns {name: path}. The learning curves, the
    cross-track heat map and the TD3-against-FTG laps are drawn for each speed limit's grid
    (`GRIDS`), beside Follow the Gap under the same limit."""
    out = Path(out)
    all_runs = runs()
    paths = {name: out / file for name, file in FIGURES.items()}
    for tag, limit in GRIDS.items():
        limit_runs, end = grid_of(all_runs, tag), suffix(tag)
        if limit_runs:
            _plot_curves(limit_runs, paths["curves" + end], f"TD3 on its training track ({limit:g} m/s)")
            plot_cross_track(paths["cross_track" + end], limit, *cross_track_rows(
                {"TD3": limit_runs}, PAPER001_TRACKS, ftg_baselines(limit)), PAPER001_TRACKS)
            _plot_td3_vs_ftg(limit_runs, paths["trajectories" + end])
    _plot_collapse([r for r in all_runs if r["tag"] in CHAPTER06_VARIANTS], paths["collapse"])
    _plot_ablations([r for r in all_runs if r["tag"] in CHAPTER06_ABLATIONS
                     or (r["tag"] == "" and r["track"] == ABLATION_TRACK)], paths["ablations"])
    return {k: v for k, v in paths.items() if v.exists()}


def _plot_curves(main: list[dict], path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), squeeze=False)
    for ax, track in zip(axes.flat, PAPER001_TRACKS):
        runs_on = sorted((r for r in main if r["track"] == track), key=lambda r: r["name"])
        for r in runs_on:
            ax.plot(*_smoothed(r), lw=1.0, label=f"seed {r['record']['seed']}")
        ax.set_title(track)
        ax.set_xlabel("env steps")
        ax.set_ylabel("episode return (20-episode mean)")
        if runs_on:
            ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def _plot_collapse(chosen: list[dict], path: Path) -> None:
    _plot_runs(chosen, path, f"{COLLAPSE_TRACK}, paper 001's car: the collapse study (episode return, 20-episode mean)")


def _plot_ablations(chosen: list[dict], path: Path) -> None:
    if any(r["tag"] for r in chosen):
        _plot_runs(chosen, path, f"{ABLATION_TRACK}: chapter 06's set-up and its ablations (episode return, "
                                 "20-episode mean)", ABLATION_STEPS)


def _plot_runs(chosen: list[dict], path: Path, title: str, steps: int | None = None) -> None:
    """Each run's smoothed learning curve (up to ``steps``), one colour per set-up."""
    import matplotlib.pyplot as plt

    if not chosen:
        return
    fig, ax = plt.subplots(figsize=(8, 4))
    plot_groups(ax, chosen, "tag", "chapter 06", steps=steps)
    ax.set_title(title)
    ax.legend(fontsize=7)
    _save(fig, path)


def _plot_td3_vs_ftg(main: list[dict], path: Path) -> None:
    """On each track whose TD3 laps: the lap of its fastest seed beside a Follow the Gap lap from the
    same spawn, coloured by speed."""
    import gymnasium as gym

    from racelab.rollout import rollout

    panels = []
    for track in PAPER001_TRACKS:
        lapping = [(r, k, e) for r in main if r["track"] == track and r["cross"][track]
                   for k, e in enumerate(r["cross"][track]["episodes"]) if e["completed"]]
        if not lapping:
            continue
        run, k, _ = min(lapping, key=lambda item: item[2]["lap_time_s"])
        evaluation = run["cross"][track]
        agent = load_agent(run["directory"] / "model.pt")
        env_id, kwargs = env_from_metadata(run["directory"] / "model.json", run["record"])
        episode = rollout(gym.make(env_id, **kwargs), lambda o, i: agent.act(o, deterministic=True),
                          seed=evaluation["seed"] + k)
        limit = kwargs.get("speed_limit_mps")
        ftg_env = gym.make("racelab/F1Tenth-v0", track=track, spawn="random", speed_limit_mps=limit)
        policy, _ = controller_policy("ftg", ftg_env)
        ftg = rollout(ftg_env, policy, seed=evaluation["seed"] + k)
        panels += [(f"TD3 {run['name']}: " + (f"{episode.lap_time:.2f} s" if episode.completed else "no lap"),
                    [episode], ftg_env.unwrapped.track),
                   (f"Follow the Gap{'' if limit is None else f' at {limit:g} m/s'}: "
                    + (f"{ftg.lap_time:.2f} s" if ftg.completed else "no lap"), [ftg], ftg_env.unwrapped.track)]
    if panels:
        plot_trajectories(None, panels, str(path), columns=2)
