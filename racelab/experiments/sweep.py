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

from racelab.experiments.demos import ENV_ID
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


THREADS = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _evaluate_missing(out: Path) -> None:
    """Evaluate each checkpoint of `out` that has no evaluation file yet (no best.pt when no training
    episode lapped)."""
    for checkpoint, evaluation in EVALUATIONS:
        if (out / checkpoint).exists() and not (out / evaluation).exists():
            result = subprocess.run(evaluate_command(out / checkpoint), cwd=REPO_DIR, env={**os.environ, **THREADS},
                                    capture_output=True, text=True, check=True)
            (out / evaluation).write_text(result.stdout)


def _execute(experiment: str, run: Run) -> str:
    out = run_directory(experiment, run)
    out.mkdir(parents=True, exist_ok=True)
    for _, evaluation in EVALUATIONS:  # a rerun's evaluations are of its own checkpoints
        (out / evaluation).unlink(missing_ok=True)
    with open(out / "train.log", "w") as log:
        subprocess.run(train_command(experiment, run), cwd=REPO_DIR, env={**os.environ, **THREADS}, stdout=log,
                       stderr=subprocess.STDOUT, check=True)
    _evaluate_missing(out)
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
    for run in runs:  # recorded before the sweep evaluated best.pt: evaluate it now
        if run not in todo:
            _evaluate_missing(run_directory(experiment, run))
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
ALGORITHM_ORDER = ("sac_lambda", "sacfd", "sacbc", "sac", "sac_d")
FIGURES = {"fig4": "chapter08_fig4_learning_curves.png", "fig5b": "chapter08_fig5b_lambda_sweep.png",
           "fig6": "chapter08_fig6_best_laps.png", "fig6_speed": "chapter08_fig6_speed_along_track.png"}


def recorded_runs(experiment: str) -> list[dict]:
    """Every finished run: its name, provenance (model.json), evaluations of the final model
    (eval.json) and of the best model (eval_best.json, None without one) and training log."""
    import csv

    runs = []
    for evaluation in sorted((RUNS_DIR / experiment).glob("*/eval.json")):
        directory = evaluation.parent
        record = json.loads((directory / "model.json").read_text())
        with open(directory / "log.csv") as fh:
            log = list(csv.DictReader(fh))
        best = directory / "eval_best.json"
        lam = record["command"].split("--lam ")[1].split()[0] if "--lam " in record["command"] else None
        runs.append({"name": directory.name, "directory": directory, "record": record, "log": log,
                     "track": record["env_kwargs"]["track"], "algorithm": record["algorithm"],
                     "lam": None if lam is None else float(lam), "eval": json.loads(evaluation.read_text()),
                     "eval_best": json.loads(best.read_text()) if best.exists() else None})
    return runs


def eval_laps(evaluation: dict | None) -> list[float]:
    return [e["lap_time_s"] for e in evaluation["episodes"] if e["completed"]] if evaluation else []


def _lap_text(laps: list[float], episodes: int = 20) -> str:
    return f"{len(laps)}/{episodes}, {np.mean(laps):.2f} ± {np.std(laps):.2f}" if laps else "fail"


def _best_text(run: dict) -> str:
    """The best model's evaluation; "no best.pt" for a run that lapped but predates best.pt."""
    if run["eval_best"] is None and run["record"]["first_lap_step"]:
        return "no best.pt"
    return _lap_text(eval_laps(run["eval_best"]))


def _training_text(run: dict) -> str:
    """Table cells: first lap at step | training laps | fastest training lap (s)."""
    laps = [float(row["lap_time_s"]) for row in run["log"] if row["lap_completed"] == "1"]
    return f"{run['record']['first_lap_step'] or 'never'} | {len(laps)} | {f'{min(laps):.2f}' if laps else '-'}"


def _best_of(members: list[dict]) -> dict:
    """The run whose best model laps most often in evaluation, then fastest: the algorithm's best model."""
    return min(members, key=lambda r: (-len(eval_laps(r["eval_best"])), np.mean(eval_laps(r["eval_best"]) or [np.inf])))


def _paper_ratio(track: str, algorithm: str) -> str:
    paper = PAPER000_TABLE1[track]
    if paper.get(algorithm, "fail") == "fail":
        return "fail"
    return f"{float(paper[algorithm].split()[0]) / float(paper['demos'].split()[0]):.3f}"


def report(experiment: str, figures: str | Path | None = None) -> str:
    """Markdown: Table I's analog (each algorithm's best model beside paper 000's numbers and the
    demonstrations'), every run's cost and outcome, and the λ sweep. With `figures` (a folder),
    also Fig. 4's, Fig. 5b's and Fig. 6's analogs, named as in `FIGURES`."""
    from racelab.experiments.demos import lap_time_stats, load_demonstrations
    from racelab.experiments.training import default_demos

    runs = recorded_runs(experiment)
    main = [r for r in runs if r["lam"] is None]
    tracks = sorted({r["track"] for r in runs})
    demos = {t: lap_time_stats(load_demonstrations(default_demos(t))) for t in tracks}
    out = ["### Table I analog: each algorithm's best model (best.pt of its best seed), 20 evaluation episodes",
           "", "| track | algorithm | seeds | first training lap at env step, per seed (mean) | best model: eval laps, "
           "lap s (mean ± std) | ratio to demos | eval laps of each seed's best model | paper 000 (s) | paper ratio |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for track in tracks:
        for algorithm in ALGORITHM_ORDER:
            members = sorted((r for r in main if r["track"] == track and r["algorithm"] == algorithm),
                             key=lambda r: r["record"]["seed"])
            if not members:
                continue
            steps = [r["record"]["first_lap_step"] for r in members]
            firsts = [str(step or "never") for step in steps]
            if len([x for x in steps if x]) > 1:  # the mean over the seeds that lapped
                firsts[-1] += f" (mean {np.mean([x for x in steps if x]):.0f})"
            laps = eval_laps(_best_of(members)["eval_best"])
            ratio = f"{np.mean(laps) / demos[track]['mean_lap_time_s']:.3f}" if laps else "-"
            per_seed = ", ".join(str(len(eval_laps(r["eval_best"]))) for r in members)
            out.append(f"| {track} | {algorithm} | {len(members)} | {', '.join(firsts)} | {_lap_text(laps)} | {ratio} "
                       f"| {per_seed} | {PAPER000_TABLE1[track].get(algorithm, '-')} | {_paper_ratio(track, algorithm)} |")
        d = demos[track]
        out.append(f"| {track} | demos (MPC) | 20 episodes | - | {d['completed']}/20, {d['mean_lap_time_s']:.2f} ± "
                   f"{d['std_lap_time_s']:.2f} | 1.000 | - | {PAPER000_TABLE1[track]['demos']} | 1.000 |")
    out += ["", "### Every run: cost on this machine and outcome", "",
            "| run | wall (min) | env steps/s | first lap at step | training laps | fastest training lap (s) "
            "| best model: eval laps, lap s | final model: eval laps, lap s |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in runs:
        out.append(f"| {r['name']} | {r['record']['wall_s'] / 60:.1f} | {r['record']['env_steps_per_s']:.0f} "
                   f"| {_training_text(r)} | {_best_text(r)} | {_lap_text(eval_laps(r['eval']))} |")
    sweep_runs = _lambda_sweep(runs)
    if sweep_runs:
        out += ["", "### λ sweep (Fig. 5b analog): SAC(λ) on silverstone1967, seed 0", "",
                "| λ | first lap at step | training laps | fastest training lap (s) | best model: eval laps, lap s |",
                "| --- | --- | --- | --- | --- |"]
        for lam, r in sweep_runs:
            out.append(f"| {lam:g} | {_training_text(r)} | {_best_text(r)} |")
    if figures is not None and runs:
        figures = Path(figures)
        _plot_learning_curves(main, tracks, figures / FIGURES["fig4"])
        if sweep_runs:
            _plot_lambda_sweep(sweep_runs, figures / FIGURES["fig5b"])
        _plot_best_laps(main, tracks, figures / FIGURES["fig6"], figures / FIGURES["fig6_speed"])
    return "\n".join(out)


def _lambda_sweep(runs: list[dict]) -> list[tuple[float, dict]]:
    """(λ, run) on silverstone1967 seed 0, the default-λ run included, in increasing λ."""
    from racelab.agents.sac import SACConfig

    chosen = [(r["lam"] if r["lam"] is not None else SACConfig.lam, r) for r in runs
              if r["algorithm"] == "sac_lambda" and r["track"] == "silverstone1967" and r["record"]["seed"] == 0]
    return sorted(chosen, key=lambda pair: pair[0]) if len(chosen) > 1 else []


def _curves(ax_return, ax_laps, run: dict, label: str, color=None, show_return: bool = True):
    steps = np.array([int(row["env_step"]) for row in run["log"]])
    laps = np.cumsum([row["lap_completed"] == "1" for row in run["log"]])
    line, = ax_laps.step(steps, laps, where="post", lw=1.0, color=color, label=label)
    if show_return:
        ax_return.plot(steps, [float(row["return"]) for row in run["log"]], lw=1.0, color=line.get_color(),
                       label=label)
    first = run["record"]["first_lap_step"]
    if first:
        for ax in (ax_return, ax_laps) if show_return else (ax_laps,):
            ax.axvline(first, color=line.get_color(), ls=":", lw=1.0)
    return line.get_color()


def _save(fig, out: Path) -> None:
    import matplotlib.pyplot as plt

    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)


def _plot_learning_curves(runs: list[dict], tracks: list[str], out: Path) -> None:
    """Fig. 4's analog, per track: the sparse episode return of every seed (SAC-d's dense return is
    on another scale and left out of that row) and the laps completed so far; dotted: first lap."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(tracks), figsize=(7 * len(tracks), 8), squeeze=False, sharex="col")
    colors = dict(zip(ALGORITHM_ORDER, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for column, track in enumerate(tracks):
        ax_return, ax_laps = axes[0, column], axes[1, column]
        for r in sorted((r for r in runs if r["track"] == track), key=lambda r: r["name"]):
            first_seed = r["record"]["seed"] == min(x["record"]["seed"] for x in runs
                                                      if x["track"] == track and x["algorithm"] == r["algorithm"])
            _curves(ax_return, ax_laps, r, r["algorithm"] if first_seed else None, colors[r["algorithm"]],
                    show_return=r["algorithm"] != "sac_d")
        ax_return.set_yscale("symlog", linthresh=10.0)  # early crashes cost thousands, laps only tens
        ax_return.set_title(f"{track}: sparse episode return, every seed (dotted: first lap)")
        ax_laps.set_title(f"{track}: laps completed in training")
        ax_laps.set_xlabel("env steps")
        ax_return.legend(fontsize=8)
        ax_laps.legend(fontsize=8)
    _save(fig, out)


def _plot_lambda_sweep(sweep_runs: list[tuple[float, dict]], out: Path) -> None:
    import matplotlib.pyplot as plt

    fig, (ax_return, ax_laps) = plt.subplots(1, 2, figsize=(13, 4.5))
    for lam, r in sweep_runs:
        _curves(ax_return, ax_laps, r, f"λ = {lam:g}")
    ax_return.set_title("SAC(λ), silverstone1967, seed 0: episode return (dotted: first lap)")
    ax_laps.set_title("laps completed in training")
    for ax in (ax_return, ax_laps):
        ax.set_xlabel("env steps")
        ax.legend(fontsize=8)
    _save(fig, out)


def _speed_along_track(track, episode) -> tuple[np.ndarray, np.ndarray]:
    """(distance along the centerline from the start line, speed) in driving order, with a NaN gap
    where the car crosses the start line (so the plot does not draw a line back across it)."""
    s, hint = [], -1
    for x, y in episode.xy:
        si, _, hint = track.project(float(x), float(y), hint)
        s.append(si)
    s, speed = np.asarray(s), np.asarray(episode.speed, dtype=float)
    cut = np.flatnonzero(np.diff(s) < -track.length / 2) + 1
    return np.insert(s, cut, np.nan), np.insert(speed, cut, np.nan)


def _plot_best_laps(runs: list[dict], tracks: list[str], out: Path, speed_out: Path) -> None:
    """Fig. 6's analog: per track, a lap of SAC(λ)'s best model (or, if it never laps, of the best
    model that does) beside the first MPC demonstration episode, both coloured by speed; and, in
    `speed_out`, both speeds against the distance along the track (where the agent brakes later
    or carries more speed through a corner)."""
    import gymnasium as gym
    import matplotlib.pyplot as plt

    from racelab.agents.sac import SAC
    from racelab.experiments.drive import controller_policy
    from racelab.experiments.plots import plot_trajectories

    panels = []
    fig, axes = plt.subplots(len(tracks), 1, figsize=(12, 3.5 * len(tracks)), squeeze=False)
    for ax, track in zip(axes[:, 0], tracks):
        lapping = [r for r in runs if r["track"] == track and eval_laps(r["eval_best"])]
        candidates = [r for r in lapping if r["algorithm"] == "sac_lambda"] or lapping
        env = gym.make(ENV_ID, track=track)
        track_panels = []
        if candidates:
            best = _best_of(candidates)
            agent = SAC.load(best["directory"] / "best.pt")
            agent_env = gym.make(best["record"]["env_id"], **best["record"]["env_kwargs"])
            episode = next(e for e in (rollout(agent_env, lambda o, i: agent.act(o, deterministic=True),
                                               seed=best["eval_best"].get("seed", 10_000) + k) for k in range(20))
                           if e.completed)
            track_panels.append((f"{best['name']} (best model): {episode.lap_time:.2f} s", [episode],
                                 env.unwrapped.track))
        policy, _ = controller_policy("mpc", env, line="center")
        demo = rollout(env, policy, seed=0)  # the first shipped demonstration episode
        track_panels.append((f"MPC demonstration: {demo.lap_time:.2f} s" if demo.completed else "MPC demonstration",
                             [demo], env.unwrapped.track))
        for title, (lap,), _ in track_panels:
            ax.plot(*_speed_along_track(env.unwrapped.track, lap), lw=1.0, label=title)
        panels += track_panels
        ax.set_title(f"{track}: speed along the track (each lap starts and ends at its random spawn, with a rolling start)")
        ax.set_xlabel("distance along the centerline from the start line (m)")
        ax.set_ylabel("speed (m/s)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, speed_out)
    plot_trajectories(None, panels, str(out), columns=2)
