"""`python -m racelab sweep` and `report`: run an experiment's grid of training runs, resumably.

Each run trains with `python -m racelab train` in its own process (one torch thread; on 2 cores
two runs at a time is fastest), then evaluates its final model over 20 episodes. A run whose
directory under ``data/runs/EXPERIMENT/`` already holds ``eval.json`` is skipped, so a sweep can
be stopped, resumed, or split over machines (give each machine ``--only`` a part of the grid and
copy the run directories back). With ``--backend ray`` the runs go to a Ray cluster instead
(Ray is optional: ``pip install ray``; it is not in requirements.txt).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from racelab.paths import DATA_DIR, REPO_DIR

RUNS_DIR = DATA_DIR / "runs"


# Networks and batch scaled to a 2-core CPU (paper 000: [2048, 2048, 1024, 512], batch 1024, on a GPU).
NETWORK = ("--hidden", "64", "64", "--batch", "64")


@dataclass(frozen=True)
class Run:
    algorithm: str
    track: str
    seed: int
    steps: int
    lam: float | None = None  # sac_lambda's λ when it differs from the default

    @property
    def name(self) -> str:
        return f"{self.algorithm}_{self.track}_s{self.seed}" + ("" if self.lam is None else f"_lam{self.lam:g}")


def chapter08(steps: int = 100_000) -> list[Run]:
    """Paper 000's comparison scaled to a CPU: five algorithms x two tracks x three seeds, and a λ sweep."""
    # Seed by seed, so a sweep cut short still has every algorithm on both tracks.
    runs = [Run(a, t, s, steps) for s in (0, 1, 2) for t in ("silverstone1967", "monza")
            for a in ("sac_lambda", "sacfd", "sac", "sacbc", "sac_d")]
    runs += [Run("sac_lambda", "silverstone1967", 0, steps, lam) for lam in (0.0, 0.01, 1.0, 20.0)]
    return runs


EXPERIMENTS = {"chapter08": chapter08}


def run_directory(experiment: str, run: Run) -> Path:
    return RUNS_DIR / experiment / run.name


def commands(experiment: str, run: Run, episodes: int = 20) -> list[list[str]]:
    out = run_directory(experiment, run)
    train = [sys.executable, "-m", "racelab", "train", run.algorithm, "--track", run.track, "--steps", str(run.steps),
             "--seed", str(run.seed), "--out", str(out), *NETWORK,
             *(() if run.lam is None else ("--lam", str(run.lam)))]
    evaluate = [sys.executable, "-m", "racelab", "evaluate", "--checkpoint", str(out / "model.pt"), "--episodes",
                str(episodes), "--json"]
    return [train, evaluate]


def _execute(experiment: str, run: Run) -> str:
    out = run_directory(experiment, run)
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    train, evaluate = commands(experiment, run)
    with open(out / "train.log", "w") as log:
        subprocess.run(train, cwd=REPO_DIR, env=env, stdout=log, stderr=subprocess.STDOUT, check=True)
    result = subprocess.run(evaluate, cwd=REPO_DIR, env=env, capture_output=True, text=True, check=True)
    (out / "eval.json").write_text(result.stdout)
    return run.name


def pending(experiment: str, runs: list[Run]) -> list[Run]:
    return [r for r in runs if not (run_directory(experiment, r) / "eval.json").exists()]


def sweep(experiment: str, jobs: int = 2, steps: int | None = None, only: str | None = None,
          backend: str = "local", dry_run: bool = False) -> list[str]:
    if experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r}; known: {', '.join(EXPERIMENTS)}")
    runs = EXPERIMENTS[experiment](**({"steps": steps} if steps else {}))
    if only:
        runs = [r for r in runs if only in r.name]
    todo = pending(experiment, runs)
    print(f"{experiment}: {len(runs)} runs, {len(runs) - len(todo)} already recorded, {len(todo)} to run")
    if dry_run:
        for run in todo:
            print("  " + " ".join(commands(experiment, run)[0][1:]))
        return [r.name for r in todo]
    if backend == "ray":
        try:
            import ray
        except ImportError as exc:
            raise ValueError("backend 'ray' needs Ray: pip install ray (it is optional, not in requirements.txt)") from exc
        ray.init(ignore_reinit_error=True)
        remote = ray.remote(num_cpus=1)(_execute)
        return ray.get([remote.remote(experiment, r) for r in todo])
    if backend != "local":
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(lambda r: _execute(experiment, r), todo))


def report(experiment: str) -> str:
    """A Markdown table of the recorded runs: laps completed and lap times, beside the demonstrations'."""
    from racelab.demos import lap_time_stats, load_demonstrations
    from racelab.training import default_demos

    lines = ["| run | steps | first lap at step | eval laps | eval lap s (mean ± std) | ratio to demos | env steps/s |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for directory in sorted((RUNS_DIR / experiment).glob("*/eval.json")):
        result = json.loads(directory.read_text())
        record = json.loads((directory.parent / "model.json").read_text())
        demo = lap_time_stats(load_demonstrations(default_demos(record["env_kwargs"]["track"])))
        laps = [e["lap_time_s"] for e in result["episodes"] if e["completed"]]
        lap = f"{np.mean(laps):.2f} ± {np.std(laps):.2f}" if laps else "fail"
        ratio = f"{np.mean(laps) / demo['mean_lap_time_s']:.3f}" if laps else "-"
        lines.append(f"| {directory.parent.name} | {record['steps']} | {record['first_lap_step'] or '-'} | "
                     f"{len(laps)}/{len(result['episodes'])} | {lap} | {ratio} | {record['env_steps_per_s']} |")
    return "\n".join(lines)
