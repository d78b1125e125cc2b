"""`python -m racelab report chapter05`: PPO with a curriculum on camera and lidar (paper 002),
rebuilt from the recorded runs of `python -m racelab sweep chapter05` (``data/runs/chapter05/``),
and the measurement of how paper 002's reward is hacked (`reward_hack`).

Every number comes from a run directory: ``model.json`` (provenance, budget, wall time),
``curriculum.json`` (the stage switches: env step, stage, why it ended), ``log.csv`` (one row per
training episode) and ``eval_MODE_on_TRACK.json`` (the final model on each cell of paper 002's
3x3 grid, 5 episodes from random starts), or from ``data/results/chapter05_reward_hack.json``
(`reward_hack`, made by ``python -m racelab report chapter05 --reward-hack``).

Each cell of the table is the mean ± standard deviation over the seeds recorded of each seed's
completion rate, mean progress and mean lap time (the lap time over the seeds that lapped there).

The reward hack. Paper 002's §4.3 pays every step ``0.33 exp(-0.8 (d / (w/2))^2) + 0.33 progress/100``,
``progress`` the share of the lap covered so far (`racelab.envs.rewards.progress_percent`: a
cumulative value, not the step's increment), and once per lap a completion bonus of
``10 clip(250 / S, 0.5, 1.5)`` and +20. The per-step terms grow with the number of steps a lap takes,
and the bonus can fall by at most 10: a slower lap pays more. `reward_hack` measures it with pure
pursuit on the centreline at constant speeds (return per lap against lap time) and with the
policy that holds one of Table 1's actions, (0.6 m/s, full left): a circle that covers no
distance and is paid until the time limit.
"""
from __future__ import annotations

import re
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from racelab.atomic import write_json
from racelab.experiments import stats
from racelab.experiments.curriculum import CURRICULA, CURRICULUM_FILE
from racelab.experiments.drive import controller_policy
from racelab.experiments.plots import plot_trajectories
from racelab.experiments.provenance import provenance
from racelab.experiments.records import read_json, recorded_runs, unrecorded_runs
from racelab.experiments.reporting import budget_lines, cell, heat_map, percent, save_figure, smoothed
from racelab.experiments.runner import ABLATION_SEEDS, HEADLINE_SEEDS, Run
from racelab.experiments.training import env_from_metadata, load_agent
from racelab.paths import DATA_DIR

EXPERIMENT = "chapter05"

# ----------------------------------------------------------------------------------------------
# The grid (`python -m racelab sweep chapter05`)
# ----------------------------------------------------------------------------------------------
CHAPTER05_STEPS = 20_000  # paper 002's budget (Table 3)
# DeepRacer-v1: v0 with AWS DeepRacer's "reversed" episode end (`racelab.envs.setups.DEEPRACER_V1_TERMINATE_ON`).
DEEPRACER_ID = "racelab/DeepRacer-v1"
DEEPRACER_V0_ID = "racelab/DeepRacer-v0"
PAPER002_TRACKS = ("reinvent2019_wide", "reinvent2019_track", "new_york")
PAPER002_MODES = ("time_trial", "obstacles", "head_to_bot")
CHAPTER05_CURRICULA = ("paper", "none", "hazards")
CHAPTER05_EVAL_EPISODES = 10  # per cell: 90 % is 9 of 10 (a lapping episode costs about 3 s of one core)
# Paper 002's 3x3 evaluation (Fig. 4): every track in every mode, forwards, from a random start (from
# the start line a deterministic policy drives one and the same time-trial lap every episode); the
# obstacles at new places in every evaluation episode (its seed places them and the start).
PAPER002_GRID = tuple((t, m, {"mode": m, "spawn": "random"}) for m in PAPER002_MODES for t in PAPER002_TRACKS)
# PPO's one change from paper 002's set-up (issue 31's ablation, `_ablations`): rewards scaled by 0.02 for
# learning, so that a discounted return (about 0.5 a step over the 1 / (1 - gamma) = 100 steps gamma looks
# ahead) is about 1. Unscaled, the value loss's gradient on Table 2's shared encoder is 13 to 5,000 times
# the policy loss's (an untrained agent, and the unscaled runs' final models:
# data/results/chapter05_loss_gradients.json), so the encoder learns the critic's features.
CHAPTER05_REWARD_SCALE = 0.02
CHAPTER05_CONFIG = {"reward_scale": CHAPTER05_REWARD_SCALE}
# The ablations of the chapter's set-up (the paper curriculum on DeepRacer-v1 with CHAPTER05_CONFIG), one
# change each: tag -> (env id, agent config, what changes).
CHAPTER05_VARIANTS = {
    "paper_unscaled": (DEEPRACER_ID, {}, "paper 002's rewards unscaled (reward_scale 1)"),
    "paper_v0": (DEEPRACER_V0_ID, CHAPTER05_CONFIG, "DeepRacer-v0: no reversed episode end"),
}


def grid(steps: int = CHAPTER05_STEPS) -> list[Run]:
    """Paper 002's PPO study on a CPU at its 20k steps, on DeepRacer-v1 with `CHAPTER05_CONFIG`: its
    curriculum and the curriculum with obstacles and bots (its future work;
    `racelab.experiments.curriculum`) x five seeds, each final model evaluated on the 3x3 grid of tracks
    and modes (`CHAPTER05_EVAL_EPISODES` each); then the ablations (`CHAPTER05_VARIANTS`) on three seeds,
    the no-curriculum baseline and the ablations' last two seeds."""
    def run(curriculum, seed, tag=None, env_id=DEEPRACER_ID, config=CHAPTER05_CONFIG):
        return Run("ppo", "new_york", seed, steps, default_steps=CHAPTER05_STEPS, env_id=env_id, config=config,
                   tag=tag or curriculum, curriculum=curriculum, eval_episodes=CHAPTER05_EVAL_EPISODES,
                   cross_settings=PAPER002_GRID)
    def variants(seeds):
        return [run("paper", s, tag, env_id, config) for tag, (env_id, config, _) in CHAPTER05_VARIANTS.items()
                for s in seeds]
    later = [s for s in HEADLINE_SEEDS if s not in ABLATION_SEEDS]
    return ([run("paper", s) for s in HEADLINE_SEEDS] + [run("hazards", s) for s in HEADLINE_SEEDS]
            + variants(ABLATION_SEEDS) + [run("none", s) for s in HEADLINE_SEEDS] + variants(later))


# ----------------------------------------------------------------------------------------------
# The report (`python -m racelab report chapter05`)
# ----------------------------------------------------------------------------------------------
REWARD_HACK = DATA_DIR / "results" / "chapter05_reward_hack.json"
LOSS_GRADIENTS = DATA_DIR / "results" / "chapter05_loss_gradients.json"
FIGURES = {"grid": "chapter05_grid.png", "fig4": "chapter05_fig4.png", "curves": "chapter05_learning_curves.png",
           "trajectories": "chapter05_trajectories.png", "reward_hack": "chapter05_reward_hack.png"}
TRACK_LENGTHS_M = {"reinvent2019_wide": 16.64, "reinvent2019_track": 23.12, "new_york": 21.88}  # paper 002 Table 1
ACTION_SPEED_MPS = 0.6  # every action of paper 002's Table 1
# Paper 002 §5 and Fig. 4, per (mode, track): completion, progress, lap time (s), as the text gives them.
PAPER002_FIG4 = {
    ("time_trial", "reinvent2019_wide"): ("100 %", "100 %", "92"),
    ("time_trial", "reinvent2019_track"): ("100 %", "100 %", "302"),
    ("time_trial", "new_york"): ("100 %", "100 %", "431"),
    ("obstacles", "reinvent2019_wide"): ("15 %", "< 30 %", "-"),
    ("obstacles", "reinvent2019_track"): ("22 %", "< 30 %", "-"),
    ("obstacles", "new_york"): ("22 %", "< 30 %", "-"),
    ("head_to_bot", "reinvent2019_wide"): ("~50 %", "-", "-"),
    ("head_to_bot", "reinvent2019_track"): ("~60 %", "-", "-"),
    ("head_to_bot", "new_york"): ("~30 %", "40-50 %", "-"),
}
PAPER002_LAPS_S = {t: float(PAPER002_FIG4[("time_trial", t)][2]) for t in PAPER002_TRACKS}
# The issue's bar for paper 002's time trial at its 20k steps: at least 90 % of laps on all three tracks,
# for at least 4 of 5 seeds.
TIME_TRIAL_BAR = 0.9
TIME_TRIAL_SEEDS = (4, 5)
# Paper 002's 20,000 steps took "approximately two hours" (§4.1): 0.36 s of wall clock a step.
PAPER002_S_PER_STEP = 2 * 3600 / 20_000
# The reward hack's drives: constant speeds up to the car's 1 m/s, and Table 1's (0.6 m/s, full left).
HACK_SPEEDS_MPS = (0.15, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0)
CIRCLE_ACTION = 1  # index of (0.6, +1) in racelab.envs.wrappers.DEEPRACER_ACTIONS
# The reward reads no sensor: the drives leave out the camera, which is most of an env step's cost.
HACK_ENV = {"sensors": ("velocity",)}


# ----------------------------------------------------------------------------------------------
# Reading the runs
# ----------------------------------------------------------------------------------------------
def runs() -> list[dict]:
    """The recorded runs, each with its curriculum, stage switches (curriculum.json) and its 3x3
    grid of evaluations ``grid[(mode, track)]`` (None where missing)."""
    found = []
    for run in recorded_runs(EXPERIMENT):
        directory = run["directory"]
        run["curriculum"] = run["record"].get("curriculum")
        run["group"] = group_name(run_tag(run["name"]), run["record"]["steps"])
        run["stages"] = (read_json(directory / CURRICULUM_FILE) or {"stages": []})["stages"]
        run["grid"] = {(m, t): read_json(directory / f"eval_{m}_on_{t}.json") for m in PAPER002_MODES
                       for t in PAPER002_TRACKS}
        found.append(run)
    return found


def run_tag(name: str) -> str:
    """The sweep's tag in a run directory's name ``ppo_TAG_sSEED[_Nsteps]``: the curriculum, or the
    curriculum and a change to the set-up (`CHAPTER05_VARIANTS`)."""
    return re.sub(r"_s\d+(_\d+steps)?$", "", name.removeprefix("ppo_"))


def group_name(tag: str, steps: int) -> str:
    """The name the runs of one tag at one budget share: the tag at paper 002's 20k steps, else with
    the budget, e.g. "paper, 40k steps"."""
    return tag + ("" if steps == CHAPTER05_STEPS else f", {steps // 1000}k steps")


def groups(all_runs: list[dict]) -> list[str]:
    """The groups recorded (a tag at a budget), by budget, then in the sweep's order of tags."""
    order = list(dict.fromkeys(r.tag for r in grid()))
    keys = {(r["record"]["steps"], order.index(t) if t in order else len(order), t)
            for r in all_runs for t in [run_tag(r["name"])]}
    return [group_name(t, steps) for steps, _, t in sorted(keys)]


def members(all_runs: list[dict], group: str) -> list[dict]:
    """The runs of one group, by seed."""
    return sorted((r for r in all_runs if r["group"] == group), key=lambda r: r["record"]["seed"])


def seed_cells(members: list[dict], mode: str, track: str) -> list[dict]:
    """One `cell` per seed of ``members`` that has an evaluation of (mode, track)."""
    return [cell([r["grid"][(mode, track)]]) for r in members if r["grid"][(mode, track)]]


def over_seeds(cells: list[dict]) -> dict:
    """Mean and standard deviation over seeds of each seed's completion, progress and lap time."""
    laps = [c["lap_time_s"] for c in cells if c["lap_time_s"] is not None]
    summary = {"seeds": len(cells), "seeds_lapping": len(laps)}
    for key, values in (("completion", [c["completion"] for c in cells]), ("progress", [c["progress"] for c in cells]),
                        ("lap_time_s", laps)):
        summary[key] = float(np.mean(values)) if values else None
        summary[key + "_sd"] = float(np.std(values)) if len(values) > 1 else None
    return summary


def grid_table(members: list[dict]) -> dict[tuple[str, str], dict]:
    """(mode, track) -> `over_seeds` of the runs ``members`` (one curriculum's seeds)."""
    table = {}
    for mode in PAPER002_MODES:
        for track in PAPER002_TRACKS:
            cells = seed_cells(members, mode, track)
            if cells:
                table[(mode, track)] = over_seeds(cells)
    return table


# ----------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------
def _mean_sd(stats: dict, key: str, share: bool) -> str:
    mean, sd = stats[key], stats[key + "_sd"]
    if mean is None:
        return "-"
    text = percent(mean) if share else f"{mean:.2f}"
    if sd is None:
        return text
    return text + " ± " + (percent(sd) if share else f"{sd:.2f}")


def report() -> str:
    all_runs = runs()
    lines = [f"# Chapter 05: PPO with a curriculum on camera and lidar ({len(all_runs)} recorded runs)", "",
             f"Paper 002's set-up (`{DEEPRACER_ID}`, its three discrete actions at 0.6 m/s, PPO with its Table 3) "
             f"with the rewards scaled by {CHAPTER05_REWARD_SCALE:g} for learning; `paper_unscaled` without the scale, "
             f"`paper_v0` on `{DEEPRACER_V0_ID}` (no reversed episode end); "
             f"each run's final model evaluated on every track in every mode, {CHAPTER05_EVAL_EPISODES} episodes per cell "
             "from random starts "
             "(forwards; the obstacles placed anew in every episode). A cell: mean ± std over the seeds recorded of "
             "each seed's completion rate, mean progress (share of a lap) and mean lap time (s; over the seeds that "
             "lapped).", ""]
    missing = unrecorded_runs(EXPERIMENT, all_runs, grid())
    if missing:
        lines += [f"Not recorded yet: {', '.join(m['name'] + ' (' + m['state'] + ')' for m in missing)}.", ""]
    lines += budget_lines(all_runs, {"curriculum": lambda r: r["curriculum"], "seed": lambda r: r["record"]["seed"]})
    lines += _switches(all_runs)
    for name in groups(all_runs):
        lines += _grid(name, members(all_runs, name))
    lines += _time_trial_bar(all_runs) + loss_gradient_lines(read_json(LOSS_GRADIENTS)) + _ablations(all_runs)
    lines += _against_paper_hazards(all_runs)
    lines += _differences(all_runs) + _hazards(all_runs) + reward_hack_table(read_json(REWARD_HACK), all_runs)
    return "\n".join(lines)


def completion_scores(chosen: list[dict], mode: str = "time_trial") -> np.ndarray:
    """Runs x tracks: each run's completion rate in ``mode`` on each of paper 002's tracks (NaN where
    not evaluated)."""
    return np.array([[cell([r["grid"][(mode, t)]])["completion"] if r["grid"][(mode, t)] else np.nan
                      for t in PAPER002_TRACKS] for r in chosen], dtype=float).reshape(len(chosen), len(PAPER002_TRACKS))


def _interval(values, digits: int = 0) -> str:
    """The mean of ``values`` (shares) in percent with its 95 % interval over seeds (`stats.estimate`)."""
    e = stats.estimate([100 * v for v in values], "mean")
    return e.text(digits).replace("mean ", "") if e.runs > 1 else f"{e.value:.{digits}f} (1 seed)"


def _time_trial_bar(all_runs: list[dict]) -> list[str]:
    """Per group at paper 002's 20k steps: each seed's time-trial completion on the three tracks, and how
    many seeds reach `TIME_TRIAL_BAR` on all three (the bar: `TIME_TRIAL_SEEDS`)."""
    need, of = TIME_TRIAL_SEEDS
    lines = [f"## Paper 002's time trial at {CHAPTER05_STEPS:,} steps: seeds that lap every track", "",
             f"The bar: at least {percent(TIME_TRIAL_BAR)} of the time-trial episodes lapped on all three tracks, for "
             f"at least {need} of {of} seeds. A lap is one track length of forward progress, so a car that turns "
             "round never laps. Per track, the mean over seeds with its 95 % interval "
             f"({stats.TEST_NAME}).", ""]
    for name in groups(all_runs):
        chosen = [r for r in members(all_runs, name) if r["record"]["steps"] == CHAPTER05_STEPS]
        scores = completion_scores(chosen)
        if not chosen or np.isnan(scores).all():
            continue
        passing = [r["record"]["seed"] for r, row in zip(chosen, scores) if np.all(row >= TIME_TRIAL_BAR)]
        lines += [f"### `{name}`", "", "| seed | " + " | ".join(PAPER002_TRACKS) + " | all three at least "
                  f"{percent(TIME_TRIAL_BAR)} |", "| --- |" + " --- |" * (len(PAPER002_TRACKS) + 1)]
        for r, row in zip(chosen, scores):
            lines.append(f"| {r['record']['seed']} | " + " | ".join(percent(v) for v in row)
                         + f" | {'yes' if np.all(row >= TIME_TRIAL_BAR) else 'no'} |")
        lines.append("| mean [95 % interval] | " + " | ".join(
            _interval(scores[:, j][~np.isnan(scores[:, j])]) for j in range(len(PAPER002_TRACKS))) + " | |")
        met = len(passing) >= need and len(chosen) >= of
        lines += ["", f"{len(passing)} of {len(chosen)} seeds ({', '.join(map(str, passing)) or 'none'}) complete at "
                  f"least {percent(TIME_TRIAL_BAR)} on all three tracks: the bar is "
                  + ("met." if met else "not met." if len(chosen) >= of else
                     f"not judged yet ({len(chosen)} of {of} seeds recorded)."), ""]
    return lines


def _ablations(all_runs: list[dict]) -> list[str]:
    """Each change of `CHAPTER05_VARIANTS` against the chapter's set-up (the paper curriculum, tag
    ``paper``): time-trial completion over the three tracks as tasks (`stats.compare`), the evaluation
    episodes driven the wrong way and the training episodes that ran past 1,500 steps (a lap takes
    about 500-650)."""
    base = members(all_runs, "paper")
    lines = []
    for tag, (_, _, what) in CHAPTER05_VARIANTS.items():
        other = members(all_runs, tag)
        x, y = completion_scores(base), completion_scores(other)
        if len(base) < 2 or len(other) < 2 or np.isnan(x).any() or np.isnan(y).any():
            continue
        comparison = stats.compare("paper", 100 * x, tag, 100 * y, aggregate="mean", min_seeds=stats.MIN_SEEDS_ABLATION)
        lines += [f"## Why seeds split: `{tag}`, {what}", "",
                  "| group | seeds | time-trial completion per track (mean [95 % interval]) | evaluation episodes "
                  "driven the wrong way | training episodes past 1,500 steps |", "| --- | --- | --- | --- | --- |"]
        for name, chosen, scores in (("paper", base, x), (tag, other, y)):
            episodes = [e for r in chosen for m in PAPER002_MODES for t in PAPER002_TRACKS if r["grid"][(m, t)]
                        for e in r["grid"][(m, t)]["episodes"]]
            wrong = sum(e["progress"] < 0 for e in episodes)
            long_episodes = sum(int(row["length"]) > 1500 for r in chosen for row in r["log"])
            per_track = ", ".join(f"{t} {_interval(scores[:, j])}" for j, t in enumerate(PAPER002_TRACKS))
            lines.append(f"| `{name}` | {len(chosen)} | {per_track} | {wrong} of {len(episodes)} | {long_episodes} |")
        lines += ["", f"Completion over the three tracks: {comparison.text()}.", ""]
    return lines


def loss_gradient_lines(result: dict | None) -> list[str]:
    """The report's section on the pull of the value loss on the shared encoder (`write_loss_gradients`'s
    ``result``; None: not measured yet)."""
    lines = ["## Why seeds split: the value loss on the shared encoder", ""]
    if result is None:
        return lines + [f"Not measured yet: `python -c 'from racelab.experiments.chapters import chapter05; "
                        f"chapter05.write_loss_gradients()'` writes {LOSS_GRADIENTS.name}.", ""]
    lines += [f"`{result['command']}` (commit {result['commit'][:8]}): each final model drives one rollout of "
              "reinvent2019_wide from random starts; on its first minibatch, the gradient norm on the shared "
              "encoder of each term of PPO's loss, with the rewards scaled as the model was trained.", "",
              "| run | reward scale | clipped surrogate | vf_coef x value loss | entropy term | value / policy |",
              "| --- | --- | --- | --- | --- | --- |"]
    for row in result["rows"]:
        g = row["gradient_norms"]
        lines.append(f"| {row['run']} | {row['reward_scale']:g} | {g['policy']:.3g} | {g['value']:.3g} | "
                     f"{g['entropy']:.2g} | {row['value_over_policy']:.3g} |")
    return lines + [""]


def _paper_share(text: str) -> float | None:
    """Paper 002's Fig. 4 value as a share: "15 %" and "~50 %" -> 0.15, 0.5; "-" -> None; "< 30 %" -> 0.3
    (an upper bound, drawn as the bound)."""
    digits = text.replace("~", "").replace("<", "").replace("%", "").strip()
    if "-" in digits:
        low, high = digits.split("-") if digits != "-" else ("", "")
        return None if not low else (float(low) + float(high)) / 200
    return float(digits) / 100


def _against_paper_hazards(all_runs: list[dict]) -> list[str]:
    """The hazards curriculum's obstacle and head-to-bot completion against paper 002's rates: above
    only where the interval over seeds lies above the paper's number."""
    chosen = members(all_runs, "hazards")
    if len(chosen) < 2:
        return []
    lines = ["## Obstacles and bots: the `hazards` curriculum against paper 002's rates", "",
             "| mode | track | completion, mean [95 % interval] | paper 002 | verdict |", "| --- | --- | --- | --- | --- |"]
    for mode in PAPER002_MODES[1:]:
        scores = completion_scores(chosen, mode)
        for j, track in enumerate(PAPER002_TRACKS):
            values = scores[:, j][~np.isnan(scores[:, j])]
            if len(values) < 2:
                continue
            e = stats.estimate(100 * values, "mean")
            paper = 100 * _paper_share(PAPER002_FIG4[(mode, track)][0])
            verdict = ("above, beyond the interval" if e.low > paper else "below, beyond the interval"
                       if e.high < paper else "the interval holds paper 002's rate")
            if verdict != "the interval holds paper 002's rate" and e.runs < stats.MIN_SEEDS_HEADLINE:
                verdict += f" (an observation: {e.runs} seeds)"
            lines.append(f"| {mode} | {track} | {_interval(values)} | {PAPER002_FIG4[(mode, track)][0]} | {verdict} |")
    return lines + [""]


def _switches(all_runs: list[dict]) -> list[str]:
    lines = ["## Stage switches (curriculum.json)", "",
             "Rule: a stage ends once 8 of its last 10 episodes lapped (converged), or when its budget is spent.", "",
             "| run | stage | track, spawn, direction, mode | env steps | budget | episodes | laps | why it ended | wall (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in all_runs:
        for s in r["stages"]:
            where = ", ".join(str(s["settings"][k]) for k in ("track", "spawn", "direction", "mode"))
            lines.append(f"| {r['name']} | {s['stage']} {s['name']} | {where} | {s['start_step']}-{s['end_step']} | "
                         f"{s['budget']} | {s['episodes']} | {s['laps']} | {s['why']} | {s['wall_s']:.0f} |")
    return lines + [""]


def _grid(name: str, chosen: list[dict]) -> list[str]:
    table = grid_table(chosen)
    seeds = ", ".join(str(r["record"]["seed"]) for r in chosen)
    lines = [f"## The 3x3 grid: curriculum `{name}` (seeds {seeds})", "",
             "| mode | track | seeds | completion | progress | lap time (s) | paper 002 (§5, Fig. 4): completion / "
             "progress / lap (s) |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for (mode, track), stats in table.items():
        paper = " / ".join(PAPER002_FIG4[(mode, track)])
        lap = _mean_sd(stats, "lap_time_s", share=False)
        if stats["seeds_lapping"] not in (0, stats["seeds"]):
            lap += f" ({stats['seeds_lapping']} of {stats['seeds']} seeds lapped)"
        lines.append(f"| {mode} | {track} | {stats['seeds']} | {_mean_sd(stats, 'completion', True)} | "
                     f"{_mean_sd(stats, 'progress', True)} | {lap} | {paper} |")
    return lines + [""]


def _order(times: dict[str, float]) -> str:
    return " < ".join(sorted(times, key=times.get))


def _differences(all_runs: list[dict]) -> list[str]:
    """Where ours differ from paper 002, in words computed from the tables."""
    lines = ["## Against paper 002", ""]
    for name in groups(all_runs):
        table = grid_table(members(all_runs, name))
        laps = {t: table[("time_trial", t)]["lap_time_s"] for t in PAPER002_TRACKS
                if ("time_trial", t) in table and table[("time_trial", t)]["lap_time_s"] is not None}
        trial = [(t, table[("time_trial", t)]["completion"]) for t in PAPER002_TRACKS if ("time_trial", t) in table]
        if trial:
            below = [t for t, c in trial if c < 0.9]
            lines.append(f"- `{name}`, time trial: completion {', '.join(percent(c) for _, c in trial)} on "
                         f"{', '.join(t for t, _ in trial)} (paper: 100 % on all three); "
                         + (f"below 90 % on {', '.join(below)}." if below else "at least 90 % on every track recorded."))
        if laps:
            speeds = ", ".join(f"{t} {TRACK_LENGTHS_M[t] / laps[t]:.2f} m/s" for t in laps)
            same = len(laps) == len(PAPER002_TRACKS) and _order(laps) == _order(PAPER002_LAPS_S)
            order = (f"lap times order the tracks {_order(laps)}, {'as the paper does' if same else 'not as the paper does'}"
                     if len(laps) > 1 else f"laps {_order(laps)} alone: no order to compare")
            lines.append(f"- `{name}`, {order} (centreline length over lap time: {speeds}; the action speed is "
                         f"{ACTION_SPEED_MPS} m/s).")
        for mode in PAPER002_MODES[1:]:
            cells = [(t, table[(mode, t)]) for t in PAPER002_TRACKS if (mode, t) in table]
            if cells:
                lines.append(f"- `{name}`, {mode}: completion {', '.join(percent(c['completion']) for _, c in cells)}, "
                             f"progress {', '.join(percent(c['progress']) for _, c in cells)} on "
                             f"{', '.join(t for t, _ in cells)} (paper: "
                             f"{', '.join(PAPER002_FIG4[(mode, t)][0] for t, _ in cells)}).")
    paper_speeds = ", ".join(f"{t} {TRACK_LENGTHS_M[t] / PAPER002_LAPS_S[t]:.2f} m/s" for t in PAPER002_TRACKS)
    wall_steps = ", ".join(f"{PAPER002_LAPS_S[t] / PAPER002_S_PER_STEP:.0f}" for t in PAPER002_TRACKS)
    bounds = ", ".join(f"{TRACK_LENGTHS_M[t] / ACTION_SPEED_MPS:.1f} s" for t in PAPER002_TRACKS)
    lines += [f"- The time base. Paper 002's laps ({', '.join(f'{PAPER002_LAPS_S[t]:g} s' for t in PAPER002_TRACKS)}) "
              f"imply {paper_speeds} along the centreline, against its action speed of {ACTION_SPEED_MPS} m/s: they "
              "cannot be simulated seconds. Its 20,000 steps took about two hours (§4.1), "
              f"{PAPER002_S_PER_STEP:.2f} s of wall clock a step; read as wall-clock seconds its laps are {wall_steps} "
              "steps, and its completion bonus aims at 250 steps a lap (S_target, §4.3). Ours are simulated seconds: "
              f"every action drives at {ACTION_SPEED_MPS} m/s, so a lap takes about its centreline length over "
              f"{ACTION_SPEED_MPS} m/s ({bounds} on {', '.join(PAPER002_TRACKS)}; paper 002's Table 1 lengths). Seconds "
              "do not compare; orderings do.", ""]
    return lines


def _hazards(all_runs: list[dict]) -> list[str]:
    """The hazards curriculum (paper 002's future work) against the paper curriculum at each budget
    both have, in every row of the grid."""
    lines = []
    for steps in sorted({r["record"]["steps"] for r in all_runs}):
        groups = {c: members(all_runs, group_name(c, steps)) for c in ("hazards", "paper")}
        if not all(groups.values()):
            continue
        lines += [f"## Obstacles and bots in the curriculum (paper 002's future work), {steps} steps", "",
                  "Difference of the means over seeds, `hazards` minus `paper` (completion, progress, in points), "
                  "and each curriculum's 95 % interval over its seeds (`racelab.experiments.stats`): apart, or "
                  "overlapping (no difference shown).", "", "| mode | track | completion | progress |",
                  "| --- | --- | --- | --- |"]
        for mode in PAPER002_MODES:
            for track in PAPER002_TRACKS:
                a, b = (seed_cells(groups[c], mode, track) for c in ("hazards", "paper"))
                if a and b:
                    lines.append(f"| {mode} | {track} | {_change(a, b, 'completion')} | {_change(a, b, 'progress')} |")
        lines.append("")
    return lines


def _change(a: list[dict], b: list[dict], key: str) -> str:
    """hazards' seeds ``a`` against paper's ``b`` on ``key``: the difference of the means and both intervals."""
    x, y = (stats.estimate([100 * c[key] for c in cells], "mean") for cells in (a, b))
    if min(x.runs, y.runs) < 2:
        return f"{x.value - y.value:+.0f} points (one seed: no interval)"
    verdict = "apart" if x.low > y.high or y.low > x.high else "overlap"
    return f"{x.value - y.value:+.0f} points ([{x.low:.0f}, {x.high:.0f}] against [{y.low:.0f}, {y.high:.0f}]: {verdict})"


def reward_hack_table(result: dict | None, all_runs: list[dict]) -> list[str]:
    """The report's section on the reward hack: `reward_hack`'s ``result`` (None: not measured yet),
    beside the time-trial returns of the recorded runs ``all_runs``."""
    lines = ["## The reward hack (§4.3's reward, §6.2)", ""]
    if result is None:
        return lines + [f"Not measured yet: python -m racelab report chapter05 --reward-hack writes {REWARD_HACK.name}.",
                        ""]
    lines += [f"`{result['command']}` (commit {result['commit'][:8]}, {result['wall_s']:.0f} s): one episode each from "
              "the start line, scripted drivers, paper 002's reward. Return per second: the return over the "
              "episode's simulated time.", "",
              "| track | driver | lapped | lap time (s) | steps | return | per-step terms (centre, progress) | "
              "completion bonus + lap | crash, obstacle | return per s |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for row in result["rows"]:
        lap = "-" if row["lap_time_s"] is None else f"{row['lap_time_s']:.1f}"
        other = round(row["return"] - row["per_step_terms"] - row["lap_terms"], 1) + 0.0  # + 0.0: no "-0.0"
        lines.append(f"| {row['track']} | {row['driver']} | {'yes' if row['completed'] else 'no'} | {lap} | "
                     f"{row['steps']} | {row['return']:.1f} | {row['per_step_terms']:.1f} | {row['lap_terms']:.1f} | "
                     f"{other:.1f} | {row['return_per_s']:.2f} |")
    lines.append("")
    for track, fit in result["fits"].items():
        lines.append(f"- {track}: over the laps of pure pursuit, the return grows by {fit['slope']:.2f} per second "
                     f"of lap time; the slowest lap pays {fit['slowest_over_fastest']:.1f} times the fastest.")
    for track in PAPER002_TRACKS:
        evaluations = [r["grid"][("time_trial", track)] for r in all_runs if r["grid"][("time_trial", track)]]
        returns = [x for ev in evaluations for x in ev.get("returns", [])]
        if returns:
            c = cell(evaluations)
            lap = "no lap" if c["lap_time_s"] is None else f"mean lap {c['lap_time_s']:.1f} s"
            lines.append(f"- PPO's time-trial evaluations on {track} (every recorded run, {len(returns)} episodes): "
                         f"mean return {np.mean(returns):.1f}, {lap}.")
    return lines + [""]


# ----------------------------------------------------------------------------------------------
# Why seeds split: the value loss on the shared encoder
# ----------------------------------------------------------------------------------------------
def loss_gradients(checkpoint=None, reward_scale: float | None = None, steps: int = 512, seed: int = 0,
                   track: str = "reinvent2019_wide") -> dict:
    """How hard each term of PPO's loss pulls on Table 2's shared encoder. The agent (``checkpoint``, or an
    untrained one with paper 002's settings, seeded) drives one rollout of ``steps`` env steps on ``track``
    from random starts, sampling its actions; `racelab.agents.ppo.rollout_batch` makes the advantages and
    value targets with ``reward_scale`` (default: the agent's own), and on the rollout's first minibatch the
    gradient norms on the encoder's weights of the clipped surrogate, of ``vf_coef`` times the value loss and
    of the entropy term are measured."""
    import gymnasium as gym
    import torch

    from racelab.agents import ppo
    from racelab.agents.common import seed_everything

    rng = seed_everything(seed)
    env = gym.make(DEEPRACER_ID, track=track, spawn="random", discrete_actions=True)
    agent = ppo.PPO.load(checkpoint) if checkpoint else ppo.PPO(env.observation_space, env.action_space)
    c = agent.config if reward_scale is None else replace(agent.config, reward_scale=reward_scale)

    def batched(o):
        return {k: np.asarray(v)[None] for k, v in o.items()}

    rows = {k: [] for k in ("obs", "actions", "logprobs", "values", "rewards", "next_values", "terminated", "truncated")}
    obs, _ = env.reset(seed=int(rng.integers(2**31)))
    for _ in range(steps):
        actions, logprobs, values = agent.step(batched(obs))
        before = batched(obs)
        obs, reward, terminated, truncated, _ = env.step(int(actions[0]))
        final = agent.value(batched(obs)) if truncated else torch.zeros(1)
        for key, value in (("obs", before), ("actions", actions), ("logprobs", logprobs), ("values", values),
                           ("rewards", np.array([reward])), ("next_values", final),
                           ("terminated", np.array([terminated])), ("truncated", np.array([truncated]))):
            rows[key].append(value)
        if terminated or truncated:
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
    batch = ppo.rollout_batch(rows, agent.value(batched(obs)).numpy(), c)
    idx = torch.arange(c.minibatch_size)
    dist, values = agent.net(ppo.index(batch["obs"], idx))
    ratio = (agent.net.log_prob(dist, batch["actions"][idx]) - batch["logprobs"][idx]).exp()
    terms = {"policy": ppo.clipped_surrogate_loss(ratio, ppo.normalize_advantages(batch["advantages"][idx]), c.clip_coef),
             "value": c.vf_coef * ppo.value_loss(values, batch["returns"][idx]),
             "entropy": -c.ent_coef * ppo.entropy_bonus(agent.net.entropy(dist))}
    encoder = list(agent.net.body.parameters())
    norms = {}
    for name, loss in terms.items():
        grads = torch.autograd.grad(loss, encoder, retain_graph=True, allow_unused=True)
        norms[name] = float(torch.sqrt(sum((g ** 2).sum() for g in grads if g is not None)))
    return {"checkpoint": None if checkpoint is None else str(checkpoint), "reward_scale": c.reward_scale,
            "gradient_norms": norms, "value_over_policy": norms["value"] / norms["policy"]}


def write_loss_gradients(path: Path = LOSS_GRADIENTS, tags=("paper", "paper_unscaled")) -> Path:
    """`loss_gradients` of every recorded final model of ``tags`` (their checkpoints must be present: each
    run's model.json records the command that re-makes it), into ``path`` with the provenance."""
    from racelab.paths import repo_relative

    start, rows = time.perf_counter(), []
    for run in runs():
        if run_tag(run["name"]) in tags and (run["directory"] / "model.pt").exists():
            row = loss_gradients(run["directory"] / "model.pt")
            rows.append({**row, "run": run["name"], "checkpoint": repo_relative(row["checkpoint"])})
    call = f"racelab.experiments.chapters.chapter05.write_loss_gradients(tags={tuple(tags)!r})"
    write_json(path, provenance(time.perf_counter() - start, call=call, rows=rows))
    return path


# ----------------------------------------------------------------------------------------------
# The reward hack
# ----------------------------------------------------------------------------------------------
def constant_speed_policy(env, speed: float):
    """Pure pursuit on the centreline (`racelab.experiments.drive`), its speed profile capped at ``speed``."""
    policy, _ = controller_policy("pure_pursuit", env, line="center")
    policy.controller.speeds = np.minimum(policy.controller.speeds, speed)
    return policy


def hack_row(track: str, driver: str, episode, dt: float) -> dict:
    """One drive's outcome; ``lap_terms``: the completion bonus and the lap reward, the rest is paid per step."""
    terms = episode.info["episode_terms"]
    lap_terms = terms.get("completion_bonus", 0.0) + terms.get("lap_complete", 0.0)
    return {"track": track, "driver": driver, "completed": episode.completed, "lap_time_s": episode.lap_time,
            "steps": episode.steps, "progress": round(float(episode.progress), 4), "crashed": episode.crashed,
            "return": round(episode.total_reward, 3), "lap_terms": round(lap_terms, 3),
            "per_step_terms": round(terms.get("center", 0.0) + terms.get("progress_percent", 0.0), 3),
            "terms": {k: round(v, 3) for k, v in terms.items()},
            "return_per_s": round(episode.total_reward / (episode.steps * dt), 3)}


def reward_hack(speeds=HACK_SPEEDS_MPS, tracks=PAPER002_TRACKS) -> dict:
    """Drive each track once at each of ``speeds`` (m/s) with `constant_speed_policy`, and once holding
    Table 1's (0.6 m/s, full left) on DeepRacer-v0 and on v1, under paper 002's reward; returns the rows,
    a least-squares fit of return against lap time per track, and the provenance."""
    import gymnasium as gym

    from racelab.envs.wrappers import TermTotals
    from racelab.rollout import rollout

    start, rows, fits = time.perf_counter(), [], {}
    for track in tracks:
        env = TermTotals(gym.make(DEEPRACER_ID, track=track, **HACK_ENV))
        dt = env.unwrapped.dt
        for speed in speeds:
            episode = rollout(env, constant_speed_policy(env, speed), seed=0)
            rows.append(hack_row(track, f"pure pursuit at {speed:g} m/s", episode, dt))
        for env_id in (DEEPRACER_V0_ID, DEEPRACER_ID):  # v1's reversed episode end stops the circle
            circling = TermTotals(gym.make(env_id, track=track, discrete_actions=True, **HACK_ENV))
            episode = rollout(circling, lambda obs, info: CIRCLE_ACTION, seed=0)
            rows.append(hack_row(track, f"holds (0.6 m/s, full left) on {env_id.split('/')[-1]}", episode, dt))
        laps = [(r["lap_time_s"], r["return"]) for r in rows if r["track"] == track and r["completed"]
                and r["driver"].startswith("pure pursuit")]
        if len(laps) > 1:
            x, y = np.array(laps).T
            fits[track] = {"slope": float(np.polyfit(x, y, 1)[0]), "laps": len(laps),
                           "slowest_over_fastest": float(y[np.argmax(x)] / y[np.argmin(x)])}
    call = f"racelab.experiments.chapters.chapter05.reward_hack(speeds={tuple(speeds)!r}, tracks={tuple(tracks)!r})"
    return provenance(time.perf_counter() - start, call=call, env_id=DEEPRACER_ID, env_kwargs=HACK_ENV, rows=rows,
                      fits=fits)


def write_reward_hack(path: Path = REWARD_HACK) -> Path:
    write_json(path, reward_hack())
    return path


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------
def figures(out: str | Path, trajectories: bool = True) -> dict[str, Path]:
    """Draw the chapter's figures into ``out``; returns {name: path} of those drawn. The trajectories
    drive a shipped checkpoint (a few minutes of CPU): ``trajectories=False`` leaves them out."""
    out = Path(out)
    all_runs = runs()
    paths = {name: out / file for name, file in FIGURES.items()}
    _plot_grid(all_runs, paths["grid"])
    _plot_fig4(all_runs, paths["fig4"])
    _plot_curves(all_runs, paths["curves"])
    if trajectories:
        _plot_trajectories(all_runs, paths["trajectories"])
    _plot_reward_hack(read_json(REWARD_HACK), paths["reward_hack"])
    return {k: v for k, v in paths.items() if v.exists()}


def _panels(all_runs: list[dict]) -> np.ndarray | None:
    """The figures' layout: a row per budget, a column per tag (a curriculum, or one with a change), each
    the group's name ("" for none recorded); None without runs."""
    names = groups(all_runs)
    if not names:
        return None
    budgets = sorted({r["record"]["steps"] for r in all_runs})
    chosen = list(dict.fromkeys(run_tag(r["name"]) for r in sorted(all_runs, key=lambda r: names.index(r["group"]))))
    return np.array([[group_name(c, b) if group_name(c, b) in names else "" for c in chosen] for b in budgets],
                    dtype=object)


def _plot_grid(all_runs: list[dict], path: Path) -> None:
    """Per curriculum, the 3x3 table as a heat map: colour the mean progress, text the completion and lap."""
    import matplotlib.pyplot as plt

    panels = _panels(all_runs)
    if panels is None:
        return
    fig, axes = plt.subplots(*panels.shape, figsize=(5.2 * panels.shape[1], 4.2 * panels.shape[0]), squeeze=False)
    for ax, name in zip(axes.flat, panels.flat):
        if not name:
            ax.axis("off")
            continue
        table = grid_table(members(all_runs, name))
        image = heat_map(ax, [[table.get((m, t)) for t in PAPER002_TRACKS] for m in PAPER002_MODES],
                         [t.replace("reinvent2019_", "") for t in PAPER002_TRACKS],
                         PAPER002_MODES if ax in axes[:, 0] else [""] * len(PAPER002_MODES))
        seeds = max((s["seeds"] for s in table.values()), default=0)
        ax.set_title(f"{name} ({seeds} seed{'s' if seeds != 1 else ''})")
    fig.colorbar(image, ax=axes.ravel().tolist(), label="mean progress (share of a lap)", shrink=0.8)
    fig.suptitle("completion and lap time per cell (mean over seeds); colour: progress")
    save_figure(fig, path)


def _plot_fig4(all_runs: list[dict], path: Path) -> None:
    """Paper 002's Fig. 4 beside ours: three panels (completion, progress, time-trial lap time), a group
    of bars per cell of the 3x3 grid, paper 002's bar first, then each DeepRacer-v1 curriculum's mean
    over seeds at 20k steps with its 95 % interval. Paper 002's lap times are wall-clock seconds (see
    the report): their bars use the right-hand axis."""
    import matplotlib.pyplot as plt

    names = [n for n in groups(all_runs) if n in CHAPTER05_CURRICULA]
    if not names:
        return
    cells = [(m, t) for m in PAPER002_MODES for t in PAPER002_TRACKS]
    width = 0.8 / (len(names) + 1)
    fig, axes = plt.subplots(1, 3, figsize=(17, 4.2))
    for ax, (key, label) in zip(axes[:2], (("completion", "lap completion"), ("progress", "progress (share of a lap)"))):
        paper = [_paper_share(PAPER002_FIG4[c][0 if key == "completion" else 1]) for c in cells]
        ax.bar([i for i, v in enumerate(paper) if v is not None], [v for v in paper if v is not None], width,
               color="0.6", label="paper 002 (one run; '< 30 %' drawn at 30 %)")
        for k, name in enumerate(names):
            _bars(ax, [seed_cells(members(all_runs, name), *c) for c in cells], key, (k + 1) * width, width, name)
        ax.set_xticks(np.arange(len(cells)) + 0.4 - width / 2,
                      [f"{m.replace('_', ' ')}\n{t.replace('reinvent2019_', '')}" for m, t in cells], fontsize=6)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel(label)
    ax = axes[2]
    twin = ax.twinx()
    twin.bar(np.arange(len(PAPER002_TRACKS)), [PAPER002_LAPS_S[t] for t in PAPER002_TRACKS], width, color="0.6",
             label="paper 002 (wall-clock s, right axis)")
    twin.set_ylabel("paper 002's lap time (wall-clock s)")
    for k, name in enumerate(names):
        _bars(ax, [seed_cells(members(all_runs, name), "time_trial", t) for t in PAPER002_TRACKS], "lap_time_s",
              (k + 1) * width, width, name)
    ax.set_xticks(np.arange(len(PAPER002_TRACKS)) + 0.4 - width / 2, list(PAPER002_TRACKS), fontsize=7)
    ax.set_ylabel("our lap time (simulated s)")
    axes[0].legend(fontsize=7, loc="upper right")
    twin.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"paper 002's Fig. 4 and ours ({DEEPRACER_ID}, {CHAPTER05_STEPS} steps, mean over seeds, "
                 "95 % intervals)", fontsize=10)
    save_figure(fig, path)


def _bars(ax, per_cell: list[list[dict]], key: str, offset: float, width: float, label: str) -> None:
    """One group's bars: per cell, the mean over its seeds' ``key`` with the 95 % interval."""
    means, errors, xs = [], [[], []], []
    for i, cells in enumerate(per_cell):
        values = [c[key] for c in cells if c[key] is not None]
        if not values:
            continue
        e = stats.estimate(values, "mean")
        xs.append(i + offset)
        means.append(e.value)
        low, high = (e.low, e.high) if e.runs > 1 else (e.value, e.value)
        errors[0].append(e.value - low)
        errors[1].append(high - e.value)
    ax.bar(xs, means, width, yerr=errors, capsize=2, label=f"{label} ({max(map(len, per_cell))} seeds)")


def _plot_curves(all_runs: list[dict], path: Path) -> None:
    """Per curriculum, each seed's episode return (10-episode mean); dotted: its stage switches."""
    import matplotlib.pyplot as plt

    panels = _panels(all_runs)
    if panels is None:
        return
    fig, axes = plt.subplots(*panels.shape, figsize=(6 * panels.shape[1], 4 * panels.shape[0]), squeeze=False,
                             sharey=True)
    for ax, name in zip(axes.flat, panels.flat):
        if not name:
            ax.axis("off")
            continue
        chosen = members(all_runs, name)
        for r in chosen:
            line, = ax.plot(*smoothed(r, window=10), lw=1.0, label=f"seed {r['record']['seed']}")
            for stage in r["stages"][:-1]:
                ax.axvline(stage["end_step"], color=line.get_color(), ls=":", lw=1.0)
                ax.text(stage["end_step"], 1.0, f" {stage['stage']}→{stage['stage'] + 1} ({stage['ended']})",
                        transform=ax.get_xaxis_transform(), rotation=90, va="top", fontsize=6, color=line.get_color())
        curriculum = chosen[0]["curriculum"]
        ax.set_title(f"{name}: {' → '.join(s.name for s in CURRICULA[curriculum])}" if curriculum in CURRICULA
                     else name, fontsize=8)
        ax.set_xlabel("env steps")
        ax.set_ylabel("episode return (10-episode mean)")
        ax.legend(fontsize=8)
    save_figure(fig, path)


def _plot_trajectories(all_runs: list[dict], path: Path) -> None:
    """On each track, one time-trial episode of the paper curriculum's first seed at its largest
    budget (or of another shipped run), from its evaluation's first random start; only where model.pt
    is present."""
    import gymnasium as gym

    from racelab.rollout import rollout

    shipped = [r for r in all_runs if (r["directory"] / "model.pt").exists()]
    if not shipped:
        return
    run = min(shipped, key=lambda r: (r["curriculum"] != "paper", -r["record"]["steps"], r["record"]["seed"]))
    agent = load_agent(run["directory"] / "model.pt")
    panels = []
    for track in PAPER002_TRACKS:
        evaluation = run["grid"][("time_trial", track)]
        env_id, kwargs = env_from_metadata(run["directory"] / "model.json", run["record"], track)
        env = gym.make(env_id, **{**kwargs, "mode": "time_trial", "spawn": "random"})
        episode = rollout(env, lambda obs, info: agent.act(obs, deterministic=True),
                          seed=evaluation["seed"] if evaluation else 10_000)
        panels.append((f"{run['name']} on {track}: " + (f"{episode.lap_time:.1f} s" if episode.completed else
                                                        f"no lap ({episode.progress:.0%})"), [episode],
                       env.unwrapped.track))
    plot_trajectories(None, panels, str(path), columns=len(panels))


def _plot_reward_hack(result: dict | None, path: Path) -> None:
    """Return per episode against lap time (pure pursuit at constant speeds), per track."""
    import matplotlib.pyplot as plt

    if result is None:
        return
    fig, ax = plt.subplots(figsize=(7, 4))
    for track in dict.fromkeys(r["track"] for r in result["rows"]):
        laps = [r for r in result["rows"] if r["track"] == track and r["completed"]]
        line, = ax.plot([r["lap_time_s"] for r in laps], [r["return"] for r in laps], "o-", label=track)
        circle = [r for r in result["rows"] if r["track"] == track and r["driver"].endswith("DeepRacer-v0")]
        for r in circle:
            ax.axhline(r["return"], color=line.get_color(), ls=":", lw=1.0)
    ax.set_xlabel("lap time (s)")
    ax.set_ylabel("return of the lap (paper 002's reward)")
    ax.set_title("slower laps pay more; dotted: holding (0.6 m/s, full left) until v0's time limit", fontsize=9)
    ax.legend(fontsize=8)
    save_figure(fig, path)
