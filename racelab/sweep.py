"""`python -m racelab sweep` and `report`: run an experiment's grid of training runs, resumably.

Each run trains with `python -m racelab train` in its own process (one torch thread; on 2 cores
two runs at a time is fastest), then evaluates over 20 episodes its best model (``best.pt``, the
checkpoint at its fastest training lap, into ``eval_best.json``; paper 000 reports each algorithm's
best model) and its final model (``model.pt``, into ``eval.json``, written last). A run whose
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
from racelab.rollout import rollout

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


def train_command(experiment: str, run: Run) -> list[str]:
    return [sys.executable, "-m", "racelab", "train", run.algorithm, "--track", run.track, "--steps", str(run.steps),
            "--seed", str(run.seed), "--out", str(run_directory(experiment, run)), *NETWORK,
            *(() if run.lam is None else ("--lam", str(run.lam)))]


def evaluate_command(checkpoint: Path, episodes: int = 20) -> list[str]:
    return [sys.executable, "-m", "racelab", "evaluate", "--checkpoint", str(checkpoint), "--episodes",
            str(episodes), "--json"]


# Which checkpoint each evaluation file holds; eval.json comes last because it marks the run recorded.
EVALUATIONS = (("best.pt", "eval_best.json"), ("model.pt", "eval.json"))


def _execute(experiment: str, run: Run) -> str:
    out = run_directory(experiment, run)
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with open(out / "train.log", "w") as log:
        subprocess.run(train_command(experiment, run), cwd=REPO_DIR, env=env, stdout=log, stderr=subprocess.STDOUT,
                       check=True)
    for checkpoint, evaluation in EVALUATIONS:
        if (out / checkpoint).exists():  # no best.pt when no training episode lapped
            result = subprocess.run(evaluate_command(out / checkpoint), cwd=REPO_DIR, env=env, capture_output=True,
                                    text=True, check=True)
            (out / evaluation).write_text(result.stdout)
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
            print("  " + " ".join(train_command(experiment, run)[1:]))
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


# Paper 000 Table I: best lap time (s) of each algorithm's best model, 20 evaluation laps.
PAPER000_TABLE1 = {
    "silverstone1967": {"demos": "117.03 ± 3.18", "sac_lambda": "90.47 ± 0.82", "sac": "fail", "sacfd": "99.17 ± 1.69",
                        "sacbc": "125.10 ± 21.43", "sac_d": "91.40"},
    "monza": {"demos": "148.28 ± 5.82", "sac_lambda": "116.20 ± 1.29", "sac": "fail", "sacfd": "125.14",
              "sacbc": "145.13", "sac_d": "121.72"},
}


def recorded_runs(experiment: str) -> list[dict]:
    """Every finished run: its provenance, its evaluation and its training log."""
    import csv

    runs = []
    for evaluation in sorted((RUNS_DIR / experiment).glob("*/eval.json")):
        directory = evaluation.parent
        record = json.loads((directory / "model.json").read_text())
        with open(directory / "log.csv") as fh:
            log = list(csv.DictReader(fh))
        runs.append({"name": directory.name, "experiment": experiment, "record": record,
                     "eval": json.loads(evaluation.read_text()), "log": log})
    return runs


def report(experiment: str, plot: str | None = None) -> str:
    """Table I's analog from the recorded runs, beside paper 000's numbers and the demonstrations';
    with `plot`, Fig. 4's analog: episode return against env steps, the first lap marked."""
    from racelab.demos import lap_time_stats, load_demonstrations
    from racelab.training import default_demos

    runs = recorded_runs(experiment)
    lines = ["| track | algorithm | runs | runs that lapped in training (first lap at step) | final model, of the best run: eval laps, "
             "lap s (mean ± std) | ratio to demos | paper 000 (s) |", "| --- | --- | --- | --- | --- | --- | --- |"]
    groups: dict[tuple, list] = {}
    for run in runs:
        if "--lam" not in run["record"]["command"]:  # the λ sweep is not part of Table I
            groups.setdefault((run["record"]["env_kwargs"]["track"], run["record"]["algorithm"]), []).append(run)
    for (track, algorithm), members in sorted(groups.items()):
        demo = lap_time_stats(load_demonstrations(default_demos(track)))
        firsts = [r["record"]["first_lap_step"] for r in members if r["record"]["first_lap_step"]]

        def laps(run):
            return [e["lap_time_s"] for e in run["eval"]["episodes"] if e["completed"]]
        best = min(members, key=lambda r: (-len(laps(r)), np.mean(laps(r)) if laps(r) else np.inf))
        best_laps = laps(best)
        lap = f"{len(best_laps)}/20, {np.mean(best_laps):.2f} ± {np.std(best_laps):.2f}" if best_laps else "fail"
        ratio = f"{np.mean(best_laps) / demo['mean_lap_time_s']:.3f}" if best_laps else "-"
        paper = PAPER000_TABLE1.get(track, {}).get(algorithm, "-")
        lines.append(f"| {track} | {algorithm} | {len(members)} | {len(firsts)} ({', '.join(map(str, firsts)) or '-'}) "
                     f"| {lap} | {ratio} | {paper} |")
    for track, paper in PAPER000_TABLE1.items():
        if any(t == track for t, _ in groups):
            demo = lap_time_stats(load_demonstrations(default_demos(track)))
            lines.append(f"| {track} | demos (MPC) | 20 episodes | - | {demo['completed']}/20, "
                         f"{demo['mean_lap_time_s']:.2f} ± {demo['std_lap_time_s']:.2f} | 1.000 | {paper['demos']} |")
    if plot and runs:
        _plot_learning_curves(runs, plot)
        _plot_best_laps(runs, groups, str(Path(plot).with_name(Path(plot).stem + "_laps.png")))
    return "\n".join(lines)


def _plot_best_laps(runs: list[dict], groups: dict, out: str) -> None:
    """Fig. 6's analog: the best SAC(λ) model's lap (or, without one, the best model's) beside an MPC demo lap."""
    import gymnasium as gym

    from racelab.agents.sac import SAC
    from racelab.drive import controller_policy
    from racelab.plots import plot_trajectories

    panels = []
    for track in sorted({t for t, _ in groups}):
        def lapped(r):
            return sum(e["completed"] for e in r["eval"]["episodes"])
        on_track = [r for (t, _), g in groups.items() if t == track for r in g]
        candidates = [r for r in groups.get((track, "sac_lambda"), []) if lapped(r)] or on_track
        best = max(candidates, key=lapped)
        agent = SAC.load(RUNS_DIR / best["experiment"] / best["name"] / "model.pt")
        env = gym.make(best["record"]["env_id"], **best["record"]["env_kwargs"])
        episode = next((e for e in (rollout(env, lambda o, i: agent.act(o, deterministic=True), seed=10_000 + k)
                                    for k in range(20)) if e.completed), None)
        demo_env = gym.make(best["record"]["env_id"], track=track)
        policy, _ = controller_policy("mpc", demo_env, line="center")
        demo = rollout(demo_env, policy, seed=0)
        track_obj = env.unwrapped.track
        if episode is not None:
            panels.append((f"{best['name']}: {episode.lap_time:.2f} s", [episode], track_obj))
        panels.append((f"MPC demonstration: {demo.lap_time:.2f} s" if demo.completed else "MPC demonstration",
                       [demo], track_obj))
    plot_trajectories(None, panels, out, columns=2)



def _plot_learning_curves(runs: list[dict], out: str) -> None:
    import matplotlib.pyplot as plt

    tracks = sorted({r["record"]["env_kwargs"]["track"] for r in runs})
    fig, axes = plt.subplots(1, len(tracks), figsize=(7 * len(tracks), 4.5), squeeze=False)
    for ax, track in zip(axes[0], tracks):
        for run in (r for r in runs if r["record"]["env_kwargs"]["track"] == track):
            steps = np.array([int(row["env_step"]) for row in run["log"]])
            returns = np.array([float(row["return"]) for row in run["log"]])
            line, = ax.plot(steps, returns, lw=1.0, label=run["name"].replace(f"_{track}", ""))
            first = run["record"]["first_lap_step"]
            if first:
                ax.axvline(first, color=line.get_color(), ls=":", lw=1.0)
        ax.set_title(f"{track}: episode return (dotted: first lap)")
        ax.set_xlabel("env steps")
        ax.legend(fontsize=7)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
