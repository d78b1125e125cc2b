"""`python -m racelab report chapter08`: paper 000's experiment (SAC, SACfD, SACBC, SAC-d and SAC(λ) on
Silverstone 1967 and Monza, sparse reward, MPC demonstrations), rebuilt from the recorded runs of
`python -m racelab sweep chapter08` (``data/runs/chapter08/``; `racelab.experiments.records`).

Two protocols, both reported: paper 000's, each algorithm's *best model* (``best.pt``, the checkpoint of
the run's fastest training lap; Table I reports the best-performing model over 20 laps), and the
*final model* (``model.pt`` after the whole budget). Differences are claimed only where the 95 %
stratified-bootstrap intervals over seeds separate, on enough seeds (`racelab.experiments.stats`):
SAC(λ)'s lap against the demonstrations', its first lap against SACfD's, each ablation against
SAC(λ) itself.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from racelab.experiments import stats
from racelab.experiments.demos import ENV_ID, lap_time_stats, load_demonstrations
from racelab.experiments.drive import controller_policy, reference_line
from racelab.experiments.plots import plot_trajectories
from racelab.experiments.records import eval_laps, recorded_runs, seeds_text, unrecorded_runs
from racelab.experiments.reporting import save_figure as _save
from racelab.experiments.runner import ABLATION_SEEDS, HEADLINE_SEEDS, Run, config_options
from racelab.experiments.training import default_demos, env_from_metadata
from racelab.rollout import rollout
from racelab.sim.track import load_track
from racelab.sim.vehicle import F1TENTH

EXPERIMENT = "chapter08"
# Paper 000 Table I: best lap time (s) of each algorithm's best model, 20 evaluation laps.
PAPER000_TABLE1 = {
    "silverstone1967": {"demos": "117.03 ± 3.18", "sac_lambda": "90.47 ± 0.82", "sac": "fail", "sacfd": "99.17 ± 1.69",
                        "sacbc": "125.10 ± 21.43", "sac_d": "91.40"},
    "monza": {"demos": "148.28 ± 5.82", "sac_lambda": "116.20 ± 1.29", "sac": "fail", "sacfd": "125.14",
              "sacbc": "145.13", "sac_d": "121.72"},
}
ALGORITHM_ORDER = ("sac_lambda", "sacfd", "sacbc", "sac", "sac_d")
FIGURES = {"fig4": "chapter08_fig4_learning_curves.png", "fig5b": "chapter08_fig5b_lambda_sweep.png",
           "laps": "chapter08_fig5b_laps_over_seeds.png",
           "fig6": "chapter08_fig6_best_laps.png", "fig6_speed": "chapter08_fig6_speed_along_track.png"}


# ----------------------------------------------------------------------------------------------
# The grid (`python -m racelab sweep chapter08`)
# ----------------------------------------------------------------------------------------------
# Networks and batch scaled to a 2-core CPU (paper 000: [2048, 2048, 1024, 512], batch 1024, on a GPU).
NETWORK = {"hidden": (64, 64), "batch_size": 64}
CHAPTER08_STEPS = 100_000
PAPER000_TRACKS = ("silverstone1967", "monza")
CHAPTER08_HEADLINE = ("sac_lambda", "sacfd")  # the must-show's pair: five seeds each
CHAPTER08_OTHERS = ("sac", "sacbc", "sac_d")  # three seeds each
# SAC(λ)'s suspected causes (issue 32), one change each over chapter 08's set-up, on Silverstone 1967
# with seeds 0-2: the discriminator's observations standardised, its log π input bounded, the
# non-negative PU risk (Kiryo et al.), a discriminator the actor's size, paper 000's update schedule
# (300 updates every 2,000 env steps, a discriminator step every third) and a discount that keeps
# the lap's reward (γ^500 = 0.0066 at 0.99 over a 20 s lap at 25 Hz, 0.61 at 0.999; paper 000: 1.0).
CHAPTER08_ABLATIONS = {"discnorm": {"disc_normalize": True}, "logpbound": {"disc_logp": "bounded"},
                       "nnpu": {"pu_nonnegative": True}, "disc64": {"disc_hidden": (64, 64)},
                       "schedule": {"update_every": 2000, "gradient_steps": 300, "disc_every": 3},
                       "gamma999": {"gamma": 0.999}}


def grid(steps: int = CHAPTER08_STEPS) -> list[Run]:
    """Paper 000's comparison scaled to a CPU: SAC(λ) and SACfD x two tracks x five seeds, SAC, SACBC and
    SAC-d x three seeds, SAC(λ)'s ablations (`CHAPTER08_ABLATIONS`, Silverstone 1967, three seeds) and
    a λ sweep (seed 0)."""
    # Seed by seed, so a sweep cut short still has the headline pair on both tracks: its seeds 0-2, the
    # ablations on the same seeds (the comparison they make), the pair's seeds 3 and 4, the others.
    def run(algorithm, track, seed, **extra):
        return Run(algorithm, track, seed, steps, default_steps=CHAPTER08_STEPS, env_id=ENV_ID,
                   **{"config": NETWORK, **extra})
    headline = [run(a, t, s) for s in HEADLINE_SEEDS for t in PAPER000_TRACKS for a in CHAPTER08_HEADLINE]
    first = [r for r in headline if r.seed in ABLATION_SEEDS]
    runs = first + [run("sac_lambda", "silverstone1967", s, tag=tag, config={**NETWORK, **change})
                    for s in ABLATION_SEEDS for tag, change in CHAPTER08_ABLATIONS.items()]
    runs += [r for r in headline if r not in first]
    runs += [run(a, t, s) for s in ABLATION_SEEDS for t in PAPER000_TRACKS for a in CHAPTER08_OTHERS]
    runs += [run("sac_lambda", "silverstone1967", 0, lam=lam) for lam in (0.0, 0.01, 1.0, 20.0)]
    return runs


# ----------------------------------------------------------------------------------------------
# Reading the runs
# ----------------------------------------------------------------------------------------------
def tag_of(run: dict) -> str:
    """The variant a run's name carries between its algorithm and its track ("" for none):
    ``sac_lambda_discnorm_silverstone1967_s0`` -> ``discnorm``."""
    head = run["name"][len(run["algorithm"]) + 1:]
    return head.split(f"{run['track']}_s")[0].rstrip("_")


def runs(experiment: str = EXPERIMENT) -> list[dict]:
    """The recorded runs, each with its ``tag`` and ``seed``."""
    found = recorded_runs(experiment)
    for r in found:
        r["tag"], r["seed"] = tag_of(r), r["record"]["seed"]
    return found


def members(all_runs: list[dict], track: str, algorithm: str, tag: str = "", steps: int = CHAPTER08_STEPS) -> list[dict]:
    """The seeds of one (track, algorithm, variant) at a budget, the λ sweep's other λ left out."""
    return sorted((r for r in all_runs if (r["track"], r["algorithm"], r["tag"], r["steps"]) == (track, algorithm, tag, steps)
                   and r["lam"] is None), key=lambda r: r["seed"])


def first_lap(run: dict, budget: int) -> int:
    """The env step of the run's first training lap; the budget for a run that never lapped (a censored
    value: it lapped no earlier)."""
    return run["record"]["first_lap_step"] or budget


def mean_lap(evaluation: dict | None) -> float | None:
    laps = eval_laps(evaluation)
    return float(np.mean(laps)) if laps else None


def completion(evaluation: dict | None) -> float:
    return len(eval_laps(evaluation)) / len(evaluation["episodes"]) if evaluation else 0.0


def _best_of(chosen: list[dict]) -> dict:
    """The run whose best model laps most often in evaluation, then fastest: the algorithm's best model."""
    return min(chosen, key=lambda r: (-len(eval_laps(r["eval_best"])), mean_lap(r["eval_best"]) or np.inf))


# ----------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------
def _lap_text(laps: list[float], episodes: int = 20) -> str:
    return f"{len(laps)}/{episodes}, {np.mean(laps):.2f} ± {np.std(laps):.2f}" if laps else "fail"


def _training_text(run: dict) -> str:
    """Table cells: first lap at step | training laps | fastest training lap (s)."""
    laps = [float(row["lap_time_s"]) for row in run["log"] if row["lap_completed"] == "1"]
    return f"{run['record']['first_lap_step'] or 'never'} | {len(laps)} | {f'{min(laps):.2f}' if laps else '-'}"


def _paper_ratio(track: str, algorithm: str) -> str:
    paper = PAPER000_TABLE1[track]
    if paper.get(algorithm, "fail") == "fail":
        return "fail"
    return f"{float(paper[algorithm].split()[0]) / float(paper['demos'].split()[0]):.3f}"


def demonstrations(tracks) -> dict[str, dict]:
    """Each track's shipped MPC demonstrations: completed episodes and lap-time mean and std."""
    return {t: lap_time_stats(load_demonstrations(default_demos(t))) for t in tracks}


def report(experiment: str = EXPERIMENT, runs_grid: list[Run] | None = None) -> str:
    """Markdown: Table I's analog under both protocols (a row per budget), the claims the intervals
    support, the ablations, every run's cost and outcome, and the λ sweep. ``runs_grid``: the grid whose
    unrecorded runs the report lists (default: `grid()` for chapter 08, none for another experiment)."""
    all_runs = runs(experiment)
    if runs_grid is None:
        runs_grid = grid() if experiment == EXPERIMENT else []
    missing = unrecorded_runs(experiment, all_runs, runs_grid)
    budget = runs_grid[0].steps if runs_grid else max((r["steps"] for r in all_runs), default=CHAPTER08_STEPS)
    tracks = [t for t in PAPER000_TRACKS if any(r["track"] == t for r in all_runs)]
    demos = demonstrations(tracks)
    out = [f"# Chapter 08: SAC(λ) and its baselines ({len(all_runs)} recorded runs)", ""]
    if missing:
        out += ["Not recorded yet (no eval.json), so in no table: "
                + ", ".join(f"{m['name']} ({m['state']})" for m in missing) + ".", ""]
    out += (_table1(all_runs, missing, tracks, demos) + _claims(all_runs, tracks, demos, budget)
            + _headroom(all_runs, tracks, demos, budget) + _ablations(all_runs, budget))
    out += ["## Every run: cost on this machine and outcome", "",
            "| run | env steps | wall (min) | env steps/s | first lap at step | training laps | fastest training lap (s) "
            "| best model: eval laps, lap s | final model: eval laps, lap s | commit |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in all_runs:
        out.append(f"| {r['name']} | {r['steps']} | {r['record']['wall_s'] / 60:.1f} | {r['record']['env_steps_per_s']:.0f} "
                   f"| {_training_text(r)} | {_lap_text(eval_laps(r['eval_best']))} | {_lap_text(eval_laps(r['eval']))} "
                   f"| {r['record'].get('commit', '?')[:8]} |")
    sweep_runs = _lambda_sweep([r for r in all_runs if r["steps"] == budget and not r["tag"]])
    if sweep_runs:
        out += ["", f"## λ sweep (Fig. 5b analog): SAC(λ) on silverstone1967, seed 0, {budget} env steps", "",
                "| λ | first lap at step | training laps | fastest training lap (s) | best model: eval laps, lap s |",
                "| --- | --- | --- | --- | --- |"]
        for lam, r in sweep_runs:
            out.append(f"| {lam:g} | {_training_text(r)} | {_lap_text(eval_laps(r['eval_best']))} |")
    return "\n".join(out)


def _table1(all_runs, missing, tracks, demos) -> list[str]:
    out = ["## Table I analog (20 evaluation episodes a model)", "",
           "Best model: paper 000's protocol, the best.pt of the seed whose best.pt laps most often, then fastest. "
           "Final model: every seed's model.pt after the whole budget; its laps are the seeds' mean lap times.", "",
           "| track | algorithm | env steps per run | seeds | first training lap at env step, per seed | best model: eval "
           "laps, lap s (mean ± std) | ratio to demos | best.pt laps per seed | final model: laps per seed | final "
           "model: seeds' mean lap, s | paper 000 (s) | paper ratio |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for track in tracks:
        for algorithm in ALGORITHM_ORDER:
            gaps = [m for m in missing if (m["track"], m["algorithm"], m["lam"]) == (track, algorithm, None)
                    and m["name"].startswith(f"{algorithm}_{track}_s")]
            budgets = {r["steps"] for r in all_runs if (r["track"], r["algorithm"], r["tag"], r["lam"])
                       == (track, algorithm, "", None)} | {m["steps"] for m in gaps}
            for steps in sorted(budgets, reverse=True):
                out.append(_table1_row(track, algorithm, steps, members(all_runs, track, algorithm, steps=steps),
                                       [m for m in gaps if m["steps"] == steps], demos[track]))
        d = demos[track]
        out.append(f"| {track} | demos (MPC) | - | 20 episodes | - | {d['completed']}/20, {d['mean_lap_time_s']:.2f} ± "
                   f"{d['std_lap_time_s']:.2f} | 1.000 | - | - | - | {PAPER000_TABLE1[track]['demos']} | 1.000 |")
    return out + [""]


def _table1_row(track: str, algorithm: str, steps: int, chosen: list[dict], gaps: list[dict], demo: dict) -> str:
    paper = f"{PAPER000_TABLE1[track].get(algorithm, '-')} | {_paper_ratio(track, algorithm)} |"
    if not chosen:
        return f"| {track} | {algorithm} | {steps} | {seeds_text(chosen, gaps)} | - | - | - | - | - | - | {paper}"
    firsts = ", ".join(str(r["record"]["first_lap_step"] or "never") for r in chosen)
    laps = eval_laps(_best_of(chosen)["eval_best"])
    ratio = f"{np.mean(laps) / demo['mean_lap_time_s']:.3f}" if laps else "-"
    best_per_seed = ", ".join(str(len(eval_laps(r["eval_best"]))) for r in chosen)
    final_per_seed = ", ".join(str(len(eval_laps(r["eval"]))) for r in chosen)
    finals = [mean_lap(r["eval"]) for r in chosen if mean_lap(r["eval"]) is not None]
    final = stats.estimate(finals, "mean").text(2) if finals else "no seed laps"
    return (f"| {track} | {algorithm} | {steps} | {seeds_text(chosen, gaps)} | {firsts} | {_lap_text(laps)} | {ratio} "
            f"| {best_per_seed} | {final_per_seed} | {final} | {paper}")


def _claims(all_runs, tracks, demos, budget: int) -> list[str]:
    """The must-show's two claims, each with its intervals: SAC(λ)'s lap against the demonstrations'
    (each seed's best model, the seeds that lap; every seed must lap for a claim), and SAC(λ)'s first
    training lap against SACfD's (a seed that never laps counts at the budget)."""
    out = ["## What the intervals support", "",
           f"{stats.TEST_NAME}; a difference is claimed only where the intervals separate on at least "
           f"{stats.MIN_SEEDS_HEADLINE} seeds a side.", ""]
    for track in tracks:
        mine, rival = members(all_runs, track, "sac_lambda", steps=budget), members(all_runs, track, "sacfd", steps=budget)
        if not mine:
            continue
        demo = demos[track]["mean_lap_time_s"]
        laps = [mean_lap(r["eval_best"]) for r in mine]
        lapping = [lap for lap in laps if lap is not None]
        if lapping:
            found = stats.estimate(lapping, "mean")
            every_seed = len(lapping) == len(mine) >= stats.MIN_SEEDS_HEADLINE
            verdict = ("shorter" if every_seed and found.high < demo else "longer" if every_seed and found.low > demo
                       else "not claimed")
            finals = ", ".join(f"{100 * completion(r['eval']):.0f} %" for r in mine)
            out.append(f"- {track}, SAC(λ)'s best models against the demonstrations' {demo:.2f} s: {verdict} "
                       f"({found.text(2)}, {len(lapping)} of {len(mine)} seeds lap; each seed's final model laps "
                       f"{finals}).")
        else:
            out.append(f"- {track}: no SAC(λ) best model laps ({len(mine)} seeds).")
        if rival:
            comparison = stats.compare("SACfD", [first_lap(r, budget) for r in rival],
                                       "SAC(λ)", [first_lap(r, budget) for r in mine], aggregate="mean")
            out.append(f"- {track}, first training lap (env step; never = {budget}): SACfD later than SAC(λ)? "
                       f"{comparison.text()}.")
    return out + [""]


def planned_laps(track: str) -> dict[str, float]:
    """The lap times the car's speed profile plans (`racelab.experiments.drive.reference_line`) on the
    centerline, the line the MPC demonstrations follow, and on the minimum-curvature race line."""
    line = load_track(track)
    return {name: reference_line(line, F1TENTH, name).lap_time for name in ("center", "race")}


def _headroom(all_runs, tracks, demos, budget: int) -> list[str]:
    """How much faster than the demonstrations the car can go: paper 000's demonstrations were slower
    than its SAC(λ) by a quarter (ratio 0.77-0.78); ours lap near the plan of their own line."""
    lines = ["## Headroom: the demonstrations against the planned laps", "",
             "The MPC demonstrations follow the centerline. The planned laps are the speed profile's on that "
             "line and on the race line (`planned_laps`); the fastest best model is over every SAC(λ) run at this "
             "budget, ablations included.", "",
             "| track | demos (s) | centerline planned (s) | demos / planned | race line planned (s) | race line / demos "
             "| fastest SAC(λ) best model (s), run | paper 000: SAC(λ) / demos |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for track in tracks:
        demo, plan = demos[track]["mean_lap_time_s"], planned_laps(track)
        lambdas = [r for r in all_runs if (r["track"], r["algorithm"], r["steps"]) == (track, "sac_lambda", budget)
                   and mean_lap(r["eval_best"]) is not None]
        fastest = min(lambdas, key=lambda r: mean_lap(r["eval_best"]), default=None)
        fastest_text = f"{mean_lap(fastest['eval_best']):.2f}, {fastest['name']}" if fastest else "-"
        lines.append(f"| {track} | {demo:.2f} | {plan['center']:.2f} | {demo / plan['center']:.3f} | {plan['race']:.2f} "
                     f"| {plan['race'] / demo:.3f} | {fastest_text} | {_paper_ratio(track, 'sac_lambda')} |")
    return lines + [""]


def _ablations(all_runs, budget: int) -> list[str]:
    """Each ablation (`CHAPTER08_ABLATIONS`) against chapter 08's SAC(λ) on the same track and seeds: first
    lap, training laps, the final model's completion and each seed's best model."""
    tagged = [r for r in all_runs if r["tag"] in CHAPTER08_ABLATIONS and r["steps"] == budget]
    if not tagged:
        return []
    track = tagged[0]["track"]
    seeds = sorted({r["seed"] for r in tagged})
    base = [r for r in members(all_runs, track, "sac_lambda", steps=budget) if r["seed"] in seeds]
    out = [f"## SAC(λ)'s ablations ({track}, seeds {', '.join(map(str, seeds))})", "",
           "One change each over chapter 08's SAC(λ). First lap: the mean over seeds and its 95 % interval (never = the "
           f"budget, {budget}); final model: the share of its 20 episodes each seed's model.pt laps, and the "
           f"seeds' mean with its interval; a row differs from chapter 08's only where the intervals separate on at "
           f"least {stats.MIN_SEEDS_ABLATION} seeds a side.", "",
           "| variant | change | seeds | first lap per seed | first lap: mean [95 % CI] | training laps per seed "
           "| best.pt laps per seed | final model: completion per seed | final completion: mean [95 % CI] | against SAC(λ) |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    rows = [("chapter 08", "-", base)] + [(tag, " ".join(config_options(change)), [r for r in tagged if r["tag"] == tag])
                                           for tag, change in CHAPTER08_ABLATIONS.items()]
    for tag, change, chosen in rows:
        if not chosen:
            out.append(f"| {tag} | `{change}` | 0 | - | - | - | - | - | - | - |")
            continue
        chosen = sorted(chosen, key=lambda r: r["seed"])
        firsts = [first_lap(r, budget) for r in chosen]
        finals = [completion(r["eval"]) for r in chosen]
        training = [sum(row["lap_completed"] == "1" for row in r["log"]) for r in chosen]
        verdict = "-"
        if tag != "chapter 08" and base:
            verdict = stats.compare(tag, finals, "chapter 08", [completion(r["eval"]) for r in base], aggregate="mean",
                                    min_seeds=stats.MIN_SEEDS_ABLATION).verdict()
        out.append(f"| {tag} | `{change}` | {len(chosen)} | {', '.join(str(r['record']['first_lap_step'] or 'never') for r in chosen)} "
                   f"| {stats.estimate(firsts, 'mean').text(0)} | {', '.join(map(str, training))} "
                   f"| {', '.join(str(len(eval_laps(r['eval_best']))) for r in chosen)} "
                   f"| {', '.join(f'{100 * f:.0f} %' for f in finals)} | {stats.estimate(finals, 'mean').text(2)} | {verdict} |")
    return out + [""]


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------
def figures(out: str | Path, experiment: str = EXPERIMENT) -> dict[str, Path]:
    """Fig. 4's, Fig. 5b's (the λ sweep, and laps over seeds) and Fig. 6's analogs into ``out``, named as
    in `FIGURES`, from the runs at the experiment's budget; returns {name: path} of those drawn."""
    out = Path(out)
    recorded = runs(experiment)
    budget = (CHAPTER08_STEPS if experiment == EXPERIMENT
              else max((r["steps"] for r in recorded), default=CHAPTER08_STEPS))
    all_runs = [r for r in recorded if r["steps"] == budget]
    main = [r for r in all_runs if not r["tag"] and r["lam"] is None]
    tracks = [t for t in PAPER000_TRACKS if any(r["track"] == t for r in main)]
    paths = {name: out / file for name, file in FIGURES.items()}
    drawn = {}
    if main:
        _plot_learning_curves(main, tracks, paths["fig4"])
        _plot_laps_over_seeds(main, tracks, paths["laps"], budget)
        _plot_best_laps(main, tracks, paths["fig6"], paths["fig6_speed"])
        drawn.update({k: paths[k] for k in ("fig4", "laps", "fig6", "fig6_speed")})
    sweep_runs = _lambda_sweep([r for r in all_runs if not r["tag"]])
    if sweep_runs:
        _plot_lambda_sweep(sweep_runs, paths["fig5b"])
        drawn["fig5b"] = paths["fig5b"]
    return drawn


def _laps_at(run: dict, grid: np.ndarray) -> np.ndarray:
    """The run's training laps completed by each env step of ``grid``."""
    steps = np.array([int(row["env_step"]) for row in run["log"]])
    laps = np.cumsum([row["lap_completed"] == "1" for row in run["log"]])
    return np.array([laps[steps <= g][-1] if (steps <= g).any() else 0 for g in grid])


def _plot_laps_over_seeds(runs: list[dict], tracks: list[str], out: Path, budget: int) -> None:
    """Fig. 5b's analog with seeds: training laps completed against env steps per algorithm, the seeds'
    mean as a line and their range as a band."""
    import matplotlib.pyplot as plt

    grid = np.linspace(0, budget, 101)
    fig, axes = plt.subplots(1, len(tracks), figsize=(7 * len(tracks), 4.5), squeeze=False)
    for ax, track in zip(axes[0], tracks):
        for k, algorithm in enumerate(ALGORITHM_ORDER):
            chosen = members(runs, track, algorithm, steps=budget)
            if not chosen:
                continue
            laps = np.array([_laps_at(r, grid) for r in chosen])
            ax.plot(grid, laps.mean(0), color=f"C{k}", label=f"{algorithm} ({len(chosen)} seeds)")
            ax.fill_between(grid, laps.min(0), laps.max(0), color=f"C{k}", alpha=0.2)
        ax.set_title(f"{track}: training laps completed (line: mean over seeds; band: their range)")
        ax.set_xlabel("env steps")
        ax.set_ylabel("laps")
        ax.legend(fontsize=8)
    _save(fig, out)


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
            env_id, kwargs = env_from_metadata(best["directory"] / "model.json", best["record"])
            agent_env = gym.make(env_id, **kwargs)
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
