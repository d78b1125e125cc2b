"""Command line: ``racelab {quickstart,tracks,env-args,drive,baseline,demos,train,evaluate,slim,sim2real,stress,sweep,report,
replay,trace,grade,site,bench}`` (``--help`` on each); ``python -m racelab ...`` is the same."""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

from racelab.agents.registry import ALGORITHMS


# ----------------------------------------------------------------------------------------------
# Argument checks: argparse types, so bad input is refused before any work starts
# ----------------------------------------------------------------------------------------------
def bounded(kind: type, low: float | None = None, high: float | None = None):
    """An argparse type: `kind` (int or float), finite, in [low, high] (None: unbounded)."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}")
        if not math.isfinite(value) or (low is not None and value < low) or (high is not None and value > high):
            span = (f"between {low:g} and {high:g}" if low is not None and high is not None
                    else f"at least {low:g}" if low is not None else f"at most {high:g}" if high is not None
                    else "finite")
            raise argparse.ArgumentTypeError(f"must be {span}, got {text}")
        return value
    parse.__name__ = kind.__name__  # argparse names the type in some messages
    return parse


positive_int = bounded(int, 1)
nonnegative_int = bounded(int, 0)


def unwritable(folder: Path) -> str | None:
    """Why a file cannot be made in `folder` (made first, if missing), or None if it can: the nearest
    existing folder on the way must be a folder we can write into (tried with a temporary file)."""
    try:
        while not folder.exists():
            folder = folder.parent
        if not folder.is_dir():
            return f"{folder} is a file, not a folder"
        with tempfile.TemporaryFile(dir=folder):
            return None
    except OSError as exc:
        return f"cannot write into the folder {folder} ({exc.strerror or exc})"


def output_file(text: str) -> str:
    """An argparse type: a file to write; its folder exists or can be made, and is writable."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder; give a file name")
    problem = unwritable(path.parent)
    if problem is None and path.exists() and not os.access(path, os.W_OK):
        problem = "the file is read-only"
    if problem:
        raise argparse.ArgumentTypeError(f"cannot write {text}: {problem}")
    return text


def output_dir(text: str) -> str:
    """An argparse type: a folder to write into; not a file, and it exists or can be made."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file; give a folder (it is made if missing)")
    problem = unwritable(path)
    if problem:
        raise argparse.ArgumentTypeError(f"cannot write into {text}: {problem}")
    return text


def figure_file(text: str) -> str:
    """An argparse type: an `output_file` in a format matplotlib writes (no suffix: PNG)."""
    from matplotlib.backend_bases import FigureCanvasBase

    suffix = Path(text).suffix.lstrip(".").lower()
    formats = FigureCanvasBase.get_supported_filetypes()
    if suffix and suffix not in formats:
        raise argparse.ArgumentTypeError(f"{text}: cannot draw a .{suffix} figure; use one of "
                                         f"{', '.join('.' + f for f in sorted(formats))}")
    return output_file(text)


def npz_file(text: str) -> str:
    """An argparse type: an `output_file` ending in .npz (numpy would append it otherwise)."""
    if Path(text).suffix != ".npz":
        raise argparse.ArgumentTypeError(f"{text}: a demonstration file must end in .npz")
    return output_file(text)


def json_object(text: str) -> dict:
    """An argparse type: a JSON object, e.g. '{"lidar_pool": 10}' (its values are checked where used)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not valid JSON ({err.msg} at character {err.pos}): {text}")
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object {{name: value, ...}}, got {text}")
    return value


def input_file(text: str) -> str:
    """An argparse type: a file that exists."""
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return text


def experiment_name(text: str) -> str:
    """An argparse type: the name of a chapter's experiment (`racelab.experiments.chapters`)."""
    from racelab.experiments.chapters import NAMES

    if text not in NAMES:
        raise argparse.ArgumentTypeError(f"unknown experiment {text!r}; known: {', '.join(NAMES)}")
    return text


def cmd_env_args(args) -> int:
    from racelab.envs import generated_tracks
    from racelab.envs.env import ARGUMENTS, documented_arguments
    from racelab.envs.setups import SETUP_ARGUMENTS

    for name, doc in documented_arguments().items():
        unit = "" if doc["unit"] == "-" else f", {doc['unit']}"
        print(f"{name} ({doc['type']}{unit}; default {doc['default']}): {doc['meaning']}. Allowed: {ARGUMENTS[name].allowed}")
    for where, rules in (("the setups (racelab/envs/setups.py)", SETUP_ARGUMENTS),
                         ("the track generator (racelab/envs/generated_tracks.py)", generated_tracks.ARGUMENTS)):
        for name, rule in rules.items():
            print(f"{name} ({where}). Allowed: {rule.allowed}")
    return 0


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
            elif "s_per_update" in r:
                print(f"{name:<28}{r['s_per_update']:>10.3f} s per update ({r['cpu_s_per_update']:.3f} s CPU, "
                      f"{r['ms_per_act']:.2f} ms per act, {r['torch_threads']} torch thread(s))")
            elif "decisions_per_s" in r:
                parts = ", ".join(f"{part} {ms:.2f}" for part, ms in r["ms_per_decision"].items())
                print(f"{name:<28}{r['decisions_per_s']:>10.1f} decisions/s  (ms per decision: {parts}; "
                      f"loop overhead {100 * r['loop_overhead']:.0f} %)")
            elif name == bench.CNN_CASE:
                for run, v in r.items():
                    print(f"{name + ' ' + run:<34}{v['ms_per_update']:>8.2f} ms per batch-64 update, "
                          f"{v['ms_per_act']:.3f} ms per act (outputs within {v['max_output_difference']:.1e} of fp32)")
            elif "us_per_call_median" in r:
                extra = f", median QP solve {r['solve_ms_median']:.2f} ms" if "solve_ms_median" in r else ""
                print(f"{name:<28}{r['us_per_call_median']:>10.1f} us per call (median){extra}")
            else:  # e.g. generated_reset: its figures as they are
                print(f"{name:<28}" + ", ".join(f"{k} {v}" for k, v in r.items()))
    return 0


def cmd_drive(args) -> int:
    from racelab.experiments.drive import drive, summarise
    from racelab.sim.track import load_track

    track = load_track(args.track)
    runs = drive(args.controller, track, line=args.line, episodes=args.episodes, seed=args.seed, spawn=args.spawn,
                 car=args.car, env_kwargs=args.env_kwargs)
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

    from racelab.experiments.baseline import baseline_table, markdown_table
    from racelab.experiments.provenance import provenance

    start = time.perf_counter()
    rows = baseline_table(tracks=args.tracks, runs=args.runs, seed=args.seed, plot=args.plot,
                          env_kwargs=args.env_kwargs)
    if args.out:
        record = {"rows": rows, "provenance": provenance(time.perf_counter() - start, seed=args.seed)}
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=2))
    print(json.dumps(rows, indent=2) if args.json else markdown_table(rows))
    return 0


def cmd_calibrate(args) -> int:
    import time

    from racelab.experiments.carracing_calibration import calibration_report, need_box2d, report_lines
    from racelab.experiments.provenance import provenance

    need_box2d()
    start = time.perf_counter()
    report = calibration_report(range(args.seed, args.seed + args.tracks), discrete=args.discrete)
    report["provenance"] = provenance(time.perf_counter() - start, seed=args.seed)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2) if args.json else "\n".join(report_lines(report)))
    return 0


def cmd_replay(args) -> int:
    from racelab.experiments import replay

    stale = 0
    for path in args.files:
        found = replay.check(path, episodes=args.episodes, rows=args.rows, write=args.write)
        stale += bool(found)
        if not found:
            print(f"{path}: replays")
            continue
        more = f" (and {len(found) - 3} more)" if len(found) > 3 else ""
        print(f"{path}: {'re-made' if args.write else 'differs'}: {'; '.join(found[:3])}{more}")
    if stale and not args.write:
        print(f"{stale} of {len(args.files)} evaluations differ from today's code (`racelab replay --write` re-makes them)")
    return 1 if stale and not args.write else 0


def cmd_trace(args) -> int:
    from racelab.experiments import determinism
    from racelab.paths import repo_relative

    if args.write:
        made = determinism.write()
        print(f"wrote {len(made['traces'])} traces to {repo_relative(determinism.TRACES_FILE)} ({made['machine']})")
        return 0
    before = determinism.recorded()
    today = determinism.traces(seeds=before.get("seeds"), steps=before.get("steps"))
    differ = determinism.changed(today, before["traces"])
    for key in sorted(today):
        print(f"{key}: {today[key]}" + (f" (recorded {before['traces'].get(key, 'none')})" if key in differ else ""))
    if differ:
        print(f"{len(differ)} of {len(today)} traces differ from {determinism.TRACES_FILE.name} (made on "
              f"{before.get('machine', 'an unrecorded machine')}; this is {determinism.machine()}): a change that alters "
              "these episodes needs a new env version or its shipped results re-made; then `racelab trace --write`")
    return 1 if differ else 0


def cmd_demos(args) -> int:
    import time

    from racelab.experiments.demos import collect_mpc_demonstrations, lap_time_stats, save_demonstrations
    from racelab.experiments.provenance import provenance

    start = time.perf_counter()
    data = collect_mpc_demonstrations(args.track, episodes=args.episodes, seed=args.seed)
    record = {**lap_time_stats(data), **provenance(time.perf_counter() - start, seed=args.seed)}
    data["meta"].update(record)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    save_demonstrations(data, args.out)
    Path(args.out).with_suffix(".json").write_text(json.dumps({**data["meta"], "file": Path(args.out).name}, indent=2))
    print(json.dumps(record, indent=2))
    return 0


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """One option per field of each registered algorithm's config dataclass (`racelab.agents.registry`:
    SACConfig, TD3Config, PPOConfig, DQNConfig, DreamerConfig; but `variant`: the algorithm sets it), named
    after the field, with the help text and bounds (or choices) of the field's metadata (a field several
    have, such as ``gamma``, is one option, its help naming each default). An option left out keeps the
    dataclass default; one the algorithm's agent lacks is refused by `train_run`."""
    import types
    import typing
    from dataclasses import fields

    from racelab.agents.registry import ALGORITHMS, config_classes

    users = config_classes()
    # a config class one algorithm uses is labelled with its name in the help; SACConfig, which five share, is not
    classes = {cls: names[0] if len(names) == 1 else "" for cls, names in users.items()}
    where = ", ".join(f"{cls.__name__} ({ALGORITHMS[names[0]].module.replace('.', '/')}.py)" for cls, names in users.items())
    group = parser.add_argument_group(f"agent options: the fields of {where}; each defaults to the dataclass' value")
    seen = {"variant"}
    for config_class, owner in classes.items():
        hints = typing.get_type_hints(config_class)
        for f in fields(config_class):
            if f.name in seen:
                continue
            seen.add(f.name)
            kind, extra = hints[f.name], {}
            if isinstance(kind, types.UnionType):  # X | None: the command line can only give an X
                kind = next(k for k in typing.get_args(kind) if k is not type(None))
            if typing.get_origin(kind) is tuple:  # tuple[int, ...]: one or more values
                kind, extra = typing.get_args(kind)[0], {"nargs": "+"}
            if kind is bool:
                extra = {"action": argparse.BooleanOptionalAction}
            elif "choices" in f.metadata:
                extra = {"choices": f.metadata["choices"]}
            else:
                extra["type"] = bounded(kind, f.metadata.get("min"), f.metadata.get("max"))
                extra["metavar"] = f.name.upper()
            others = [(name, g.default) for cls, name in classes.items() if cls is not config_class
                      for g in fields(cls) if g.name == f.name and name]
            defaults = "; ".join([f"default: {f.default}"] + [f"{name}: {d}" for name, d in others if d != f.default])
            help_text = f"{owner + ': ' if owner else ''}{f.metadata['help']} ({defaults})".replace("%", "%%")
            group.add_argument(f"--{f.name.replace('_', '-')}", *CONFIG_ALIASES.get(f.name, ()),
                               dest=f"config.{f.name}", default=argparse.SUPPRESS, help=help_text, **extra)


CONFIG_ALIASES = {"batch_size": ("--batch",)}  # option names from before every field had its own


def config_from(args) -> dict:
    """The SACConfig fields given on the command line."""
    given = {k.removeprefix("config."): v for k, v in vars(args).items() if k.startswith("config.")}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in given.items()}


def cmd_train(args) -> int:
    from racelab.experiments.resume import resume_run
    from racelab.experiments.training import train_run

    every = {} if args.checkpoint_every is None else {"resume_every": args.checkpoint_every}
    if args.resume is not None:
        if args.algorithm is not None or args.out is not None:
            raise ValueError("--resume DIR continues the run in DIR with its own configuration: give no algorithm "
                             "or --out with it")
        print(json.dumps(resume_run(args.resume, **every), indent=2))
        return 0
    if args.algorithm is None or args.out is None:
        raise ValueError("give an algorithm and --out DIR (or --resume DIR)")
    if args.curriculum is not None:
        from racelab.experiments.curriculum import train_curriculum_run

        if args.track is not None:
            raise ValueError("--curriculum names the tracks of its stages: give no --track with it")
        record = train_curriculum_run(args.curriculum, args.steps, args.seed, args.out, args.algorithm, args.env,
                                      replace=args.replace, env_kwargs=args.env_kwargs, **every, **config_from(args))
        print(json.dumps(record, indent=2))
        return 0
    from racelab.envs import carracing
    from racelab.envs.generated_tracks import ENV_ID, GENERATED
    from racelab.experiments.training import NEW_TRACK_IDS
    from racelab.sim.track import load_track

    track = args.track or (GENERATED if args.env in (ENV_ID, carracing.ENV_ID) else "silverstone1967")
    if not (args.env in NEW_TRACK_IDS and track == GENERATED):
        load_track(track)  # an unknown track fails here, before the run directory is made
    config = config_from(args)
    record = train_run(args.algorithm, args.env, track, args.steps, args.seed, args.out, demos=args.demos,
                       replace=args.replace, env_kwargs=args.env_kwargs, **every, **config)
    print(json.dumps(record, indent=2))
    return 0


def cmd_evaluate(args) -> int:
    from racelab.experiments.training import evaluate_checkpoint

    result = evaluate_checkpoint(args.checkpoint, episodes=args.episodes, seed=args.seed, track=args.track,
                                 env_kwargs=args.env_kwargs, sampled=args.sampled, distinct_tracks=args.distinct_tracks)
    print_summary(result, result["checkpoint"], args.json)
    return 0


def cmd_slim(args) -> int:
    from racelab.experiments.training import slim_checkpoint

    if Path(args.out).resolve() == Path(args.checkpoint).resolve():
        raise ValueError(f"--out {args.out} is the checkpoint itself; write the slim copy beside it")
    path = slim_checkpoint(args.checkpoint, args.out, half=args.half)
    print(f"{path}: {path.stat().st_size / 1e6:.1f} MB (from {Path(args.checkpoint).stat().st_size / 1e6:.1f} MB)")
    return 0


def driver_checkpoint(text: str) -> tuple[str, str]:
    """A sim2real --checkpoint NAME=PATH."""
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=PATH (e.g. td3=data/runs/chapter06/td3_3mps_ciirc_s0/"
                                         f"model.pt)")
    if name == "ftg":
        raise argparse.ArgumentTypeError("the name ftg is Follow the Gap's, which is always driven; name the checkpoint "
                                         "otherwise")
    return name, input_file(path)


def cmd_site(args) -> int:
    from racelab.course.site import build

    print(f"built {build(args.out)}")
    return 0


def cmd_stress(args) -> int:
    from racelab.experiments import stress

    result = stress.stress(args.checkpoints, ftg=args.ftg, episodes=args.episodes, seed=args.seed)
    if args.out:
        from racelab.atomic import write_text

        write_text(Path(args.out), json.dumps(result, indent=2) + "\n")
    print(stress.markdown(result))
    return 0


def cmd_sim2real(args) -> int:
    from racelab.experiments import sim_to_real

    drivers = {sim_to_real.FTG: None, **dict(args.checkpoint or ())}
    result = sim_to_real.sim_to_real(drivers, tracks=args.tracks, episodes=args.episodes,
                                     sweep_episodes=args.sweep_episodes, sweep_track=args.sweep_track)
    if args.out:
        from racelab.atomic import write_text

        write_text(Path(args.out), json.dumps(result, indent=2) + "\n")
    if args.figure and "degradation" in result:
        sim_to_real.plot_degradation(result, args.figure)
    print(sim_to_real.markdown(result))
    return 0


def cmd_sweep(args) -> int:
    from racelab.experiments import chapters
    from racelab.experiments.runner import sweep

    sweep(args.experiment, chapters.grid(args.experiment, args.steps), jobs=args.jobs, only=args.only,
          backend=args.backend, dry_run=args.dry_run, replace=args.replace)
    return 0


def cmd_report(args) -> int:
    from racelab.experiments import chapters
    from racelab.experiments.records import RUNS_DIR, recorded_runs

    if args.reward_hack:
        if args.experiment != "chapter05":
            raise ValueError(f"--reward-hack measures paper 002's reward (chapter05), not {args.experiment}")
        from racelab.experiments.chapters import chapter05

        print(f"wrote {chapter05.write_reward_hack()}")
        return 0
    if not recorded_runs(args.experiment):
        raise ValueError(f"no recorded run of {args.experiment} in {RUNS_DIR / args.experiment}; "
                         f"python -m racelab sweep {args.experiment} makes them")
    chapter = chapters.chapter(args.experiment)
    print(chapter.report())
    if args.figures:
        for path in chapter.figures(args.figures).values():
            print(f"wrote {path}")
    return 0


def cmd_grade(args) -> int:
    from racelab.course.report import print_report

    return print_report(args.chapter, args.notebook, args.reference)


def cmd_quickstart(args) -> int:
    from racelab.experiments.quickstart import quickstart

    quickstart(track=args.track, out=args.out)
    return 0


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2), and options added when the command is used
    (`late_options`: those that need a slow import, such as torch for SACConfig)."""

    def __init__(self, *args, late_options=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.late_options = late_options

    def parse_known_args(self, args=None, namespace=None):
        if self.late_options is not None:
            add, self.late_options = self.late_options, None
            add(self)
        return super().parse_known_args(args, namespace)

    def error(self, message):
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> Parser:
    parser = Parser(prog="racelab", description=__doc__)
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("quickstart", help="Follow the Gap and pure pursuit each drive a lap; lap times and a figure")
    p.add_argument("--track", default="default", help="track name or CSV path (default: %(default)s)")
    p.add_argument("--out", type=figure_file, default="quickstart.png", help="figure to write (default: %(default)s)")
    p.set_defaults(func=cmd_quickstart)

    p = sub.add_parser("env-args", help="every env argument --env-kwargs takes: its type, unit, default, meaning and "
                       "what is allowed (RaceEnv's docstring and rule table, the setups', the track generator's)")
    p.set_defaults(func=cmd_env_args)

    p = sub.add_parser("tracks", help="list the shipped tracks, or check track files")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.add_argument("--check", nargs="+", metavar="PATH", help="check track CSV files; exit 1 if any is broken")
    p.add_argument("--drive-all", metavar="DIR", help="lap every *_centerline.csv in DIR (racetrack-database layout) "
                                                      "with pure pursuit, Follow the Gap and MPC; a Markdown table")
    p.add_argument("--out", metavar="TABLE.md", type=output_file,
                   help="with --drive-all: write the table here as tracks finish")
    p.add_argument("--jobs", type=positive_int, default=1, help="with --drive-all: tracks driven at a time")
    p.set_defaults(func=cmd_tracks)

    p = sub.add_parser("drive", help="drive a track with a classical controller")
    p.add_argument("--controller", required=True, help="ftg, pure_pursuit or mpc")
    p.add_argument("--track", default="default", help="track name or CSV path")
    p.add_argument("--line", default="center",
                   help="reference line for pure_pursuit/mpc: center, race or a raceline CSV (F1TENTH format)")
    p.add_argument("--episodes", type=positive_int, default=1)
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--spawn", default="start", help="start (the start line) or random")
    p.add_argument("--car", default=None, help="f1tenth or deepracer (default: the track's own car)")
    p.add_argument("--env-kwargs", type=json_object, default={}, metavar="JSON",
                   help='further env arguments, e.g. \'{"speed_limit_mps": 5.0}\'')
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", type=figure_file, metavar="OUT.png", help="draw the trajectories coloured by speed")
    p.set_defaults(func=cmd_drive)

    p = sub.add_parser("baseline", help="every controller on paper 001's four tracks")
    p.add_argument("--tracks", nargs="+", default=None, help="default: columbia austria treitlstrasse ciirc")
    p.add_argument("--runs", type=positive_int, default=5)
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--env-kwargs", type=json_object, default={}, metavar="JSON",
                   help='further env arguments for every run, e.g. \'{"speed_limit_mps": 5.0}\'')
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead of a Markdown table")
    p.add_argument("--out", type=output_file, help="also write the rows and their provenance to this JSON file")
    p.add_argument("--plot", type=figure_file, metavar="OUT.png",
                   help="draw Follow the Gap and pure pursuit (racing line) runs per track")
    p.set_defaults(func=cmd_baseline)

    p = sub.add_parser("calibrate", help="TileRace-v1 beside Gymnasium's CarRacing-v3: sizes, speeds and the same "
                       "driver's scores on both (Box2D, in requirements.txt)")
    p.add_argument("--tracks", type=positive_int, default=10, help="track seeds per env (default 10)")
    p.add_argument("--seed", type=bounded(int, 0), default=0, help="the first track seed (default 0)")
    p.add_argument("--discrete", action="store_true", help="also drive with the five discrete actions")
    p.add_argument("--out", type=output_file, metavar="FILE", help="also write the report as JSON")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("replay", help="replay recorded evaluations (eval*.json) on today's code, episode by episode, "
                       "and sim2real or stress tables row by row (exit 1 where one differs)")
    p.add_argument("files", nargs="+", metavar="EVAL.json")
    p.add_argument("--episodes", type=positive_int, help="replay only each evaluation's first N episodes")
    p.add_argument("--rows", type=positive_int, help="replay only each table's first N rows")
    p.add_argument("--write", action="store_true", help="re-make each file that differs, from today's code")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("trace", help="digest every env id's seeded episodes and compare them with "
                       "data/results/determinism_traces.json (exit 1 where they differ)")
    p.add_argument("--write", action="store_true", help="write today's traces to the file instead")
    p.set_defaults(func=cmd_trace)

    p = sub.add_parser("demos", help="record paper 000's MPC demonstrations on SparseRace-v0")
    p.add_argument("--track", required=True)
    p.add_argument("--episodes", type=positive_int, default=20)
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--out", type=npz_file, required=True, help="output .npz file (its record: the same name, .json)")
    p.set_defaults(func=cmd_demos)

    p = sub.add_parser("train", help="train an agent of the SAC family (paper 000), TD3 or Dreamer (paper 001), PPO "
                       "(paper 002) or DQN (paper 003)",
                       late_options=add_config_options)
    p.add_argument("algorithm", nargs="?", help=f"one of {', '.join(ALGORITHMS)} (racelab/agents/registry.py)")
    p.add_argument("--env", default="racelab/SparseRace-v0")
    p.add_argument("--track", help="track name or CSV path (default: silverstone1967); with --env "
                   "racelab/F1TenthGenerated-v0 only \"generated\", its default: a new track every episode (racelab/TileRace-v0 "
                   "takes it too; racelab/CarRacingFrames-v0 only it)")
    p.add_argument("--steps", type=positive_int, default=100_000)
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--out", type=output_dir, help="run directory (model.pt, model.json, log.csv); an interrupted run "
                   "of the same configuration there continues")
    p.add_argument("--demos", type=input_file, help="demonstration file (default: data/demos/TRACK_mpc.npz)")
    p.add_argument("--resume", metavar="DIR", type=output_dir,
                   help="continue the interrupted run in DIR with its own configuration")
    p.add_argument("--replace", action="store_true",
                   help="replace a run of another configuration recorded in --out (kept until the new run ends)")
    p.add_argument("--env-kwargs", type=json_object, default=None, metavar="JSON",
                   help='env arguments beyond the track, e.g. \'{"lidar_pool": 10, "action_repeat": 4}\' (each one and '
                   'what it allows: racelab env-args)')
    p.add_argument("--curriculum", metavar="NAME", help="train ppo on racelab/DeepRacer-v1 (or v0) through a curriculum's "
                   "stages (paper, none or hazards; racelab/experiments/curriculum.py), --steps in all")
    p.add_argument("--checkpoint-every", type=positive_int, default=None, metavar="N",
                   help="env steps between resume checkpoints (written at an episode's end; default: 5000)")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="evaluate a trained checkpoint (same JSON as drive)")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--episodes", type=positive_int, default=20)
    p.add_argument("--seed", type=bounded(int, 0, 2**31 - 1), default=10_000,
                   help="episode k is reset with seed + k (default 10000, the recorded evaluations' seed; another "
                   "seed draws fresh episodes)")
    p.add_argument("--track", help="evaluate on this track name or CSV file (default: the checkpoint's, if shipped)")
    p.add_argument("--env-kwargs", type=json_object, default=None, metavar="JSON",
                   help='env arguments over the checkpoint\'s own, e.g. \'{"lidar_noise_std": 0.05}\' (each one and '
                   'what it allows: racelab env-args)')
    p.add_argument("--sampled", action="store_true", help="draw each action from the policy's distribution (PPO, "
                   "SAC) instead of taking its mode; seeded per episode")
    p.add_argument("--distinct-tracks", action="store_true", help="on generated tracks: one track per episode, "
                   "their seeds drawn without replacement from the env's track_seeds")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("slim", help="copy a checkpoint without its optimiser states (and in float16): the file "
                                    "to ship for evaluation")
    p.add_argument("checkpoint")
    p.add_argument("--out", required=True, help="the slim checkpoint to write")
    p.add_argument("--half", action="store_true", help="store the weights in float16 (evaluate the copy itself: "
                                                       "a policy's actions can change)")
    p.set_defaults(func=cmd_slim)

    p = sub.add_parser("sim2real", help="paper 001's Table 7.1 analog: Follow the Gap and checkpoints in the nominal "
                       "sim and the real-car variant, and the degradation as each real-car effect is swept")
    p.add_argument("--checkpoint", type=driver_checkpoint, action="append", metavar="NAME=PATH",
                   help="an agent to drive besides Follow the Gap (repeatable), e.g. td3=DIR/model.pt")
    p.add_argument("--tracks", nargs="+", default=["ciirc"], help="default: ciirc (paper 001's real track)")
    p.add_argument("--episodes", type=positive_int, default=5, help="episodes per driver, track and setting")
    p.add_argument("--sweep-episodes", type=positive_int, default=3, help="episodes per degradation point")
    p.add_argument("--sweep-track", help="also sweep each real-car effect alone on this track, one every driver laps "
                   "in the nominal sim (default: no sweep)")
    p.add_argument("--out", type=output_file, help="write both tables and their provenance to this JSON file")
    p.add_argument("--figure", type=figure_file, metavar="OUT.png", help="draw the degradation sweep")
    p.set_defaults(func=cmd_sim2real)

    p = sub.add_parser("site", help="build the course site (the README, the notebooks as committed, the results and "
                       "reference pages) with MkDocs into a folder; open its index.html")
    p.add_argument("--out", type=output_dir, default="site", help="the folder to build into (default: site)")
    p.set_defaults(func=cmd_site)

    p = sub.add_parser("stress", help="each checkpoint's breaking points on its own track: the lidar noise, action "
                       "delay and friction at which it stops lapping")
    p.add_argument("checkpoints", nargs="+", type=input_file, metavar="CHECKPOINT", help="e.g. DIR/model.pt")
    p.add_argument("--ftg", action="store_true", help="also Follow the Gap at 3 m/s on each of their tracks")
    p.add_argument("--episodes", type=positive_int, default=10, help="episodes per point (default: 10)")
    p.add_argument("--seed", type=nonnegative_int, default=30_000, help="reset seed of each point's first episode (default: 30000)")
    p.add_argument("--out", type=output_file, help="write the points and breaking points to this JSON file")
    p.set_defaults(func=cmd_stress)

    p = sub.add_parser("sweep", help="run an experiment's training runs, skipping those already recorded")
    p.add_argument("experiment", type=experiment_name, help="e.g. chapter08")
    p.add_argument("--jobs", type=positive_int, default=2, help="runs at a time (local backend)")
    p.add_argument("--steps", type=positive_int, default=None, help="env steps per run (default: the experiment's)")
    p.add_argument("--only", help="only the runs whose name contains this text")
    p.add_argument("--backend", default="local", help="local or ray")
    p.add_argument("--dry-run", action="store_true", help="list what would run")
    p.add_argument("--replace", action="store_true", help="run again the runs whose directories record another configuration")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("report", help="tabulate an experiment's recorded runs")
    p.add_argument("experiment", type=experiment_name, help="e.g. chapter08")
    p.add_argument("--figures", type=output_dir, metavar="DIR",
                   help="also draw the figures (chapter08: Fig. 4, 5b and 6 analogs; chapter06: curves, cross-track, "
                   "TD3 against FTG, the [1, 1] collapse, the ablations; chapter04: Table III, curves, ablations; chapter05: its Fig. 4 analog, the 3x3 grids, "
                   "curves, trajectories, the reward hack; chapter07: curves against steps and minutes, cross-track, "
                   "sim-to-real, degradation, imagined lidar) into DIR")
    p.add_argument("--reward-hack", action="store_true",
                   help="chapter05: measure how paper 002's reward pays slow laps and circling (scripted drivers, "
                   "about a minute) into data/results/chapter05_reward_hack.json, instead of the report")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("grade", help="grade a chapter's exercises")
    p.add_argument("chapter", type=int, help="chapter number, e.g. 1")
    p.add_argument("--notebook", metavar="PATH",
                   help="the saved notebook to grade (default: the chapter's notebook in notebooks/)")
    p.add_argument("--reference", action="store_true", help="grade racelab's own solutions instead")
    p.set_defaults(func=cmd_grade)

    p = sub.add_parser("bench", help="environment steps per second")
    p.add_argument("cases", nargs="*", help="benchmarks to run (default: all)")
    p.add_argument("--steps", type=positive_int, default=20000)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    for p in sub.choices.values():  # --debug also after the command; SUPPRESS keeps the top level's value
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show the traceback of an error")
    return parser


def one_line(exc: BaseException) -> str:
    """An error as one line: racelab's bad-input errors (ValueError, FileNotFoundError) carry their own
    message; anything else is named, with how to see more."""
    text = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    if isinstance(exc, (ValueError, FileNotFoundError)):
        return text
    return f"{type(exc).__name__}: {text} (--debug shows the traceback)"


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit status: 0, 2 for any error (one line on stderr, no
    traceback unless --debug), or the command's own (tracks --check, grade)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as stop:  # --help (0), or a usage error already printed on one line (2)
        return stop.code if isinstance(stop.code, int) else 2
    try:
        return args.func(args)
    except (Exception, KeyboardInterrupt) as exc:
        if args.debug:
            raise
        interrupted = isinstance(exc, KeyboardInterrupt)
        print(f"error: {(str(exc) or 'interrupted') if interrupted else one_line(exc)}", file=sys.stderr)
        return 2
