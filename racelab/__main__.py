"""Command line: ``python -m racelab {quickstart,tracks,bench} ...`` (``--help`` on each)."""
from __future__ import annotations

import argparse
import json
import sys


def cmd_tracks(args) -> int:
    from racelab.track import TrackFileError, Track, load_track, track_names

    if args.check:
        status = 0
        for path in args.check:
            try:
                track = Track.from_csv(path)
            except TrackFileError as exc:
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
    from racelab import bench

    results = bench.run(steps=args.steps, cases=args.cases or None)
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for name, r in results.items():
            print(f"{name:<28}{r['steps_per_s']:>10.0f} steps/s  ({r['us_per_step']:.1f} us/step)")
    return 0


def cmd_quickstart(args) -> int:
    from racelab.quickstart import quickstart

    quickstart(track=args.track, out=args.out)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m racelab", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("quickstart", help="drive a lap on the default track and plot it")
    p.add_argument("--track", default="default", help="track name or CSV path (default: %(default)s)")
    p.add_argument("--out", default="quickstart.png", help="figure to write (default: %(default)s)")
    p.set_defaults(func=cmd_quickstart)

    p = sub.add_parser("tracks", help="list the shipped tracks, or check track files")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.add_argument("--check", nargs="+", metavar="PATH", help="check track CSV files; exit 1 if any is broken")
    p.set_defaults(func=cmd_tracks)

    p = sub.add_parser("bench", help="environment steps per second")
    p.add_argument("cases", nargs="*", help="benchmarks to run (default: all)")
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:  # bad input: one clear line, no traceback
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
