"""Curriculum learning (paper 002, chapter 05): one PPO agent trained through a sequence of stages on
``racelab/DeepRacer-v1`` (or v0), each stage starting from the agent the one before left.

A `Stage` is a name, its env settings (track, spawn fixed or random, lap direction, mode) and its
rule for advancing. Paper 002 (§4) trains "for a total of 20,000 simulation steps, distributed
across the curriculum stages, advancing based on performance convergence". Here, concretely:

- **converged**: a stage ends as soon as at least ``window`` of its episodes have ended and at least
  ``advance_laps`` of the last ``window`` completed a lap (default: 8 of the last 10);
- **budget spent**: otherwise it ends when its budget is spent. Stage k may use what is left of the
  run's total, split over the stages still to train (k included) in proportion to their ``share``
  (`stage_budget`): the steps a converged stage did not use go to the stages after it, the last
  stage uses all that is left, and the run trains exactly the steps asked for (each stage's
  rounded up to a multiple of ``num_envs``). The last stage has no convergence rule: there is
  nowhere to advance to.

A stage that converges stops at the end of the episode that converged it; the transitions of the
rollout in progress (fewer than ``rollout_steps``) count as spent but are not learned from.

`CURRICULA`, by name:

- ``paper``: paper 002's. A fixed start on reinvent2019_wide; random starts there; random starts
  and random lap directions on reinvent2019_track, then on new_york (its "progressively harder
  tracks"); all in time trial.
- ``none``: the no-curriculum baseline: the paper curriculum's final stage (new_york, random start,
  random direction, time trial) for the whole budget. It trains on the distribution the curriculum
  ends on, for the same steps, so the two differ only in what the agent saw first (whether starting
  easy helps), not in the final task or the budget.
- ``hazards``: paper 002's future work (§7.1: obstacles and other cars in the curriculum): the paper
  curriculum, then its final stage with six static obstacles, then with three bots. Within the same
  total its time-trial stages get 4/6 of the budget, not all of it.

Every stage trains paper 002's set-up, `TRAINING_ENV` (its three discrete actions, Table 1), with
the user's env arguments over it (they may not set what a stage sets). Paper 002's "moderate domain
randomization" of the start speed and heading is not modelled: a stage sets only the spawn.

Seeds: stage k trains with `stage_seed` (seed, k); its episodes and updates depend only on that and
on the agent it starts from (network and Adam state), which is always loaded from the previous
stage's checkpoint, in a fresh run as in a resumed one.

Run directory: `racelab.experiments.training`'s (``model.pt``, ``model.json``, ``log.csv``,
``losses.csv``; ``in_progress/`` while it runs), and

- ``curriculum.json``: the stage switches: each finished stage in order, with its settings, first
  and last env step of the run, budget, episodes, laps, why it ended, wall time and checkpoint;
- ``stageK_NAME.pt``: the agent at the end of stage K (from 1). Its metadata's ``env_kwargs`` are
  the evaluation set-up, the stage's track and mode from DeepRacer's own start line, driven
  forwards (``racelab evaluate --checkpoint P`` drives that; ``--track`` and ``--env-kwargs``
  change it); the stage's own spawn and direction are under ``stage``. ``model.pt`` is the last
  stage's agent;
- ``log.csv`` and ``losses.csv``: every stage's rows in order, ``env_step``, ``episode`` and
  ``wall_s`` counted from the run's start; ``tensorboard/``: the same rows as TensorBoard events
  (while a stage trains, its curves are in its folder under ``in_progress/``).

Crash safety: in ``in_progress/`` each stage has its own folder (its logs and PPO's resume file,
written every ``resume_every`` env steps); ``curriculum.json`` marks a stage finished only after its
checkpoint is written. The same command again skips the finished stages and resumes the stage in
progress from its resume file: bit for bit the run that was never stopped.
"""
from __future__ import annotations

import csv
import io
import json
import math
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import gymnasium as gym
import numpy as np

from racelab.atomic import remove_temporaries, write_json, write_text
from racelab.events import EVENTS_DIR, Events
from racelab.experiments.provenance import git_commit, provenance
from racelab.experiments.records import read_csv
from racelab.experiments.records import IN_PROGRESS, RUN_FILE
from racelab.experiments.training import (RESUME_EVERY, RESUME_FILE, agent_config,
                                          check_recorded_env_kwargs, check_run_directory, commit, in_progress_config,
                                          run_config)

ENV_ID = "racelab/DeepRacer-v1"  # v0 too (`ENV_IDS`): the same set-up without the "reversed" episode end
ENV_IDS = (ENV_ID, "racelab/DeepRacer-v0")
TRAINING_ENV = {"discrete_actions": True}  # paper 002 Table 1's three actions
STAGE_SETTINGS = ("track", "spawn", "direction", "mode")
CURRICULUM_FILE = "curriculum.json"


@dataclass(frozen=True)
class Stage:
    """One stage: its env settings and its rule for advancing (see the module docstring).

    ``spawn``: "start" (the start line) or "random"; ``direction``: "forward", "reverse" or "random"
    (drawn each episode); ``mode``: "time_trial", "obstacles" or "head_to_bot". ``share``: its weight
    in the split of the budget. It advances once ``advance_laps`` of its last ``window`` episodes
    lapped (None: only when its budget is spent)."""

    name: str
    track: str
    spawn: str = "start"
    direction: str = "forward"
    mode: str = "time_trial"
    share: float = 1.0
    advance_laps: float | None = 0.8
    window: int = 10

    def settings(self) -> dict:
        """The env arguments the stage trains with."""
        return {"track": self.track, "spawn": self.spawn, "direction": self.direction, "mode": self.mode}

    def converged(self, laps: list[int]) -> bool:
        """Whether episodes with these lap flags (1: lapped, oldest first) end the stage."""
        return stage_converged(laps, self.advance_laps, self.window)


def stage_converged(laps: list[int], advance_laps: float | None, window: int) -> bool:
    """The convergence rule: at least ``window`` episodes have ended and at least a share
    ``advance_laps`` of the last ``window`` lapped (``laps``: 1 lapped, 0 not, oldest first);
    never when ``advance_laps`` is None (a stage that ends only on its budget)."""
    recent = laps[-window:]
    return advance_laps is not None and len(recent) == window and sum(recent) / window >= advance_laps


WIDE, TRACK, NEW_YORK = "reinvent2019_wide", "reinvent2019_track", "new_york"
FINAL = Stage("new_york_random_direction", NEW_YORK, spawn="random", direction="random")
PAPER = (Stage("wide_fixed_start", WIDE),
         Stage("wide_random_start", WIDE, spawn="random"),
         Stage("track_random_direction", TRACK, spawn="random", direction="random"),
         FINAL)
CURRICULA: dict[str, tuple[Stage, ...]] = {
    "paper": PAPER,
    "none": (FINAL,),
    "hazards": PAPER + (replace(FINAL, name="new_york_obstacles", mode="obstacles"),
                        replace(FINAL, name="new_york_head_to_bot", mode="head_to_bot")),
}


def curriculum_stages(name: str) -> tuple[Stage, ...]:
    if name not in CURRICULA:
        raise ValueError(f"unknown curriculum {name!r}; known: {', '.join(CURRICULA)}")
    return CURRICULA[name]


def stage_budget(total: int, used: int, shares: list[float]) -> int:
    """Env steps the first of the stages still to train (their ``shares``, its own first) may use:
    what is left of ``total`` after ``used``, split in proportion to the shares (the last stage: all)."""
    left = max(total - used, 0)
    return left if len(shares) == 1 else round(left * shares[0] / sum(shares))


def stage_seed(seed: int, k: int) -> int:
    """Stage k's training seed: its own stream of the run's seed (seeds 0 and 1 share no stage)."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1)[0] % (2**31 - 1))


def checkpoint_name(k: int, stage: Stage) -> str:
    return f"stage{k + 1}_{stage.name}.pt"


def stage_env_kwargs(stage: Stage, env_kwargs: dict | None) -> dict:
    """What stage trains on: `TRAINING_ENV`, the user's env arguments, the stage's settings."""
    return {**TRAINING_ENV, **(env_kwargs or {}), **stage.settings()}


def evaluation_env_kwargs(stage: Stage, env_kwargs: dict | None) -> dict:
    """What a stage's checkpoint is evaluated on by default: its track and mode, DeepRacer's start
    line, forwards."""
    return {**TRAINING_ENV, **(env_kwargs or {}), "track": stage.track, "mode": stage.mode}


def check_setup(algorithm: str, env_id: str, env_kwargs: dict | None) -> None:
    if algorithm != "ppo":
        raise ValueError(f"the curricula train PPO (paper 002's agent), not {algorithm!r}: give train ppo")
    if env_id not in ENV_IDS:
        raise ValueError(f"the curricula are paper 002's, on {' or '.join(ENV_IDS)}: give --env {ENV_ID}, "
                         f"not {env_id}")
    named = sorted(set(env_kwargs or {}) & set(STAGE_SETTINGS))
    if named:
        raise ValueError(f"--env-kwargs names {', '.join(named)}: with --curriculum the stages set "
                         f"{', '.join(STAGE_SETTINGS)}; leave them out")


# ----------------------------------------------------------------------------------------------
# A run
# ----------------------------------------------------------------------------------------------
def train_curriculum_run(curriculum: str, steps: int, seed: int, out: str | Path, algorithm: str = "ppo",
                         env_id: str = ENV_ID, progress: bool = True, replace: bool = False,
                         resume_every: int = RESUME_EVERY, env_kwargs: dict | None = None, **config) -> dict:
    """Train ``curriculum`` for ``steps`` env steps into ``out`` (see the module docstring); returns
    the model.json record. ``config``: `PPOConfig` fields. Running it again continues a run cut short."""
    git_commit()  # the code this process runs (`provenance.git_commit`)
    stages = curriculum_stages(curriculum)
    check_setup(algorithm, env_id, env_kwargs)
    ppo_config = agent_config(algorithm, config)
    out = Path(out)
    wanted = {**run_config(algorithm, env_id, stages[-1].track, steps, seed, None, env_kwargs, **config),
              "curriculum": curriculum}
    check_run_directory(out, wanted, replace)
    partial = out / IN_PROGRESS
    checkpoints = tuple(checkpoint_name(k, s) for k, s in enumerate(stages))
    if in_progress_config(out) not in (None, wanted):  # replaced, or stopped before it saved anything
        shutil.rmtree(partial)
    if (partial / "model.json").exists():  # trained; the commit was cut short
        return commit(out, checkpoints + (CURRICULUM_FILE,))
    for stage in stages:  # a bad argument fails here, before the run directory is written
        check_recorded_env_kwargs("--env-kwargs", stage_env_kwargs(stage, env_kwargs), "--env-kwargs", env_id)
        gym.make(env_id, **stage_env_kwargs(stage, env_kwargs)).close()
    partial.mkdir(parents=True, exist_ok=True)
    for directory in (out, partial):
        remove_temporaries(directory)
    write_json(partial / RUN_FILE, wanted)
    finished = finished_stages(partial)
    base = {"algorithm": algorithm, "env_id": env_id, "seed": seed, "curriculum": curriculum}
    for k in range(len(finished), len(stages)):
        record = train_stage(k, stages, steps, finished, partial, base, ppo_config, env_kwargs, progress,
                             resume_every)
        finished.append(record)
        write_json(partial / CURRICULUM_FILE, {"curriculum": curriculum, "steps": steps, "seed": seed,
                                               "stages": finished})
        (partial / stage_folder(k) / RESUME_FILE).unlink(missing_ok=True)
    history = join_logs(partial, finished)
    record = final_record(curriculum, steps, seed, out, stages, finished, history, base, env_kwargs, config, wanted)
    load_stage_agent(partial, finished).save(partial / "model.pt", metadata=record, evaluation_only=True)
    write_json(partial / "model.json", record)
    return commit(out, checkpoints + (CURRICULUM_FILE,))


def stage_folder(k: int) -> str:
    return f"stage{k + 1}"


def finished_stages(partial: Path) -> list[dict]:
    """The stages a run in progress has finished (its curriculum.json), in order."""
    path = partial / CURRICULUM_FILE
    return json.loads(path.read_text())["stages"] if path.exists() else []


def load_stage_agent(partial: Path, finished: list[dict]):
    """The agent the last finished stage left (None before the first)."""
    from racelab.agents.ppo import PPO

    return PPO.load(partial / finished[-1]["checkpoint"]) if finished else None


def train_stage(k: int, stages: tuple[Stage, ...], total: int, finished: list[dict], partial: Path, base: dict,
                ppo_config, env_kwargs: dict | None, progress: bool, resume_every: int) -> dict:
    """Train stage k from the agent of stage k - 1 until it converges or spends its budget; save its
    checkpoint; return its record (the stage switch)."""
    from racelab.agents import ppo

    stage, last = stages[k], k == len(stages) - 1
    start = finished[-1]["end_step"] if finished else 0
    budget = stage_budget(total, start, [s.share for s in stages[k:]])
    agent = load_stage_agent(partial, finished)
    folder = partial / stage_folder(k)
    folder.mkdir(exist_ok=True)
    # The rule's state, saved in and restored from the resume file with the training state.
    state = {"laps": [], "converged_at": None, "wall_s": 0.0}
    clock = {"start": time.perf_counter(), "last_row": None}

    def advance(agent, row) -> bool:
        state["laps"] = (state["laps"] + [int(row["lap_completed"] == 1)])[-stage.window:]
        state["wall_s"], clock["last_row"] = row["wall_s"], time.perf_counter()
        if not last and stage.converged(state["laps"]):
            state["converged_at"] = row["env_step"]
        return state["converged_at"] is not None

    kwargs = stage_env_kwargs(stage, env_kwargs)
    agent, history = ppo.train(lambda: gym.make(base["env_id"], **kwargs), ppo_config if agent is None else None,
                               total_steps=budget, seed=stage_seed(base["seed"], k), log_csv=folder / "log.csv",
                               progress=progress, callback=advance, resume_file=folder / RESUME_FILE,
                               resume_every=resume_every, resume_extra=state, agent=agent)
    n = agent.config.num_envs
    used = state["converged_at"] if state["converged_at"] is not None else math.ceil(budget / n) * n
    wall = state["wall_s"] + time.perf_counter() - (clock["last_row"] or clock["start"])
    record = {"stage": k + 1, "name": stage.name, "settings": stage.settings(), "seed": stage_seed(base["seed"], k),
              "start_step": start, "end_step": start + used, "budget": budget, "episodes": len(history),
              "laps": sum(int(row["lap_completed"] == 1) for row in history),
              "ended": "converged" if state["converged_at"] is not None else "budget",
              "why": switch_reason(stage, state["laps"], state["converged_at"] is not None, budget, last),
              "wall_s": round(wall, 1), "checkpoint": checkpoint_name(k, stage),
              "rule": {"share": stage.share, "advance_laps": stage.advance_laps, "window": stage.window}}
    meta = {**base, "env_kwargs": evaluation_env_kwargs(stage, env_kwargs), "stage": record}
    agent.save(partial / record["checkpoint"], metadata=meta)
    return record


def switch_reason(stage: Stage, laps: list[int], converged: bool, budget: int, last: bool) -> str:
    """Why the stage ended, in words."""
    recent = f"{sum(laps[-stage.window:])} of its last {min(len(laps), stage.window)} episodes lapped"
    if converged:
        return f"converged: {recent} (rule: at least {stage.advance_laps:.0%} of {stage.window})"
    return f"{'the run' if last else 'its'} budget of {budget} steps was spent: {recent}"


def join_logs(partial: Path, finished: list[dict]) -> list[dict]:
    """Every stage's log.csv and losses.csv into one of each in ``partial``, env steps, episodes and
    wall time counted from the run's start; returns the joined episode rows."""
    episodes, losses, wall = [], [], 0.0
    for record in finished:
        folder, before = partial / stage_folder(record["stage"] - 1), len(episodes)
        for row in read_csv(folder / "log.csv"):
            row.update(env_step=int(row["env_step"]) + record["start_step"], episode=int(row["episode"]) + before,
                       wall_s=round(float(row["wall_s"]) + wall, 3))
            episodes.append(row)
        for row in read_csv(folder / "losses.csv"):
            losses.append({**row, "env_step": int(row["env_step"]) + record["start_step"]})
        wall += record["wall_s"]
    for name, rows in (("log.csv", episodes), ("losses.csv", losses)):
        columns = next(csv.reader(open(partial / stage_folder(0) / name)))
        text = io.StringIO()
        writer = csv.DictWriter(text, columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        write_text(partial / name, text.getvalue())
    events = Events(partial / EVENTS_DIR, fresh=True)  # the whole run's curves, as the joined logs give them
    for group, rows in (("episode", episodes), ("loss", losses)):
        for row in rows:
            events.add(group, row)
    events.close()
    return episodes


def final_record(curriculum: str, steps: int, seed: int, out: Path, stages: tuple[Stage, ...], finished: list[dict],
                 history: list[dict], base: dict, env_kwargs: dict | None, config: dict, wanted: dict) -> dict:
    """model.json: the run's provenance, the last stage's evaluation set-up and the stage switches."""
    wall = sum(r["wall_s"] for r in finished)
    trained = finished[-1]["end_step"]
    call = (f"racelab.experiments.curriculum.train_curriculum_run({curriculum!r}, steps={steps}, seed={seed}, "
            f"out={str(out)!r}" + (f", env_kwargs={env_kwargs!r}" if env_kwargs else "")
            + "".join(f", {k}={v!r}" for k, v in config.items()) + ")")
    return provenance(wall, call=call, **base, env_kwargs=evaluation_env_kwargs(stages[-1], env_kwargs), steps=trained,
                      fastest_training_lap=None, env_steps_per_s=round(trained / wall, 1) if wall else None,
                      episodes=len(history),
                      first_lap_step=next((int(r["env_step"]) for r in history if r["lap_completed"] == "1"), None),
                      stages=finished, run=wanted)
