"""Command line: ``racelab {quickstart,tracks,drive,baseline,demos,train,evaluate,sweep,report,grade,bench}``
(``--help`` on each); ``python -m racelab ...`` is the same."""
from __future__ import annotations

import argparse
import json
import sys


def cmd_tracks(args) -> int:
    from racelab.sim.track import Track, load_track, track_names

    if args.drive_all:
        from racelab.experiments.racetracks import drive_all, markdown

        print(markdown(drive_all(args.drive_all, args.out, jobs=args.jobs)), end="")
        return 0
    if args.check:
        status = 0
        for path in args.check:  # every file, whatever the ones before it did
            try:
                track = Track.from_csv(path)
            except ValueError as exc:
                print(f"error: {exc}", file=sys.stderr)
                status = 1
                continue
            print(f"ok: {path}: {track!r}")
        return status
    rows = []
    for name in track_names():
        t = load_track(name)
        rows.append({"name": name, "length_m": round(t.length, 3), "min_width_m": round(t.min_width, 3),
                     "max_width_m": round(t.max_width, 3), "clockwise": t.clockwise})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(f"{'name':<22}{'length m':>10}{'width m':>14}  direction")
        for r in rows:
            print(f"{r['name']:<22}{r['length_m']:>10.2f}{r['min_width_m']:>7.2f}-{r['max_width_m']:<6.2f}  "
                  f"{'clockwise' if r['clockwise'] else 'counter-clockwise'}")
    return 0


def cmd_bench(args) -> int:
    from racelab.experiments import bench

    results = bench.run(steps=args.steps, cases=args.cases or None)
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for name, r in results.items():
            if "steps_per_s" in r:
                print(f"{name:<28}{r['steps_per_s']:>10.0f} steps/s  ({r['us_per_step']:.1f} us/step)")
            else:
                extra = f", median QP solve {r['solve_ms_median']:.2f} ms" if "solve_ms_median" in r else ""
                print(f"{name:<28}{r['us_per_call_median']:>10.1f} us per call (median){extra}")
    return 0


def cmd_drive(args) -> int:
    from racelab.experiments.drive import drive, summarise
    from racelab.sim.track import load_track

    track = load_track(args.track)
    runs = drive(args.controller, track, line=args.line, episodes=args.episodes, seed=args.seed, spawn=args.spawn,
                 car=args.car)
    result = summarise(track.name, args.controller, args.line, runs)
    if args.plot:
        from racelab.experiments.plots import plot_trajectories

        plot_trajectories(track, [(f"{args.controller} on {track.name}", runs)], args.plot)
    print_summary(result, f"{track.name}: {args.controller}", args.json)
    return 0


def print_summary(result: dict, label: str, as_json: bool) -> None:
    """A drive/evaluate summary as JSON, or as one line."""
    if as_json:
        print(json.dumps(result, indent=2))
        return
    lap = result["mean_lap_time_s"]
    print(f"{label}: completed {100 * result['completion_rate']:.0f} % of {len(result['episodes'])} episode(s), "
          f"mean lap time {'-' if lap is None else f'{lap:.2f} s'}")


def cmd_baseline(args) -> int:
    import time
    from pathlib import Path

    from racelab.experiments.baseline import baseline_table, markdown_table
    from racelab.experiments.provenance import provenance

    start = time.perf_counter()
    rows = baseline_table(tracks=args.tracks, runs=args.runs, seed=args.seed, plot=args.plot)
    if args.out:
        record = {"rows": rows, "provenance": provenance(time.perf_counter() - start, seed=args.seed)}
        Path(args.out).write_text(json.dumps(record, indent=2))
    print(json.dumps(rows, indent=2) if args.json else markdown_table(rows))
    return 0


def cmd_demos(args) -> int:
    import time
    from pathlib import Path

    from racelab.experiments.demos import collect_demonstrations, lap_time_stats, save_demonstrations
    from racelab.experiments.provenance import provenance

    start = time.perf_counter()
    data = collect_demonstrations(args.track, episodes=args.episodes, seed=args.seed)
    record = {**lap_time_stats(data), **provenance(time.perf_counter() - start, seed=args.seed)}
    data["meta"].update(record)
    save_demonstrations(data, args.out)
    Path(args.out).with_suffix(".json").write_text(json.dumps({**data["meta"], "file": Path(args.out).name}, indent=2))
    print(json.dumps(record, indent=2))
    return 0


def cmd_train(args) -> int:
    from racelab.experiments.training import train_run

    config = {"hidden": tuple(args.hidden), "batch_size": args.batch}
    if args.lam is not None:
        config["lam"] = args.lam
    if args.disc_hidden is not None:
        config["disc_hidden"] = tuple(args.disc_hidden)
    record = train_run(args.algorithm, args.env, args.track, args.steps, args.seed, args.out, demos=args.demos,
                       **config)
    print(json.dumps(record, indent=2))
    return 0


def cmd_evaluate(args) -> int:
    from racelab.experiments.training import evaluate_checkpoint

    result = evaluate_checkpoint(args.checkpoint, episodes=args.episodes)
    print_summary(result, result["checkpoint"], args.json)
    return 0


def cmd_sweep(args) -> int:
    from racelab.experiments.sweep import sweep

    sweep(args.experiment, jobs=args.jobs, steps=args.steps, only=args.only, backend=args.backend,
          dry_run=args.dry_run)
    return 0


def cmd_report(args) -> int:
    from racelab.experiments.sweep import report

    print(report(args.experiment, figures=args.figures))
    return 0


def cmd_grade(args) -> int:
    from racelab.course.report import print_report

    return print_report(args.chapter, args.notebook)


def cmd_quickstart(args) -> int:
    from racelab.experiments.quickstart import quickstart

    quickstart(track=args.track, out=args.out)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m racelab", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("quickstart", help="Follow the Gap and pure pursuit each drive a lap; lap times and a figure")
    p.add_argument("--track", default="default", help="track name or CSV path (default: %(default)s)")
    p.add_argument("--out", default="quickstart.png", help="figure to write (default: %(default)s)")
    p.set_defaults(func=cmd_quickstart)

    p = sub.add_parser("tracks", help="list the shipped tracks, or check track files")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.add_argument("--check", nargs="+", metavar="PATH", help="check track CSV files; exit 1 if any is broken")
    p.add_argument("--drive-all", metavar="DIR", help="lap every *_centerline.csv in DIR (racetrack-database layout) "
                                                      "with pure pursuit, Follow the Gap and MPC; a Markdown table")
    p.add_argument("--out", metavar="TABLE.md", help="with --drive-all: write the table here as tracks finish")
    p.add_argument("--jobs", type=int, default=1, help="with --drive-all: tracks driven at a time")
    p.set_defaults(func=cmd_tracks)

    p = sub.add_parser("drive", help="drive a track with a classical controller")
    p.add_argument("--controller", required=True, help="ftg, pure_pursuit or mpc")
    p.add_argument("--track", default="default", help="track name or CSV path")
    p.add_argument("--line", default="center",
                   help="reference line for pure_pursuit/mpc: center, race or a raceline CSV (F1TENTH format)")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--spawn", default="start", help="start (the start line) or random")
    p.add_argument("--car", default=None, help="f1tenth or deepracer (default: the track's own car)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", metavar="OUT.png", help="draw the trajectories coloured by speed")
    p.set_defaults(func=cmd_drive)

    p = sub.add_parser("baseline", help="every controller on paper 001's four tracks")
    p.add_argument("--tracks", nargs="+", default=None, help="default: columbia austria treitlstrasse ciirc")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead of a Markdown table")
    p.add_argument("--out", help="also write the rows and their provenance to this JSON file")
    p.add_argument("--plot", metavar="OUT.png", help="draw Follow the Gap and pure pursuit (racing line) runs per track")
    p.set_defaults(func=cmd_baseline)

    p = sub.add_parser("demos", help="record paper 000's MPC demonstrations on SparseRace-v0")
    p.add_argument("--track", required=True)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output .npz file")
    p.set_defaults(func=cmd_demos)

    p = sub.add_parser("train", help="train an agent of the SAC family (paper 000)")
    p.add_argument("algorithm", help="sac, sacfd, sacbc, sac_lambda or sac_d")
    p.add_argument("--env", default="racelab/SparseRace-v0")
    p.add_argument("--track", default="silverstone1967")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="run directory (model.pt, model.json, log.csv)")
    p.add_argument("--demos", help="demonstration file (default: data/demos/TRACK_mpc.npz)")
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256], help="hidden layer sizes")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--lam", type=float, default=None, help="sac_lambda's lambda (eq. 4)")
    p.add_argument("--disc-hidden", type=int, nargs="+", default=None,
                   help="sac_lambda's discriminator hidden layer sizes (default: SACConfig's (256, 256))")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="evaluate a trained checkpoint (same JSON as drive)")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("sweep", help="run an experiment's training runs, skipping those already recorded")
    p.add_argument("experiment", help="e.g. chapter08")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (local backend)")
    p.add_argument("--steps", type=int, default=None, help="env steps per run (default: the experiment's)")
    p.add_argument("--only", help="only the runs whose name contains this text")
    p.add_argument("--backend", default="local", help="local or ray")
    p.add_argument("--dry-run", action="store_true", help="list what would run")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("report", help="tabulate an experiment's recorded runs")
    p.add_argument("experiment")
    p.add_argument("--figures", metavar="DIR", help="also draw the figures (Fig. 4, 5b and 6 analogs) into DIR")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("grade", help="grade a chapter's exercises")
    p.add_argument("chapter", type=int, help="chapter number, e.g. 1")
    p.add_argument("--notebook", help="the saved notebook to grade (default: racelab's reference solutions)")
    p.set_defaults(func=cmd_grade)

    p = sub.add_parser("bench", help="environment steps per second")
    p.add_argument("cases", nargs="*", help="benchmarks to run (default: all)")
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:  # bad input: one clear line, no traceback
        print(f"error: {exc}", file=sys.stderr)
        return 2

