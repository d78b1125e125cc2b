"""`python -m racelab report chapter04`: paper 003's Table III analog (DQN, PPO and SAC from pixels),
its ablations and the DQN on Gymnasium's CarRacing-v3, rebuilt from the recorded runs of `python -m
racelab sweep chapter04` (``data/runs/chapter04/``).

Every number comes from a run directory: ``model.json`` (provenance, budget, wall time), ``log.csv``
(one row per training episode: its return is the paper's score), ``eval_heldout.json`` (the final
model's greedy policy on 20 generated tracks no training episode drove), ``eval_on_carracing.json``
(on the carracing track) and ``eval.json`` (on 20 tracks of the training range; for CarRacing-v3 its
50 evaluation seeds). The scores are TileRace-v0's (and CarRacing's): +1000/N per new tile, −0.1 per
frame, so a score of at least 900 means the whole lap within the 1,000 frames (20 s).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from racelab.experiments import stats
from racelab.experiments.records import read_csv, read_json, recorded_runs, unrecorded_runs
from racelab.experiments.reporting import budget_lines, plot_groups, save_figure
from racelab.experiments.runner import Run, config_options

EXPERIMENT = "chapter04"
CARRACING_TAG = "carracingv3"

# ----------------------------------------------------------------------------------------------
# The grid (`python -m racelab sweep chapter04`)
# ----------------------------------------------------------------------------------------------
# Paper 003: DQN, PPO and SAC from TileRace-v0's frames, on a new generated track every episode (as
# CarRacing draws one), greedy evaluation on held-out track seeds.
# The budget (README, "DQN from pixels"): env steps (decisions of 3 frames) per run, 600,000 frames. On one core
# about 1.2 CPU-hours for DQN and 2.2 for SAC, the slowest (22 and 39 ms of CPU per env step measured with
# `update_every` 4, resets of the generated tracks included); Table III's 9 runs about 12. CarRacing-v3 cost
# about 3x TileRace's CPU per frame (Box2D and pygame), so its first DQN runs got half the env steps. Since
# `UndrawnFrameSkip` draws only the frames the agent sees, a CarRacing decision costs 4.6 ms (`racelab bench
# carracing_frames`), and its DQN gets 4x that budget (paper 003's is 1.6 M timesteps): three seeds, run at
# once on 2 cores, took 106-108 minutes.
CHAPTER04_STEPS = 200_000
CARRACING_STEPS = CHAPTER04_STEPS // 2
CARRACING_LONG_STEPS = 4 * CARRACING_STEPS
TILES_ID = "racelab/TileRace-v0"
# TileRace-v1 (CarRacing-v3's rules, `racelab calibrate`): paper 003's DQN budget, 1.6 M timesteps read
# as frames (its ~4,000 episodes of at most 1,000 frames cannot hold 1.6 M decisions of 3 frames), so
# 533,333 decisions; about 50 minutes a run at the ~180 decisions/s measured with two runs at a time.
V1_ID = "racelab/TileRace-v1"
V1_TAG = "v1"
V1_DQN_STEPS = 1_600_000 // 3
# PPO at v0's budget (the same agent, decisions and settings on both envs); SAC, which costs about twice
# as much per decision as PPO (`racelab bench pixels_sac pixels_ppo`), at 300,000, what fits in one session
# beside them and the action ablation.
V1_BUDGETS = {"dqn": V1_DQN_STEPS, "ppo": CHAPTER04_STEPS, "sac": 300_000}
# The v1 DQN's ablation of the action set (seeds 0 and 1, its budget): CarRacing-v3's five actions give
# gas 0.2; with full gas (`action_table="full_gas"`) the calibration's discrete driver scores 878.9 on
# v1's tracks 0-9 against 754.8 (`racelab calibrate --discrete`).
V1_ACTION_TAG = "v1fullgas"
V1_ACTION_ABLATION = {"action_table": "full_gas"}
CARRACING_ID = "racelab/CarRacingFrames-v0"
GENERATED_TRACK = "generated"
# Paper 003's set-up: 3 frames stacked (TileRace's default), frame skip 3, its early termination after a
# run of 50 negative rewards (its value is not given; 50 decisions = 3 s of standing or driving off the road).
PAPER003_ENV = {"frame_skip": 3, "max_negative_steps": 50}
DISCRETE_ENV = {**PAPER003_ENV, "discrete_actions": True}
# One gradient step every 4 env steps (CleanRL's and SB3's DQN train_freq 4, Mnih et al. 2015's update
# frequency): a paper-003 update on a batch of 64 costs about 7x an env step on one core (`racelab bench
# pixels_dqn pixels_sac`), so one per decision would cut the budget's env steps to a fifth.
UPDATE_EVERY = {"update_every": 4}
CHAPTER04_CONFIG = {"dqn": UPDATE_EVERY, "ppo": {}, "sac": {"batch_size": 64, "buffer_size": 150_000, **UPDATE_EVERY}}
CHAPTER04_ENVS = {"dqn": DISCRETE_ENV, "ppo": DISCRETE_ENV, "sac": PAPER003_ENV}
CHAPTER04_HELD_OUT = {"track_seeds": [0, 1000]}  # generated tracks no training episode drives
CHAPTER04_EVAL_EPISODES = 20
CARRACING_EVAL_EPISODES = 50  # reset seeds 10,000-10,049: CarRacing tracks training never drew
# Public CarRacing scores are of whole episodes (1,000 frames): the final model is also evaluated without
# the early stop it trained with (eval_fullepisodes.json).
CARRACING_FULL_EPISODES = ("fullepisodes", {"max_negative_steps": 0})
# The DQN ablations (paper 003's choices undone one at a time): one frame instead of 3, no target network
# (θ⁻ copied every gradient step), no early termination.
CHAPTER04_ABLATIONS = {"stack1": ({"frame_stack": 1}, {}), "notarget": ({}, {"target_update_every": 1}),
                       "noearlystop": ({"max_negative_steps": 0}, {})}
# A run trained without the early stop is also scored with it on the held-out tracks (eval_heldoutearlystop.json):
# without it a car stuck at 10 % of the lap pays the time penalty to the 1,000th frame, and the
# ablation's score would measure the evaluation as much as the training.
HELD_OUT_EARLY_STOP = ("heldoutearlystop", {**CHAPTER04_HELD_OUT, "max_negative_steps": PAPER003_ENV["max_negative_steps"]})


def grid(steps: int = CHAPTER04_STEPS) -> list[Run]:
    """Paper 003's Table III on a CPU: DQN, PPO (discrete) and SAC (continuous) on TileRace-v0's frames x
    three seeds, each final model evaluated greedily on 20 held-out generated tracks (eval_heldout.json),
    on the carracing track (itself generated track 3, held out) and on 20 training-range tracks
    (eval.json); the DQN ablations (`CHAPTER04_ABLATIONS`, seeds 0 and 1), all of ``steps`` env steps;
    the same DQN on Gymnasium's CarRacing-v3 (seeds 0 and 1, half the env steps, 50 evaluation
    episodes with and without the early stop; needs Box2D, in requirements.txt). Seed 0 of everything
    first, then Table III's seeds 1 and 2, then the ablations' and CarRacing's seed 1: a sweep cut
    short has Table III whole. Last, TileRace-v1's DQN, SAC and PPO (tag "v1", seeds 0-2, budgets
    `V1_BUDGETS` scaled as ``steps`` is), the DQN's action ablation (`V1_ACTION_TAG`, seeds 0 and 1,
    after SAC's seeds 0 and 1, so that the longest runs start first) and PPO at the DQN's budget too,
    evaluated on 20 distinct held-out and training-range tracks; and the CarRacing-v3 DQN again at 4x
    its first budget (`CARRACING_LONG_STEPS`), seeds 0-2."""
    def tiles(algorithm, seed, tag="", change=None, config=None):
        env = {**CHAPTER04_ENVS[algorithm], **(change or {})}
        early_stop = () if env["max_negative_steps"] == PAPER003_ENV["max_negative_steps"] else (HELD_OUT_EARLY_STOP,)
        return Run(algorithm, GENERATED_TRACK, seed, steps, env_id=TILES_ID, default_steps=CHAPTER04_STEPS, tag=tag,
                   env_kwargs=env, config={**CHAPTER04_CONFIG[algorithm], **(config or {})},
                   eval_episodes=CHAPTER04_EVAL_EPISODES, cross_tracks=("carracing",),
                   other_settings=(("heldout", CHAPTER04_HELD_OUT), *early_stop))
    main = [tiles(a, s) for s in (0, 1, 2) for a in ("dqn", "ppo", "sac")]
    ablations = [tiles("dqn", s, tag, change, config) for s in (0, 1)
                 for tag, (change, config) in CHAPTER04_ABLATIONS.items()]
    carracing = [Run("dqn", GENERATED_TRACK, s, steps // 2, env_id=CARRACING_ID, default_steps=CARRACING_STEPS,
                     tag=CARRACING_TAG, config=UPDATE_EVERY,
                     env_kwargs={"max_negative_steps": PAPER003_ENV["max_negative_steps"]},
                     eval_episodes=CARRACING_EVAL_EPISODES, other_settings=(CARRACING_FULL_EPISODES,)) for s in (0, 1)]
    # TileRace-v1's Table III: 20 distinct held-out tracks per run (drawn without replacement)
    def v1(algorithm, seed):
        budget = V1_BUDGETS[algorithm]
        return Run(algorithm, GENERATED_TRACK, seed, steps * budget // CHAPTER04_STEPS, env_id=V1_ID,
                   default_steps=budget, tag=V1_TAG, env_kwargs=CHAPTER04_ENVS[algorithm],
                   config=CHAPTER04_CONFIG[algorithm], eval_episodes=CHAPTER04_EVAL_EPISODES,
                   other_settings=(("heldout", CHAPTER04_HELD_OUT),), distinct_tracks=True)
    v1_runs = [v1(a, s) for a in ("dqn", "sac", "ppo") for s in (0, 1, 2)]
    action_ablation = [replace(v1("dqn", s), tag=V1_ACTION_TAG, env_kwargs={**DISCRETE_ENV, **V1_ACTION_ABLATION})
                       for s in (0, 1)]
    # PPO again at the DQN's budget, seeds 0 and 1: is its shortfall the budget's?
    ppo_long = [replace(v1("ppo", s), steps=steps * V1_DQN_STEPS // CHAPTER04_STEPS) for s in (0, 1)]
    carracing_long = [replace(carracing[0], seed=s, steps=steps * CARRACING_LONG_STEPS // CHAPTER04_STEPS)
                      for s in (0, 1, 2)]
    return (main[:3] + ablations[:3] + carracing[:1] + main[3:] + ablations[3:] + carracing[1:] + v1_runs[:5]
            + action_ablation + v1_runs[5:] + ppo_long + carracing_long)


# ----------------------------------------------------------------------------------------------
# The report (`python -m racelab report chapter04`)
# ----------------------------------------------------------------------------------------------
ALGORITHMS = ("dqn", "ppo", "sac")
TAGS = (*CHAPTER04_ABLATIONS, CARRACING_TAG, V1_TAG, V1_ACTION_TAG)
# Paper 003's Table III: average score (the mean of the last 100 training episodes, §VII-B) and the
# episodes to convergence; its DQN trained on 1.6 M timesteps (§IV-C-3).
PAPER_TABLE3 = {"dqn": (905, 4000, "Stable"), "ppo": (870, 6500, "High Variance"), "sac": (850, 7000, "Moderate")}
SOLVED = 900  # paper 003's (and Gym's) bar: the mean score of 100 episodes above 900
TRAINING_WINDOW = 100  # paper 003 reports the mean of the last 100 episodes
REACH_SCORES = (100, 500)  # "episodes to reach": the 100-episode training mean first at or above each
# Public CarRacing results, cited with their budgets: rl-baselines3-zoo's benchmark.md (commit 22e3ff2),
# one run each, the mean reward of the trained agent's deterministic policy; World Models (Ha &
# Schmidhuber 2018, arXiv:1803.10122, its CarRacing table: 100 random trials; its controller is evolved
# by CMA-ES, so its budget is rollouts, not env steps); paper 003's own number.
PUBLIC_CARRACING = (
    ("rl-baselines3-zoo benchmark.md: PPO", "CarRacing-v0", "153.9 ± 74.5", "4M timesteps", "179 episodes"),
    ("rl-baselines3-zoo benchmark.md: PPO-LSTM", "CarRacing-v0", "862.5 ± 97.3", "4M timesteps", "156 episodes"),
    ("World Models: V, M and C (Ha & Schmidhuber 2018)", "CarRacing-v0", "906 ± 21",
     "10,000 random rollouts, then CMA-ES", "100 episodes"),
    ("World Models' table: DQN (Prieur 2017)", "CarRacing-v0", "343 ± 18", "not stated", "-"),
    ("paper 003: DQN (last 100 training episodes)", "CarRacing-v0/v2", "905", "1.6M timesteps, ~4,000 episodes", "-"),
)
FIGURES = {"table3": "chapter04_table3.png", "curves": "chapter04_learning_curves.png",
           "table3_v0": "chapter04_table3_v0.png", "curves_v0": "chapter04_learning_curves_v0.png",
           "ablations": "chapter04_ablations.png", "carracing": "chapter04_carracing_curves.png"}
ENV_NAMES = {V1_TAG: "TileRace-v1", "": "TileRace-v0"}
SEED_SPREAD = ("the IQM over the seeds [its 95 % stratified-bootstrap interval] (number of seeds), "
               "`racelab.experiments.stats`")


# ----------------------------------------------------------------------------------------------
# Reading the runs
# ----------------------------------------------------------------------------------------------
def runs() -> list[dict]:
    """The recorded runs, each with its tag ("" for Table III's runs) and its evaluations: ``heldout``
    (eval_heldout.json), ``carracing`` (eval_on_carracing.json), ``full`` (CarRacing-v3's whole
    episodes, eval_fullepisodes.json), ``heldout_early_stop`` (held out, scored with paper 003's early stop:
    eval_heldoutearlystop.json for a run trained without it, else ``heldout``), None where missing."""
    found = []
    for run in recorded_runs(EXPERIMENT):
        run["tag"] = next((t for t in TAGS if run["name"].startswith(f"{run['algorithm']}_{t}_")), "")
        run["heldout"] = read_json(run["directory"] / "eval_heldout.json")
        run["carracing"] = read_json(run["directory"] / "eval_on_carracing.json")
        run["full"] = read_json(run["directory"] / f"eval_{CARRACING_FULL_EPISODES[0]}.json")
        # a run trained with the early stop was evaluated with it: its held-out evaluation is the one
        run["heldout_early_stop"] = read_json(run["directory"] / f"eval_{HELD_OUT_EARLY_STOP[0]}.json") or run["heldout"]
        found.append(run)
    return found


def greedy_score(evaluation: dict | None) -> float | None:
    """Mean return of an evaluation's greedy episodes (None: not evaluated)."""
    return float(np.mean(evaluation["returns"])) if evaluation else None


def average_at(run: dict, env_step: float, window: int = TRAINING_WINDOW) -> float:
    """Mean return of the last ``window`` training episodes ended by ``env_step`` (NaN: none yet)."""
    steps = np.array([int(row["env_step"]) for row in run["log"]])
    returns = np.array([float(row["return"]) for row in run["log"]])
    end = int(np.searchsorted(steps, env_step, side="right"))
    return float(returns[max(0, end - window):end].mean()) if end else float("nan")


def training_average(run: dict, window: int = TRAINING_WINDOW) -> float:
    """Mean return of the run's last ``window`` training episodes (paper 003's score)."""
    return average_at(run, np.inf, window)


def episodes_to_reach(run: dict, score: float, window: int = TRAINING_WINDOW) -> int | None:
    """The number of training episodes after which the mean of the last ``window`` first reaches
    ``score`` (None: never within the budget)."""
    returns = np.array([float(row["return"]) for row in run["log"]])
    if len(returns) < window:
        return None
    means = np.convolve(returns, np.ones(window) / window, mode="valid")
    hits = np.flatnonzero(means >= score)
    return int(hits[0] + window) if hits.size else None


def spread(values: list[float]) -> str:
    """'IQM [95 % CI] (n)' over seeds (`racelab.experiments.stats`), '-' for none."""
    values = [v for v in values if v is not None and v == v]
    if not values:
        return "-"
    found = stats.estimate(values)
    if found.runs < 2:
        return f"{found.value:.1f} (1)"
    return f"{found.value:.1f} [{found.low:.1f}, {found.high:.1f}] ({found.runs})"


def _reach_text(members: list[dict], score: float) -> str:
    reached = [episodes_to_reach(r, score) for r in members]
    return ", ".join("never" if e is None else str(e) for e in reached) or "-"


# ----------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------
def report() -> str:
    all_runs = runs()
    lines = [f"# Chapter 04: DQN, PPO and SAC from pixels ({len(all_runs)} recorded runs)", ""]
    missing = unrecorded_runs(EXPERIMENT, all_runs, grid())
    if missing:
        lines += [f"Not recorded yet: {', '.join(m['name'] + ' (' + m['state'] + ')' for m in missing)}.", ""]
    return "\n".join(lines + budget_lines(all_runs) + EVALUATION_SEEDS + table3(all_runs, V1_TAG) + table3(all_runs)
                     + same_budget(all_runs) + _along(all_runs) + _solved(all_runs, V1_TAG) + _solved(all_runs)
                     + claims(all_runs) + _action_ablation(all_runs) + _endings(all_runs)
                     + _ablations(all_runs) + _q_along(all_runs) + _carracing(all_runs))


EVALUATION_SEEDS = [
    "Evaluation seeds, disjoint from training's: a training run resets once with its seed (0-2) and then continues "
    "its env's generator; episode k of an evaluation resets with seed 10,000 + k. TileRace's held-out tracks are "
    "track seeds 0-999, which training never draws (it draws 1,000-999,999), taken without replacement on "
    "TileRace-v1; its training-range evaluation (eval.json) draws from training's range. CarRacing-v3's evaluation "
    "tracks are its reset seeds 10,000-10,049.", ""]
TABLE3_TITLES = {V1_TAG: "## Table III analog on TileRace-v1 (CarRacing-v3's rules, a new track every episode)",
                 "": "## Table III analog on TileRace-v0 (walls, not grass: why the env matters)"}


def table3(all_runs: list[dict], tag: str = "") -> list[str]:
    """Table III over the runs tagged `tag` ("": TileRace-v0's, `V1_TAG`: TileRace-v1's)."""
    members_of = {a: sorted((r for r in all_runs if r["algorithm"] == a and r["tag"] == tag),
                            key=lambda r: r["record"]["seed"]) for a in ALGORITHMS}
    tracks = [len(set(r["heldout"]["track_seeds"])) for m in members_of.values() for r in m
              if r["heldout"] and r["heldout"].get("track_seeds")]
    lines = [TABLE3_TITLES[tag], "",
             (f"Held-out tracks: {min(tracks)}-{max(tracks)} distinct per run. " if tracks else "") +
             "Greedy scores: each seed's mean over its evaluation episodes, then "
             f"{SEED_SPREAD}. Training average: the mean of each seed's last "
             f"{TRAINING_WINDOW} training episodes (ε-greedy or sampled), as paper 003 reports. Episodes to reach: "
             f"training episodes until the {TRAINING_WINDOW}-episode mean first reached the score, per seed.", "",
             "| agent | env steps per run | greedy, held-out tracks | greedy, carracing | greedy, training-range tracks "
             f"| training average (last {TRAINING_WINDOW}) | "
             + " | ".join(f"episodes to reach {s}" for s in REACH_SCORES)
             + " | paper 003: score, episodes, stability |", "| --- " * (7 + len(REACH_SCORES)) + "|"]
    for algorithm, members in members_of.items():
        score, episodes, stability = PAPER_TABLE3[algorithm]
        paper = f"{score}, {episodes}, {stability}"
        if not members:
            lines.append(f"| {algorithm} |" + " - |" * (5 + len(REACH_SCORES)) + f" {paper} |")
        for steps, budget in _by_budget(members):  # a row per budget
            lines.append(_table3_row(algorithm, steps, budget, paper))
    return lines + [""]


def claims(all_runs: list[dict]) -> list[str]:
    """What the held-out scores let one say, by `racelab.experiments.stats`' rule: Table III's agents on
    TileRace-v1 pair by pair at their largest budgets (a headline: 5 seeds needed), and the action
    ablation against its DQN (3 seeds needed), each as a sentence with its intervals."""
    def held_out(tag, algorithm):
        members = [r for r in all_runs if r["algorithm"] == algorithm and r["tag"] == tag and r["heldout"]]
        largest = max((r["steps"] for r in members), default=None)
        seeds = {r["record"]["seed"]: greedy_score(r["heldout"]) for r in members if r["steps"] == largest}
        return seeds, largest

    table = {a: held_out(V1_TAG, a) for a in ALGORITHMS}
    lines = []
    for x, y in (("sac", "dqn"), ("dqn", "ppo"), ("sac", "ppo")):
        (scores_x, steps_x), (scores_y, steps_y) = table[x], table[y]
        if len(scores_x) and len(scores_y):
            found = stats.compare(x.upper(), list(scores_x.values()), y.upper(), list(scores_y.values()))
            lines.append(f"- TileRace-v1, {x} at {steps_x:,} against {y} at {steps_y:,} decisions: {found.text()}.")
    full_gas, _ = held_out(V1_ACTION_TAG, "dqn")
    own = {s: v for s, v in table["dqn"][0].items() if s in full_gas}
    if full_gas and own:
        found = stats.compare("gas 0.2", list(own.values()), "full gas", list(full_gas.values()),
                              min_seeds=stats.MIN_SEEDS_ABLATION)
        lines.append(f"- TileRace-v1's DQN, CarRacing-v3's actions against full gas (seeds "
                     f"{', '.join(map(str, sorted(full_gas)))}): {found.text()}.")
    if not lines:
        return []
    return ["## What the held-out scores support", "",
            f"A difference is claimed only where the two {stats.TEST_NAME} do not overlap, on at least "
            f"{stats.MIN_SEEDS_HEADLINE} seeds for Table III and {stats.MIN_SEEDS_ABLATION} for an ablation.", "",
            *lines, ""]


def _by_budget(members: list[dict]) -> list[tuple[int, list[dict]]]:
    """Runs grouped by their env steps, smallest budget first."""
    return [(steps, [r for r in members if r["steps"] == steps]) for steps in sorted({r["steps"] for r in members})]


def _table3_row(algorithm: str, steps: int, members: list[dict], paper: str) -> str:
    return (f"| {algorithm} | {steps} | {spread([greedy_score(r['heldout']) for r in members])} | "
            f"{spread([greedy_score(r['carracing']) for r in members])} | "
            f"{spread([greedy_score(r['eval']) for r in members])} | "
            f"{spread([training_average(r) for r in members])} | "
            + " | ".join(_reach_text(members, s) for s in REACH_SCORES) + f" | {paper} |")


def same_budget(all_runs: list[dict]) -> list[str]:
    """The same agent on both envs after the same decisions, v0's budget: v0's final training average
    against v1's at that step (from v1's own logs), then v1's at its end. Whether v1's lead is the env's
    or its larger budget's."""
    rows = []
    for algorithm in ALGORITHMS:
        v0 = [r for r in all_runs if r["algorithm"] == algorithm and r["tag"] == ""]
        budget = max((r["steps"] for r in v0), default=None)
        v1 = [r for r in all_runs if r["algorithm"] == algorithm and r["tag"] == V1_TAG and budget and r["steps"] >= budget]
        v1 = [r for r in v1 if r["steps"] == min(r["steps"] for r in v1)]  # the budget nearest v0's
        if v0 and v1:
            ends = ", ".join(sorted({f"{r['steps']:,}" for r in v1}))
            rows.append(f"| {algorithm} | {budget:,} | {spread([training_average(r) for r in v0])} | "
                        f"{spread([average_at(r, budget) for r in v1])} | {spread([training_average(r) for r in v1])} "
                        f"({ends}) |")
    if not rows:
        return []
    return ["## The same decisions on both envs", "",
            f"Training averages (last {TRAINING_WINDOW} episodes) after v0's budget of decisions: TileRace-v0's at "
            "its end, TileRace-v1's read from its log at that step; then TileRace-v1's at its own end: "
            f"{SEED_SPREAD}.", "",
            "| agent | decisions | TileRace-v0 | TileRace-v1 at the same decisions | TileRace-v1 at its end (decisions) |",
            "| --- | --- | --- | --- | --- |", *rows, ""]


def _along(all_runs: list[dict], quarters: int = 4) -> list[str]:
    """Each run's training average after each quarter of its budget (TileRace-v1's Table III, v0's, then
    the ablations' and CarRacing-v3's): still rising, or flat?"""
    order = (V1_TAG, "")
    members = sorted(all_runs, key=lambda r: (order.index(r["tag"]) if r["tag"] in order else len(order),
                                              ALGORITHMS.index(r["algorithm"]), r["name"]))
    if not members:
        return []
    marks = [k / quarters for k in range(1, quarters + 1)]
    lines = ["## The training average along the budget", "",
             f"The mean return of the last {TRAINING_WINDOW} training episodes ended by each share of the run's env steps.",
             "", "| run | " + " | ".join(f"{m:.0%}" for m in marks) + " |", "| --- " * (1 + quarters) + "|"]
    for r in members:
        lines.append(f"| {r['name']} | " + " | ".join(f"{average_at(r, round(m * r['steps'])):.1f}" for m in marks) + " |")
    return lines + [""]


def _solved(all_runs: list[dict], tag: str = "") -> list[str]:
    """Paper 003's 900 bar on TileRace (v0's runs, or those tagged `tag`): how many seeds' greedy
    held-out mean reach it."""
    lines = [f"## The {SOLVED} bar on TileRace-{'v1' if tag == V1_TAG else 'v0'}", "",
             f"A score of {SOLVED} needs the whole lap (1000 points of tiles) within 1,000 frames (20 s, the "
             "time penalty then 100). Seeds whose greedy held-out mean reaches it, and their best:", ""]
    for algorithm in ALGORITHMS:
        budgets = _by_budget([r for r in all_runs if r["algorithm"] == algorithm and r["tag"] == tag])
        for steps, members in budgets:
            scores = [s for s in (greedy_score(r["heldout"]) for r in members) if s is not None]
            if scores:
                at = f" at {steps:,} env steps" if len(budgets) > 1 else ""
                lines.append(f"- {algorithm}{at}: {sum(s >= SOLVED for s in scores)} of {len(scores)} seeds (best "
                             f"{max(scores):.1f}, shortfall {max(0.0, SOLVED - max(scores)):.1f})")
    return lines + [""]


def _endings(all_runs: list[dict]) -> list[str]:
    """How each run's greedy episodes on unseen tracks end (`racelab.rollout.ending`), how far along
    the lap and how fast: what stands between a policy and the bar. TileRace's runs on the held-out
    tracks; CarRacing-v3's on its 50 evaluation seeds, with the early stop and over whole episodes."""
    chosen = []
    for r in sorted(all_runs, key=lambda r: r["name"]):
        if r["tag"] == CARRACING_TAG:
            chosen += [(f"{r['name']} ({how})", e) for how, e in _carracing_evaluations(r)]
        elif r["heldout"]:
            chosen.append((r["name"], r["heldout"]))
    rows = []
    for name, evaluation in chosen:
        episodes = evaluation["episodes"]
        if not episodes or not all("ended_by" in e for e in episodes):
            rows.append(f"| {name} | evaluated before episodes recorded how they end | - | - | - | - |")
            continue
        ends = Counter(e["ended_by"] for e in episodes)
        rows.append(f"| {name} | {', '.join(f'{why} {n}' for why, n in ends.most_common())} | "
                    f"{np.mean([e['steps'] for e in episodes]):.0f} | {_mean_text([e['progress'] for e in episodes], 100)} | "
                    f"{_behind_text([e['progress'] for e in episodes])} | {_mean_text([e['top_speed'] for e in episodes])} |")
    if not rows:
        return []
    return ["## How the greedy episodes on unseen tracks end", "",
            "Per run, its greedy episodes on the held-out tracks (CarRacing-v3: its 50 evaluation seeds) by how they "
            "ended (`racelab.rollout.ending`), their mean length in decisions, net progress along the lap at the end, "
            "how many ended behind their start (net progress below 0: the car drove the track backwards, where "
            "tiles count too) and top speed (- where the env does not report it: CarRacing gives neither).", "",
            "| run | ended by (episodes) | decisions | progress (% of the lap) | ended behind the start | top speed (m/s) |",
            "| --- | --- | --- | --- | --- | --- |", *rows, ""]


def _carracing_evaluations(run: dict) -> list[tuple[str, dict]]:
    """A CarRacing-v3 run's greedy evaluations, (how, evaluation): with the early stop it trained with
    (eval.json) and over whole episodes (eval_fullepisodes.json), those recorded."""
    return [(how, e) for how, e in (("early stop", run["eval"]), ("whole episodes", run["full"])) if e]


def _missing(values: list) -> bool:
    """Whether any of `values` is missing (None or NaN: CarRacing reports no progress or speed)."""
    return any(v is None or np.isnan(v) for v in values)


def _mean_text(values: list, scale: float = 1.0) -> str:
    """The mean of `values` times `scale` to one decimal, "-" if any is missing."""
    return "-" if _missing(values) else f"{scale * np.mean(values):.1f}"


def _behind_text(progress: list) -> str:
    """How many of the episodes' final net progress values are below 0, "-" if any is missing."""
    return "-" if _missing(progress) else str(sum(p < 0 for p in progress))


def _ablations(all_runs: list[dict]) -> list[str]:
    """The DQN against each one-choice ablation, on the seeds both have."""
    ablated = [r for r in all_runs if r["tag"] in CHAPTER04_ABLATIONS]
    if not ablated:
        return []
    seeds = sorted({r["record"]["seed"] for r in ablated})
    groups = {"dqn (paper 003's set-up)": [r for r in all_runs if r["algorithm"] == "dqn" and r["tag"] == ""
                                           and r["record"]["seed"] in seeds]}
    groups |= {tag: [r for r in ablated if r["tag"] == tag] for tag in CHAPTER04_ABLATIONS}
    lines = [f"## DQN ablations (seeds {', '.join(map(str, seeds))})", "",
             "Greedy held-out scores as each run's own env scores them, and all with paper 003's early stop (a run "
             "trained without it otherwise pays the time penalty to the 1,000th frame once stuck).", "",
             "| set-up | changed | greedy, held-out tracks | greedy, held-out, with the early stop | "
             "training average (last 100) | episodes |", "| --- | --- | --- | --- | --- | --- |"]
    for tag, members in groups.items():
        if members:
            change, config = CHAPTER04_ABLATIONS.get(tag, ({}, {}))
            changed = ", ".join([f"{k}={v}" for k, v in change.items()] + [" ".join(config_options(config))]).strip(", ") or "-"
            lines.append(f"| {tag} | {changed} | {spread([greedy_score(r['heldout']) for r in members])} | "
                         f"{spread([greedy_score(r['heldout_early_stop']) for r in members])} | "
                         f"{spread([training_average(r) for r in members])} | "
                         f"{', '.join(str(len(r['log'])) for r in members)} |")
    return lines + [""]


def _action_ablation(all_runs: list[dict]) -> list[str]:
    """TileRace-v1's DQN with CarRacing-v3's five actions against the same DQN with full gas, on the
    seeds both have: per seed, then over the seeds (`spread`)."""
    ablated = sorted((r for r in all_runs if r["tag"] == V1_ACTION_TAG), key=lambda r: r["record"]["seed"])
    if not ablated:
        return []
    seeds = [r["record"]["seed"] for r in ablated]
    own = sorted((r for r in all_runs if r["tag"] == V1_TAG and r["algorithm"] == "dqn" and r["record"]["seed"] in seeds),
                 key=lambda r: r["record"]["seed"])
    lines = [f"## TileRace-v1's DQN: CarRacing-v3's actions against full gas (seeds {', '.join(map(str, seeds))})", "",
             "CarRacing-v3's five actions give gas 0.2; `action_table=\"full_gas\"` gives the same five with gas 1.0 "
             f"(TileRace-v0's). Per seed, then {SEED_SPREAD}; laps: held-out episodes "
             "that completed the lap.", "",
             "| actions | greedy, held-out tracks | per seed | laps, held-out | greedy, training-range tracks | "
             f"training average (last {TRAINING_WINDOW}) | per seed |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, members in (("CarRacing-v3's (gas 0.2)", own), ("full gas (gas 1.0)", ablated)):
        if members:
            greedy = [greedy_score(r["heldout"]) for r in members]
            laps = [sum(bool(e.get("completed")) for e in r["heldout"]["episodes"]) if r["heldout"] else None
                    for r in members]
            lines.append(f"| {name} | {spread(greedy)} | {', '.join('-' if g is None else f'{g:.1f}' for g in greedy)} | "
                         f"{', '.join('-' if n is None else str(n) for n in laps)} | "
                         f"{spread([greedy_score(r['eval']) for r in members])} | "
                         f"{spread([training_average(r) for r in members])} | "
                         f"{', '.join(f'{training_average(r):.1f}' for r in members)} |")
    return lines + [""]


def q_along(run: dict, quarters: int = 4) -> list[float]:
    """A DQN run's Q estimate in each quarter of its env steps: the mean over the quarter's training
    episodes of losses.csv's ``q_mean`` (Q_θ(s, a) over the replayed batches of that episode's gradient
    steps; NaN for a quarter without one)."""
    rows = read_csv(run["directory"] / "losses.csv")
    steps = np.array([int(row["env_step"]) for row in rows])
    q = np.array([float(row["q_mean"]) for row in rows])
    edges = np.linspace(0, run["steps"], quarters + 1)
    inside = [(steps > a) & (steps <= b) for a, b in zip(edges[:-1], edges[1:])]
    return [float(q[m].mean()) if m.any() else float("nan") for m in inside]


def _q_along(all_runs: list[dict], quarters: int = 4) -> list[str]:
    """The DQNs' Q estimates along the budget: what the target network (and `notarget` without it) does
    to the bootstrapped values."""
    members = sorted((r for r in all_runs if r["algorithm"] == "dqn" and (r["directory"] / "losses.csv").exists()),
                     key=lambda r: (r["tag"], r["name"]))
    if not members:
        return []
    lines = ["## The DQNs' Q estimates along the budget", "",
             "Mean Q_θ(s, a) over the replayed batches (losses.csv's q_mean), averaged over the training episodes "
             "that ended in each quarter of the run's env steps.", "",
             "| run | " + " | ".join(f"{k}/{quarters}" for k in range(1, quarters + 1)) + " |", "| --- " * (1 + quarters) + "|"]
    lines += [f"| {r['name']} | " + " | ".join(f"{v:.2f}" for v in q_along(r, quarters)) + " |" for r in members]
    return lines + [""]


def _carracing(all_runs: list[dict]) -> list[str]:
    members = [r for r in all_runs if r["tag"] == CARRACING_TAG]
    if not members:
        return []
    frames = {r["record"]["env_kwargs"].get("frame_skip", 3) for r in members}
    lines = ["## The same DQN on Gymnasium's CarRacing-v3", "",
             "Greedy over the 50 evaluation seeds (CarRacing tracks training never drew): with the early stop it "
             "trained with, and over whole episodes (1,000 frames), as the public results are scored. Beside them "
             "with their budgets (a timestep is one env step of that set-up's wrappers; ours are decisions of "
             f"{', '.join(map(str, sorted(frames)))} frames).", "",
             "| agent | env | score | budget | evaluation |", "| --- | --- | --- | --- | --- |"]
    for r in sorted(members, key=lambda r: r["record"]["seed"]):
        for how, evaluation in _carracing_evaluations(r):
            lines.append(f"| racelab DQN seed {r['record']['seed']} (greedy, {how}) | CarRacing-v3 | "
                         f"{greedy_score(evaluation):.1f} ± {np.std(evaluation['returns']):.1f} | {r['steps']} env "
                         f"steps, {len(r['log'])} episodes | {len(evaluation['returns'])} episodes |")
        lines.append(f"| racelab DQN seed {r['record']['seed']} (last {TRAINING_WINDOW} training episodes) | "
                     f"CarRacing-v3 | {training_average(r):.1f} | {r['steps']} env steps | - |")
    for steps, budget in _by_budget(members):  # over the seeds, a row per budget
        for how, key in (("early stop", "eval"), ("whole episodes", "full")):
            lines.append(f"| racelab DQN, {len(budget)} seeds (greedy, {how}) | CarRacing-v3 | "
                         f"{spread([greedy_score(r[key]) for r in budget])} | {steps} env steps | "
                         f"{CARRACING_EVAL_EPISODES} episodes a seed |")
        lines.append(f"| racelab DQN, {len(budget)} seeds (last {TRAINING_WINDOW} training episodes) | CarRacing-v3 | "
                     f"{spread([training_average(r) for r in budget])} | {steps} env steps | - |")
    lines += [f"| {who} | {env} | {score} | {budget} | {evaluation} |" for who, env, score, budget, evaluation in
              PUBLIC_CARRACING]
    return lines + ["", f"A seed's score: the mean ± std of its episodes; over seeds: {SEED_SPREAD}.", ""]


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------
def figures(out: str | Path) -> dict[str, Path]:
    """Draw the chapter's figures into ``out``; returns {name: path} of those drawn."""
    out = Path(out)
    all_runs = runs()
    paths = {name: out / file for name, file in FIGURES.items()}
    for tag, suffix in ((V1_TAG, ""), ("", "_v0")):
        members = [r for r in all_runs if r["tag"] == tag]
        if members:
            plot_table3(members, paths["table3" + suffix], ENV_NAMES[tag])
            _plot_curves(members, paths["curves" + suffix], f"Table III's agents on {ENV_NAMES[tag]}")
    main = [r for r in all_runs if r["tag"] == ""]
    ablated = [r for r in all_runs if r["tag"] in CHAPTER04_ABLATIONS]
    if ablated:
        seeds = {r["record"]["seed"] for r in ablated}
        _plot_curves(ablated + [r for r in main if r["algorithm"] == "dqn" and r["record"]["seed"] in seeds],
                     paths["ablations"], "DQN and its ablations", by="tag")
    _plot_curves([r for r in all_runs if r["tag"] == CARRACING_TAG], paths["carracing"],
                 "DQN on Gymnasium's CarRacing-v3", by="tag")
    return {k: v for k, v in paths.items() if v.exists()}


def plot_table3(main: list[dict], path: Path | None = None, env_name: str = "TileRace-v1"):
    """Table III as a figure: per agent, at its largest budget, each seed's greedy held-out score (dots)
    and training average (crosses), their means (bars), the paper's score (a dash) and the 900 bar, on
    the env ``env_name`` the runs ``main`` trained on. Returns the figure when ``path`` is None (the notebook shows it)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    budgets = {}
    for i, algorithm in enumerate(ALGORITHMS):
        members = _by_budget([r for r in main if r["algorithm"] == algorithm])
        budgets[algorithm], members = members[-1] if members else (None, [])  # its largest budget
        greedy = [s for s in (greedy_score(r["heldout"]) for r in members) if s is not None]
        training = [training_average(r) for r in members]
        if greedy:
            ax.bar(i - 0.18, np.mean(greedy), 0.34, color="C0", alpha=0.5, label="greedy, held-out tracks" if i == 0 else None)
            ax.plot([i - 0.18] * len(greedy), greedy, "o", color="C0")
        if training:
            ax.bar(i + 0.18, np.mean(training), 0.34, color="C1", alpha=0.5,
                   label=f"training, last {TRAINING_WINDOW} episodes" if i == 0 else None)
            ax.plot([i + 0.18] * len(training), training, "x", color="C1")
        ax.hlines(PAPER_TABLE3[algorithm][0], i - 0.4, i + 0.4, colors="k", label="paper 003" if i == 0 else None)
    ax.axhline(SOLVED, color="k", ls=":", lw=1, label=f"{SOLVED}: a lap within 20 s")
    ax.set_xticks(range(len(ALGORITHMS)), [a.upper() for a in ALGORITHMS])
    ax.set_ylabel("score (TileRace's tiles − 0.1 per frame)")
    shown = ", ".join(f"{a.upper()} {steps:,}" for a, steps in budgets.items() if steps)
    ax.set_title(f"Table III analog on {env_name}: one point per seed\n(decisions per run: {shown})", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    if path is None:
        return fig
    save_figure(fig, path)


def _plot_curves(chosen: list[dict], path: Path, title: str, by: str = "algorithm") -> None:
    """Each run's training score, the mean of the last 100 episodes, against env steps; a colour per
    ``by`` (algorithm or tag)."""
    import matplotlib.pyplot as plt

    if not chosen:
        return
    fig, ax = plt.subplots(figsize=(8, 4))
    plot_groups(ax, chosen, by, "dqn", TRAINING_WINDOW)
    ax.axhline(SOLVED, color="k", ls=":", lw=1)
    ax.set_title(f"{title}: training score, mean of the last {TRAINING_WINDOW} episodes")
    ax.legend(fontsize=8)
    save_figure(fig, path)
