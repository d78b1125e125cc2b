"""`python -m racelab sweep` and `report`: run an experiment's grid of training runs, resumably.

Each run trains with `python -m racelab train` in its own process (one torch thread; on 2 cores
two runs at a time is fastest), then evaluates over 20 episodes its best model (``best.pt``, the
checkpoint at its fastest training lap, into ``eval_best.json``; paper 000 reports each algorithm's
best model) and its final model (``model.pt``, into ``eval.json``, written last). A run whose
directory under ``data/runs/EXPERIMENT/`` already holds ``eval.json`` is skipped, so a sweep can
be stopped, resumed, or split over machines (give each machine ``--only`` a part of the grid and
copy the run directories back). With ``--backend ray`` the runs go to a Ray cluster instead, one task
of one CPU each: the cluster ``ray.init`` finds (``RAY_ADDRESS``), else a local one on this machine.

Crash safety: a run cut short (even by ``kill -9`` of the sweep) continues from its last resume
checkpoint when the sweep is started again (`racelab.experiments.training`), and every file is
written atomically. The sweep's children run in their own process group and die with the sweep:
on Linux the kernel kills them when the sweep dies, however it dies (``PR_SET_PDEATHSIG``), and an
interrupted sweep (Ctrl-C, SIGTERM, an error) kills them itself. A run's budget is part of its
name when it is not the experiment's (``sac_monza_s0_3000steps``), so another budget is another
run; a directory recording another configuration is refused unless ``--replace``.
"""
from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor, as_completed
import dataclasses
from dataclasses import dataclass
from pathlib import Path


from tqdm.auto import tqdm

from racelab.atomic import remove_temporaries, write_text
from racelab.envs.rewards import PRESETS as REWARD_PRESETS
from racelab.experiments.demos import ENV_ID
from racelab.experiments import records
from racelab.paths import REPO_DIR

# Networks and batch scaled to a 2-core CPU (paper 000: [2048, 2048, 1024, 512], batch 1024, on a GPU).
NETWORK = ("--hidden", "64", "64", "--batch", "64")
TRAIN_OPTIONS: tuple[str, ...] = ()  # any further `racelab train` options for every run
EVAL_EPISODES = 20
# The evaluation file of each checkpoint a run directory holds (in its own env and on its own track).
EVALUATION_FILES = {"best.pt": "eval_best.json", "model.pt": "eval.json"}


@dataclass(frozen=True)
class Run:
    algorithm: str
    track: str
    seed: int
    steps: int
    lam: float | None = None  # sac_lambda's λ when it differs from the default
    default_steps: int | None = None  # the experiment's budget; another budget is named in `name`
    env_id: str = ENV_ID
    env_kwargs: str = ""  # JSON of the env arguments beyond the track (`train --env-kwargs`), "" for none
    options: tuple[str, ...] = NETWORK  # `racelab train` options: the agent's network and hyper-parameters
    tag: str = ""  # names a variant of the algorithm's set-up, e.g. "paper"
    cross_tracks: tuple[str, ...] = ()  # also evaluate model.pt on each of these (eval_on_TRACK.json)
    eval_episodes: int = EVAL_EPISODES
    # also evaluate model.pt under other env arguments: (name, JSON), into eval_NAME.json
    other_settings: tuple[tuple[str, str], ...] = ()
    # also evaluate model.pt on a track under other env arguments: (track, name, JSON), into eval_NAME_on_TRACK.json
    cross_settings: tuple[tuple[str, str, str], ...] = ()
    curriculum: str = ""  # train through this curriculum's stages (`train --curriculum`; they name the tracks)
    distinct_tracks: bool = False  # evaluate on generated tracks drawn without replacement (`evaluate --distinct-tracks`)

    @property
    def name(self) -> str:
        budget = "" if self.default_steps in (None, self.steps) else f"_{self.steps}steps"
        place = "" if self.curriculum else f"_{self.track}"  # a curriculum's stages name their tracks
        return (f"{self.algorithm}{'_' + self.tag if self.tag else ''}{place}_s{self.seed}"
                + ("" if self.lam is None else f"_lam{self.lam:g}") + budget)

    @property
    def identity(self) -> dict:
        """The fields of `racelab.experiments.training.run_config` the sweep decides."""
        extra = {"env_kwargs": json.loads(self.env_kwargs)} if self.env_kwargs else {}
        if self.curriculum:
            extra["curriculum"] = self.curriculum
        return {"algorithm": self.algorithm, "env_id": self.env_id, "track": self.track, "steps": self.steps,
                "seed": self.seed, **extra}

    @property
    def evaluations(self) -> list[tuple[str, str, str | None, str | None]]:
        """(checkpoint, evaluation file, track or None for the run's own, env arguments JSON or None):
        the best model, the final model on each cross track and in each other setting, and eval.json
        last, as it marks the run recorded."""
        return ([("best.pt", EVALUATION_FILES["best.pt"], None, None)]
                + [("model.pt", f"eval_on_{t}.json", t, None) for t in self.cross_tracks]
                + [("model.pt", f"eval_{name}.json", None, kwargs) for name, kwargs in self.other_settings]
                + [("model.pt", f"eval_{name}_on_{t}.json", t, kwargs) for t, name, kwargs in self.cross_settings]
                + [("model.pt", EVALUATION_FILES["model.pt"], None, None)])


# The seeds of a headline result: a row of a chapter's main table rests on
# `racelab.experiments.stats.MIN_SEEDS_HEADLINE` runs (not imported here: rliable takes a second to load).
HEADLINE_SEEDS = (0, 1, 2, 3, 4)
CHAPTER08_STEPS = 100_000
PAPER000_TRACKS = ("silverstone1967", "monza")
CHAPTER08_HEADLINE = ("sac_lambda", "sacfd")  # the must-show's pair: five seeds each
CHAPTER08_OTHERS = ("sac", "sacbc", "sac_d")  # three seeds each
# SAC(λ)'s suspected causes (issue 32), one change each over chapter 08's set-up, on Silverstone 1967
# with seeds 0-2: the discriminator's observations standardised, its log π input bounded, the
# non-negative PU risk (Kiryo et al.), a discriminator the actor's size, paper 000's update schedule
# (300 updates every 2,000 env steps, a discriminator step every third) and a discount that keeps
# the lap's reward (γ^500 = 0.0066 at 0.99 over a 20 s lap at 25 Hz, 0.61 at 0.999; paper 000: 1.0).
CHAPTER08_ABLATIONS = {"discnorm": ("--disc-normalize",), "logpbound": ("--disc-logp", "bounded"),
                       "nnpu": ("--pu-nonnegative",), "disc64": ("--disc-hidden", "64", "64"),
                       "schedule": ("--update-every", "2000", "--gradient-steps", "300", "--disc-every", "3"),
                       "gamma999": ("--gamma", "0.999")}
ABLATION_SEEDS = (0, 1, 2)


def chapter08(steps: int = CHAPTER08_STEPS) -> list[Run]:
    """Paper 000's comparison scaled to a CPU: SAC(λ) and SACfD x two tracks x five seeds, SAC, SACBC and
    SAC-d x three seeds, SAC(λ)'s ablations (`CHAPTER08_ABLATIONS`, Silverstone 1967, three seeds) and
    a λ sweep (seed 0)."""
    # Seed by seed, so a sweep cut short still has the headline pair on both tracks: its seeds 0-2, the
    # ablations on the same seeds (the comparison they make), the pair's seeds 3 and 4, the others.
    def run(algorithm, track, seed, **extra):
        return Run(algorithm, track, seed, steps, default_steps=CHAPTER08_STEPS, **extra)
    headline = [run(a, t, s) for s in HEADLINE_SEEDS for t in PAPER000_TRACKS for a in CHAPTER08_HEADLINE]
    first = [r for r in headline if r.seed in ABLATION_SEEDS]
    runs = first + [run("sac_lambda", "silverstone1967", s, tag=tag, options=NETWORK + change)
                    for s in ABLATION_SEEDS for tag, change in CHAPTER08_ABLATIONS.items()]
    runs += [r for r in headline if r not in first]
    runs += [run(a, t, s) for s in ABLATION_SEEDS for t in PAPER000_TRACKS for a in CHAPTER08_OTHERS]
    runs += [Run("sac_lambda", "silverstone1967", 0, steps, lam, CHAPTER08_STEPS) for lam in (0.0, 0.01, 1.0, 20.0)]
    return runs


CHAPTER06_STEPS = 150_000
COLLAPSE_STEPS = 40_000
ABLATION_STEPS = 60_000
GENERATED_STEPS = 300_000
GENERATED_ID = "racelab/F1TenthGenerated-v0"
HELD_OUT_TRACKS = json.dumps({"track_seeds": [0, 1000]})  # generated tracks the many-track agent never saw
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
TD3_OPTIONS = ("--hidden", "64", "64", "--batch", "64", "--learning-starts", "10000")
# Paper 001's set-up with SB3's TD3 defaults: the raw 1080 ranges in metres, 100 Hz control, the start
# line, its reward, learning rates 1e-3, 100 warm-up steps and no exploration noise (SB3 adds none).
PAPER001_ENV = {"spawn": "start", "reward": "progress"}
PAPER001_OPTIONS = ("--hidden", "64", "64", "--batch", "64", "--lr-actor", "1e-3", "--lr-critic", "1e-3",
                    "--learning-starts", "100", "--exploration-noise", "0")
# The [1, 1] collapse study on Austria, all with paper 001's car (no speed limit): chapter 06's
# preprocessing with the crash penalty (the fix), without it (also with a penalty that keeps the
# actor's tanh out of saturation), paper 001's set-up, and paper 001's set-up with the crash penalty.
CHAPTER06_VARIANTS = {"fix": (UNLIMITED_ENV, TD3_OPTIONS),
                      "nocrash": ({**LIDAR_PREPROCESSING, "reward": "progress"}, TD3_OPTIONS),
                      "nocrashtanh": ({**LIDAR_PREPROCESSING, "reward": "progress"},
                                      (*TD3_OPTIONS, "--preactivation-penalty", "1", "--preactivation-free", "2")),
                      "paper": (PAPER001_ENV, PAPER001_OPTIONS),
                      "papercrash": ({**PAPER001_ENV, "reward": "progress_crash"}, PAPER001_OPTIONS)}
# The ablations on Columbia: chapter 06's set-up with one choice undone each, the preprocessing's, and
# the reward's standstill penalty, paper 001's answer to agents that stood still rather than crash
# (its 7.7.1); without it, standing out the episode costs about what a crash does.
CHAPTER06_ABLATIONS = {"rawbeams": {"lidar_pool": 1}, "metres": {"lidar_normalize": False},
                       "onescan": {"frame_stack": 1}, "100hz": {"action_repeat": 1},
                       "nostill": {"reward": {term: weight for term, weight in REWARD_PRESETS["progress_crash"].items()
                                              if term != "standstill"}}}


def chapter06(steps: int = CHAPTER06_STEPS) -> list[Run]:
    """Paper 001's TD3 study on a CPU: TD3 on each of the four tracks x five seeds at 3 m/s
    (`SLOW_ENV`), each evaluated on all four (5 episodes); the same at 5 m/s (`CHAPTER06_ENV`, two seeds:
    a third was dropped for CPU time once seeds 0 and 1 showed the limit's effect) and without the
    speed limit (seed 0); one TD3 on a new generated
    track every episode, evaluated zero-shot on the four paper tracks and on held-out generated
    tracks; the [1, 1] collapse study on Austria (2 seeds, `COLLAPSE_STEPS`); and the preprocessing
    ablations on Columbia (2 seeds, `ABLATION_STEPS`)."""
    common = dict(env_id=F1TENTH_ID, cross_tracks=PAPER001_TRACKS, eval_episodes=5)
    main = [Run("td3", t, s, steps, env_kwargs=json.dumps(CHAPTER06_ENV), options=TD3_OPTIONS,
                default_steps=CHAPTER06_STEPS, **common) for s in (0, 1) for t in PAPER001_TRACKS]
    unlimited = [Run("td3", t, 0, steps, env_kwargs=json.dumps(UNLIMITED_ENV), options=TD3_OPTIONS, tag="nolimit",
                     default_steps=CHAPTER06_STEPS, **common) for t in PAPER001_TRACKS]
    collapse = [Run("td3", "austria", s, COLLAPSE_STEPS, env_kwargs=json.dumps(kwargs), options=options, tag=tag,
                    default_steps=COLLAPSE_STEPS, **common)
                for s in (0, 1) for tag, (kwargs, options) in CHAPTER06_VARIANTS.items()]
    ablations = [Run("td3", "columbia", s, ABLATION_STEPS, env_kwargs=json.dumps({**CHAPTER06_ENV, **change}),
                     options=TD3_OPTIONS, tag=tag, default_steps=ABLATION_STEPS, **common)
                 for s in (0, 1) for tag, change in CHAPTER06_ABLATIONS.items()]
    many = Run("td3", "generated", 0, GENERATED_STEPS, env_id=GENERATED_ID, env_kwargs=json.dumps(CHAPTER06_ENV),
               options=TD3_OPTIONS, default_steps=GENERATED_STEPS, cross_tracks=PAPER001_TRACKS, eval_episodes=5,
               other_settings=(("heldout", HELD_OUT_TRACKS),))
    slow = [Run("td3", t, s, SLOW_STEPS, env_kwargs=json.dumps(SLOW_ENV), options=TD3_OPTIONS, tag=SLOW_TAG,
                default_steps=SLOW_STEPS, **common) for s in HEADLINE_SEEDS for t in PAPER001_TRACKS]
    # In the order they were recorded or are to run: seed 0 of every track, the collapse study, seed 1,
    # the many-track agent, the 3 m/s runs seed by seed and the ablations (the unlimited runs were
    # recorded first, before the limit).
    return main[:4] + collapse + main[4:] + [many] + slow + ablations + unlimited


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
PAPER002_GRID = tuple((t, m, json.dumps({"mode": m, "spawn": "random"})) for m in PAPER002_MODES for t in PAPER002_TRACKS)


# PPO's one change from paper 002's set-up (issue 31's ablation, `racelab.experiments.chapter05`): rewards
# scaled by 0.02 for learning, so that a discounted return (about 0.5 a step over the 1 / (1 - gamma) = 100
# steps gamma looks ahead) is about 1. Unscaled, the value loss's gradient on Table 2's shared encoder is
# 13 to 5,000 times the policy loss's (an untrained agent, and the unscaled runs' final models:
# data/results/chapter05_loss_gradients.json), so the encoder learns the critic's features.
CHAPTER05_REWARD_SCALE = 0.02
CHAPTER05_OPTIONS = ("--reward-scale", str(CHAPTER05_REWARD_SCALE))
# The ablations of the chapter's set-up (the paper curriculum on DeepRacer-v1 with CHAPTER05_OPTIONS), one
# change each: tag -> (env id, `racelab train` options, what changes).
CHAPTER05_VARIANTS = {
    "paper_unscaled": (DEEPRACER_ID, (), "paper 002's rewards unscaled (reward_scale 1)"),
    "paper_v0": (DEEPRACER_V0_ID, CHAPTER05_OPTIONS, "DeepRacer-v0: no reversed episode end"),
}


def chapter05(steps: int = CHAPTER05_STEPS) -> list[Run]:
    """Paper 002's PPO study on a CPU at its 20k steps, on DeepRacer-v1 with `CHAPTER05_OPTIONS`: its
    curriculum and the curriculum with obstacles and bots (its future work;
    `racelab.experiments.curriculum`) x five seeds, each final model evaluated on the 3x3 grid of tracks
    and modes (`CHAPTER05_EVAL_EPISODES` each); then the ablations (`CHAPTER05_VARIANTS`) on three seeds,
    the no-curriculum baseline and the ablations' last two seeds."""
    def run(curriculum, seed, tag=None, env_id=DEEPRACER_ID, options=CHAPTER05_OPTIONS):
        return Run("ppo", "new_york", seed, steps, default_steps=CHAPTER05_STEPS, env_id=env_id, options=options,
                   tag=tag or curriculum, curriculum=curriculum, eval_episodes=CHAPTER05_EVAL_EPISODES,
                   cross_settings=PAPER002_GRID)
    def variants(seeds):
        return [run("paper", s, tag, env_id, options) for tag, (env_id, options, _) in CHAPTER05_VARIANTS.items()
                for s in seeds]
    later = [s for s in HEADLINE_SEEDS if s not in ABLATION_SEEDS]
    return ([run("paper", s) for s in HEADLINE_SEEDS] + [run("hazards", s) for s in HEADLINE_SEEDS]
            + variants(ABLATION_SEEDS) + [run("none", s) for s in HEADLINE_SEEDS] + variants(later))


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
DREAMER_OPTIONS = ("--imagine-starts", "128", "--gradient-steps", "250")
# Paper 001's Dreamers that did most: Treitlstrasse's lapped Columbia (its 7.4.2), CIIRC's drove the real car.
CHAPTER07_TRACKS = ("treitlstrasse", "ciirc")
DOMAIN_RANDOMIZED_TAG = f"{SLOW_TAG}dr"


def chapter07(steps: int = CHAPTER07_STEPS) -> list[Run]:
    """Paper 001's Dreamer study on a CPU: Dreamer on two of the four tracks x five seeds at 3 m/s,
    ``steps`` env steps each, evaluated on all four tracks in the nominal sim and in the real-car
    variant (`racelab.envs.setups.REAL_CAR`, 5 episodes each); then Dreamer and TD3 trained with domain
    randomisation (`racelab.envs.setups.DOMAIN_RANDOMIZED`) on CIIRC, evaluated the same way, TD3 with
    chapter 06's 3 m/s budget (`SLOW_STEPS`) so that it compares with td3_3mps_ciirc_s0."""
    from racelab.envs.setups import DOMAIN_RANDOMIZED, REAL_CAR

    real = tuple((t, "real", json.dumps(REAL_CAR)) for t in PAPER001_TRACKS)
    common = dict(env_id=F1TENTH_ID, cross_tracks=PAPER001_TRACKS, eval_episodes=5, cross_settings=real,
                  default_steps=CHAPTER07_STEPS)
    dreamer = [Run("dreamer", t, s, steps, env_kwargs=json.dumps(DREAMER_ENV), options=DREAMER_OPTIONS, tag=SLOW_TAG,
                   **common) for s in HEADLINE_SEEDS for t in CHAPTER07_TRACKS]
    randomized = [Run("dreamer", "ciirc", 0, steps, env_kwargs=json.dumps({**DREAMER_ENV, **DOMAIN_RANDOMIZED}),
                      options=DREAMER_OPTIONS, tag=DOMAIN_RANDOMIZED_TAG, **common),
                  Run("td3", "ciirc", 0, SLOW_STEPS, env_kwargs=json.dumps({**SLOW_ENV, **DOMAIN_RANDOMIZED}),
                      options=TD3_OPTIONS, tag=DOMAIN_RANDOMIZED_TAG, **{**common, "default_steps": SLOW_STEPS})]
    # Seed 0 of both tracks first, so a sweep cut short has both; then the randomised runs (TD3's, an
    # hour of CPU, before Dreamer's, about two), then seeds 1-4.
    return dreamer[:2] + randomized[::-1] + dreamer[2:]




# Chapter 04 (paper 003): DQN, PPO and SAC from TileRace-v0's frames, on a new generated track every
# episode (as CarRacing draws one), greedy evaluation on held-out track seeds.
# The budget (README, "DQN from pixels"): env steps (decisions of 3 frames) per run, 600,000 frames. On one core
# about 1.2 CPU-hours for DQN and 2.2 for SAC, the slowest (22 and 39 ms of CPU per env step measured with
# `--update-every 4`, resets of the generated tracks included); Table III's 9 runs about 12. CarRacing-v3 cost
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
UPDATE_EVERY = ("--update-every", "4")
CHAPTER04_OPTIONS = {"dqn": UPDATE_EVERY, "ppo": (),
                     "sac": ("--batch-size", "64", "--buffer-size", "150000", *UPDATE_EVERY)}
CHAPTER04_ENVS = {"dqn": DISCRETE_ENV, "ppo": DISCRETE_ENV, "sac": PAPER003_ENV}
CHAPTER04_HELD_OUT = json.dumps({"track_seeds": [0, 1000]})  # generated tracks no training episode drives
CHAPTER04_EVAL_EPISODES = 20
CARRACING_EVAL_EPISODES = 50  # reset seeds 10,000-10,049: CarRacing tracks training never drew
# Public CarRacing scores are of whole episodes (1,000 frames): the final model is also evaluated without
# the early stop it trained with (eval_fullepisodes.json).
CARRACING_FULL_EPISODES = ("fullepisodes", json.dumps({"max_negative_steps": 0}))
# The DQN ablations (paper 003's choices undone one at a time): one frame instead of 3, no target network
# (θ⁻ copied every gradient step), no early termination.
CHAPTER04_ABLATIONS = {"stack1": ({"frame_stack": 1}, ()), "notarget": ({}, ("--target-update-every", "1")),
                       "noearlystop": ({"max_negative_steps": 0}, ())}
# A run trained without the early stop is also scored with it on the held-out tracks (eval_heldoutearlystop.json):
# without it a car stuck at 10 % of the lap pays the time penalty to the 1,000th frame, and the
# ablation's score would measure the evaluation as much as the training.
HELD_OUT_EARLY_STOP = ("heldoutearlystop", json.dumps({**json.loads(CHAPTER04_HELD_OUT),
                                                      "max_negative_steps": PAPER003_ENV["max_negative_steps"]}))


def chapter04(steps: int = CHAPTER04_STEPS) -> list[Run]:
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
    def tiles(algorithm, seed, tag="", change=None, options=()):
        env = {**CHAPTER04_ENVS[algorithm], **(change or {})}
        early_stop = () if env["max_negative_steps"] == PAPER003_ENV["max_negative_steps"] else (HELD_OUT_EARLY_STOP,)
        return Run(algorithm, GENERATED_TRACK, seed, steps, env_id=TILES_ID, default_steps=CHAPTER04_STEPS, tag=tag,
                   env_kwargs=json.dumps(env), options=(*CHAPTER04_OPTIONS[algorithm], *options),
                   eval_episodes=CHAPTER04_EVAL_EPISODES, cross_tracks=("carracing",),
                   other_settings=(("heldout", CHAPTER04_HELD_OUT), *early_stop))
    main = [tiles(a, s) for s in (0, 1, 2) for a in ("dqn", "ppo", "sac")]
    ablations = [tiles("dqn", s, tag, change, options) for s in (0, 1)
                 for tag, (change, options) in CHAPTER04_ABLATIONS.items()]
    carracing = [Run("dqn", GENERATED_TRACK, s, steps // 2, env_id=CARRACING_ID, default_steps=CARRACING_STEPS,
                     tag="carracingv3", options=UPDATE_EVERY,
                     env_kwargs=json.dumps({"max_negative_steps": PAPER003_ENV["max_negative_steps"]}),
                     eval_episodes=CARRACING_EVAL_EPISODES, other_settings=(CARRACING_FULL_EPISODES,)) for s in (0, 1)]
    # TileRace-v1's Table III: 20 distinct held-out tracks per run (drawn without replacement)
    def v1(algorithm, seed):
        budget = V1_BUDGETS[algorithm]
        return Run(algorithm, GENERATED_TRACK, seed, steps * budget // CHAPTER04_STEPS, env_id=V1_ID,
                   default_steps=budget, tag=V1_TAG, env_kwargs=json.dumps(CHAPTER04_ENVS[algorithm]),
                   options=CHAPTER04_OPTIONS[algorithm], eval_episodes=CHAPTER04_EVAL_EPISODES,
                   other_settings=(("heldout", CHAPTER04_HELD_OUT),), distinct_tracks=True)
    v1_runs = [v1(a, s) for a in ("dqn", "sac", "ppo") for s in (0, 1, 2)]
    action_ablation = [dataclasses.replace(v1("dqn", s), tag=V1_ACTION_TAG,
                                           env_kwargs=json.dumps({**DISCRETE_ENV, **V1_ACTION_ABLATION})) for s in (0, 1)]
    # PPO again at the DQN's budget, seeds 0 and 1: is its shortfall the budget's?
    ppo_long = [dataclasses.replace(v1("ppo", s), steps=steps * V1_DQN_STEPS // CHAPTER04_STEPS) for s in (0, 1)]
    carracing_long = [dataclasses.replace(carracing[0], seed=s, steps=steps * CARRACING_LONG_STEPS // CHAPTER04_STEPS)
                      for s in (0, 1, 2)]
    return (main[:3] + ablations[:3] + carracing[:1] + main[3:] + ablations[3:] + carracing[1:] + v1_runs[:5]
            + action_ablation + v1_runs[5:] + ppo_long + carracing_long)


EXPERIMENTS = {"chapter08": chapter08, "chapter06": chapter06, "chapter05": chapter05, "chapter04": chapter04,
               "chapter07": chapter07}


def run_directory(experiment: str, run: Run, root: Path | None = None) -> Path:
    """Where the run's files go: ``root`` (default `records.RUNS_DIR`) / experiment / the run's name."""
    return (records.RUNS_DIR if root is None else root) / experiment / run.name


def train_command(experiment: str, run: Run, replace: bool = False, root: Path | None = None) -> list[str]:
    where = ("--curriculum", run.curriculum) if run.curriculum else ("--track", run.track)
    return [sys.executable, "-m", "racelab", "train", run.algorithm, "--env", run.env_id, *where,
            "--steps", str(run.steps), "--seed", str(run.seed), "--out", str(run_directory(experiment, run, root)),
            *(("--env-kwargs", run.env_kwargs) if run.env_kwargs else ()), *run.options,
            *(() if run.lam is None else ("--lam", str(run.lam))), *TRAIN_OPTIONS, *(("--replace",) if replace else ())]


def evaluate_command(checkpoint: Path, episodes: int | None = None, track: str | None = None,
                     env_kwargs: str | None = None, distinct_tracks: bool = False) -> list[str]:
    return [sys.executable, "-m", "racelab", "evaluate", "--checkpoint", str(checkpoint), "--episodes",
            str(episodes or EVAL_EPISODES), *(("--track", track) if track else ()),
            *(("--env-kwargs", env_kwargs) if env_kwargs else ()), *(("--distinct-tracks",) if distinct_tracks else ()),
            "--json"]


THREADS = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

# ----------------------------------------------------------------------------------------------
# Children that die with the sweep
# ----------------------------------------------------------------------------------------------
PR_SET_PDEATHSIG = 1
_PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None
_children: set[subprocess.Popen] = set()
_children_lock = threading.Lock()


def _die_with(parent: int):
    """A preexec_fn: the kernel sends the child SIGKILL when the thread that started it dies (Linux)."""
    def preexec() -> None:
        if _PRCTL is not None:
            _PRCTL(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() != parent:  # the sweep died before prctl took effect
            os._exit(1)
    return preexec


def run_child(command: list[str], stdout=subprocess.PIPE, stderr=subprocess.PIPE) -> tuple[int, str, str]:
    """Run one of the sweep's commands in its own process group; returns (exit code, stdout, stderr)."""
    process = subprocess.Popen(command, cwd=REPO_DIR, env={**os.environ, **THREADS}, stdout=stdout, stderr=stderr,
                               text=True, start_new_session=True, preexec_fn=_die_with(os.getpid()))
    with _children_lock:
        _children.add(process)
    try:
        out, err = process.communicate()
    finally:
        with _children_lock:
            _children.discard(process)
    return process.returncode, out or "", err or ""


def kill_children() -> None:
    """SIGKILL every running child's process group."""
    with _children_lock:
        for process in _children:
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _raise_exit(signum, frame):
    raise SystemExit(128 + signum)


# ----------------------------------------------------------------------------------------------
# Running the grid
# ----------------------------------------------------------------------------------------------
def _evaluate_missing(out: Path, run: Run) -> None:
    """Evaluate each checkpoint of `out` that has no evaluation file yet (no best.pt when no training
    episode lapped)."""
    remove_temporaries(out)
    for checkpoint, evaluation, track, kwargs in run.evaluations:
        if (out / checkpoint).exists() and not (out / evaluation).exists():
            code, stdout, stderr = run_child(evaluate_command(out / checkpoint, run.eval_episodes, track, kwargs,
                                                              distinct_tracks=run.distinct_tracks and track is None))
            if code != 0:
                last = (stderr.strip().splitlines() or ["no output"])[-1]
                raise ValueError(f"evaluating {out / checkpoint} failed (exit {code}): {last}")
            json.loads(stdout)  # a whole JSON document, or an error before anything is written
            write_text(out / evaluation, stdout)


def _trained(out: Path, run: Run) -> bool:
    from racelab.experiments.training import IN_PROGRESS, recorded_config

    recorded = recorded_config(out)
    return recorded is not None and _differences(recorded, run) == [] and not (out / IN_PROGRESS).exists()


def _differences(recorded: dict, run: Run) -> list[str]:
    from racelab.experiments.training import differences

    return differences({k: recorded.get(k) for k in run.identity}, run.identity)


def _execute(experiment: str, run: Run, replace: bool = False, root: Path | None = None) -> str:
    """Train the run (unless recorded) and evaluate what it lacks; ``root`` is passed explicitly so that a
    Ray worker, another process, writes where the sweep's caller reads."""
    out = run_directory(experiment, run, root)
    out.mkdir(parents=True, exist_ok=True)
    if not _trained(out, run):
        with open(out / "train.log", "a") as log:
            code, _, _ = run_child(train_command(experiment, run, replace, root), stdout=log, stderr=subprocess.STDOUT)
        if code != 0:
            log_text = (out / "train.log").read_text().strip().splitlines() or ["no output"]
            raise ValueError(f"run {run.name} failed (train exited with {code}): {log_text[-1]} (see {out / 'train.log'})")
    _evaluate_missing(out, run)
    return run.name


def pending(experiment: str, runs: list[Run], replace: bool = False) -> list[Run]:
    """The runs without eval.json, and with ``replace`` those recording another configuration; without
    it, a directory recording another configuration is an error."""
    from racelab.experiments.training import recorded_config

    todo, conflicts = [], []
    for run in runs:
        out = run_directory(experiment, run)
        recorded = recorded_config(out)
        diff = _differences(recorded, run) if recorded is not None else []
        if diff and not replace:
            conflicts.append(f"{out} ({', '.join(diff)})")
        elif diff or not (out / "eval.json").exists():
            todo.append(run)
    if conflicts:
        raise ValueError(f"{len(conflicts)} run directories record another configuration: {'; '.join(conflicts)}; "
                         "pass --replace to run them again")
    return todo


def sweep(experiment: str, jobs: int = 2, steps: int | None = None, only: str | None = None,
          backend: str = "local", dry_run: bool = False, replace: bool = False) -> list[str]:
    if experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r}; known: {', '.join(EXPERIMENTS)}")
    runs = EXPERIMENTS[experiment](**({"steps": steps} if steps else {}))
    if only:
        runs = [r for r in runs if only in r.name]
    todo = pending(experiment, runs, replace)
    print(f"{experiment}: {len(runs)} runs, {len(runs) - len(todo)} already recorded, {len(todo)} to run")
    if dry_run:
        for run in todo:
            print("  " + " ".join(train_command(experiment, run, replace)[1:]))
        return [r.name for r in todo]
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_exit) if main_thread else None
    try:
        for run in runs:  # recorded before the grid asked for an evaluation (or best.pt): evaluate it now
            if run not in todo:
                _evaluate_missing(run_directory(experiment, run), run)
        if backend == "ray":
            return _sweep_ray(experiment, todo, replace, records.RUNS_DIR)
        return _sweep_local(experiment, todo, jobs, replace)
    finally:
        kill_children()  # nothing the sweep started outlives it
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def _sweep_local(experiment: str, todo: list[Run], jobs: int, replace: bool) -> list[str]:
    """Every run, `jobs` at a time; a failed run does not stop the others, and is reported at the end. A
    progress bar counts the finished runs, with the time left at the pace so far (on stderr; each run's
    own output goes to its train.log)."""
    with ThreadPoolExecutor(max_workers=jobs) as pool, tqdm(total=len(todo), desc=experiment, unit="run") as bar:
        futures = [pool.submit(_execute, experiment, r, replace) for r in todo]
        try:
            names, errors = [], []
            for future in as_completed(futures):
                try:
                    names.append(future.result())
                    bar.set_postfix_str(names[-1])
                except ValueError as err:
                    errors.append(str(err))
                bar.update()
        except BaseException:
            for future in futures:
                future.cancel()
            kill_children()
            raise
    if errors:
        raise ValueError(f"{len(errors)} of {len(todo)} runs failed: " + " | ".join(errors))
    return names


def _sweep_ray(experiment: str, todo: list[Run], replace: bool, root: Path) -> list[str]:
    """Every run as one Ray task of one CPU on the cluster `ray.init` finds (``RAY_ADDRESS``, else a local
    one on this machine's cores). Each task runs `_execute` in a worker process, writing under ``root``:
    give the workers a shared file system, or copy the run directories back. A failed run does not stop
    the others and is reported at the end, as with the local backend."""
    import ray

    ray.init(ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(num_cpus=1, max_retries=0)(_execute)
    tasks = [remote.remote(experiment, r, replace, root) for r in todo]
    names, errors = [], []
    try:
        for task in tasks:
            try:
                names.append(ray.get(task))
            except ray.exceptions.RayTaskError as err:
                errors.append(str(err.cause) if isinstance(err.cause, ValueError) else str(err).splitlines()[0])
    except BaseException:
        for task in tasks:
            ray.cancel(task, force=True)
        raise
    if errors:
        raise ValueError(f"{len(errors)} of {len(todo)} runs failed: " + " | ".join(errors))
    return names
