"""`python -m racelab sweep`: run an experiment's grid of training runs, resumably.

A grid is a list of `Run`: typed values (the agent's hyper-parameters as a dict of its config
fields, the env arguments as a dict), rendered into a `racelab train` command line only where a
process is launched. Each chapter's grid lives in its module (`racelab.experiments.chapters`).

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
from dataclasses import dataclass, field
from pathlib import Path

from tqdm.auto import tqdm

from racelab.atomic import remove_temporaries, write_text
from racelab.experiments import records
from racelab.experiments.demos import ENV_ID
from racelab.experiments.records import IN_PROGRESS, differences, recorded_config
from racelab.paths import REPO_DIR

TRAIN_OPTIONS: tuple[str, ...] = ()  # any further `racelab train` options for every run
EVAL_EPISODES = 20
# The evaluation file of each checkpoint a run directory holds (in its own env and on its own track).
EVALUATION_FILES = {"best.pt": "eval_best.json", "model.pt": "eval.json"}
# The seeds of a headline result: a row of a chapter's main table rests on
# `racelab.experiments.stats.MIN_SEEDS_HEADLINE` runs (not imported here: rliable takes a second to load);
# an ablation's on the first three.
HEADLINE_SEEDS = (0, 1, 2, 3, 4)
ABLATION_SEEDS = (0, 1, 2)


@dataclass(frozen=True)
class Run:
    """One training run of a grid and the evaluations it gets. ``config`` holds the agent's
    hyper-parameters by config field (``{"hidden": (64, 64), "batch_size": 64}``), ``env_kwargs`` the env
    arguments beyond the track; both are rendered into options only by `train_command`."""
    algorithm: str
    track: str
    seed: int
    steps: int
    lam: float | None = None  # sac_lambda's λ when it differs from the default
    default_steps: int | None = None  # the experiment's budget; another budget is named in `name`
    env_id: str = ENV_ID
    env_kwargs: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    tag: str = ""  # names a variant of the algorithm's set-up, e.g. "paper"
    cross_tracks: tuple[str, ...] = ()  # also evaluate model.pt on each of these (eval_on_TRACK.json)
    eval_episodes: int = EVAL_EPISODES
    # also evaluate model.pt under other env arguments: (name, env arguments), into eval_NAME.json
    other_settings: tuple[tuple[str, dict], ...] = ()
    # also evaluate model.pt on a track under other env arguments: (track, name, env arguments), into eval_NAME_on_TRACK.json
    cross_settings: tuple[tuple[str, str, dict], ...] = ()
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
        extra = {"env_kwargs": json.loads(json.dumps(self.env_kwargs))} if self.env_kwargs else {}
        if self.curriculum:
            extra["curriculum"] = self.curriculum
        return {"algorithm": self.algorithm, "env_id": self.env_id, "track": self.track, "steps": self.steps,
                "seed": self.seed, **extra}

    @property
    def evaluations(self) -> list[tuple[str, str, str | None, dict | None]]:
        """(checkpoint, evaluation file, track or None for the run's own, env arguments or None):
        the best model, the final model on each cross track and in each other setting, and eval.json
        last, as it marks the run recorded."""
        return ([("best.pt", EVALUATION_FILES["best.pt"], None, None)]
                + [("model.pt", f"eval_on_{t}.json", t, None) for t in self.cross_tracks]
                + [("model.pt", f"eval_{name}.json", None, kwargs) for name, kwargs in self.other_settings]
                + [("model.pt", f"eval_{name}_on_{t}.json", t, kwargs) for t, name, kwargs in self.cross_settings]
                + [("model.pt", EVALUATION_FILES["model.pt"], None, None)])


def config_options(config: dict) -> list[str]:
    """`racelab train`'s options for agent config fields: ``--field-name VALUE``, a tuple as several
    values, a bool as ``--field-name`` or ``--no-field-name``."""
    options = []
    for name, value in config.items():
        flag = name.replace("_", "-")
        if isinstance(value, bool):
            options.append(f"--{'' if value else 'no-'}{flag}")
        else:
            options += [f"--{flag}", *map(str, value if isinstance(value, tuple) else (value,))]
    return options


def run_directory(experiment: str, run: Run, root: Path | None = None) -> Path:
    """Where the run's files go: ``root`` (default `records.RUNS_DIR`) / experiment / the run's name."""
    return (records.RUNS_DIR if root is None else root) / experiment / run.name


def train_command(experiment: str, run: Run, replace: bool = False, root: Path | None = None) -> list[str]:
    where = ("--curriculum", run.curriculum) if run.curriculum else ("--track", run.track)
    return [sys.executable, "-m", "racelab", "train", run.algorithm, "--env", run.env_id, *where,
            "--steps", str(run.steps), "--seed", str(run.seed), "--out", str(run_directory(experiment, run, root)),
            *(("--env-kwargs", json.dumps(run.env_kwargs)) if run.env_kwargs else ()), *config_options(run.config),
            *(() if run.lam is None else ("--lam", str(run.lam))), *TRAIN_OPTIONS, *(("--replace",) if replace else ())]


def evaluate_command(checkpoint: Path, episodes: int | None = None, track: str | None = None,
                     env_kwargs: dict | None = None, distinct_tracks: bool = False) -> list[str]:
    return [sys.executable, "-m", "racelab", "evaluate", "--checkpoint", str(checkpoint), "--episodes",
            str(episodes or EVAL_EPISODES), *(("--track", track) if track else ()),
            *(("--env-kwargs", json.dumps(env_kwargs)) if env_kwargs else ()), *(("--distinct-tracks",) if distinct_tracks else ()),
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
    recorded = recorded_config(out)
    return recorded is not None and _differences(recorded, run) == [] and not (out / IN_PROGRESS).exists()


def _differences(recorded: dict, run: Run) -> list[str]:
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


def sweep(experiment: str, runs: list[Run], jobs: int = 2, only: str | None = None, backend: str = "local",
          dry_run: bool = False, replace: bool = False) -> list[str]:
    """Train and evaluate what ``runs`` (the grid of ``experiment``, which names its folder under
    `records.RUNS_DIR`) has not recorded; ``only``: the runs whose name contains this text. Returns the
    names run (with ``dry_run``, those that would run)."""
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
