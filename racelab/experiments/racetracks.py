"""Every track of a racetrack database, lapped with no per-track tuning: `racelab tracks --drive-all DIR`.

DIR holds F1TENTH / TUM racetrack-database files: ``NAME_centerline.csv`` (the track) and, where
the database has one, ``NAME_raceline.csv`` (its own racing line with a speed profile). For each
track, from the start line at rest, one lap each of

- pure pursuit on racelab's minimum-curvature racing line,
- Follow the Gap (lidar only),
- the MPC on racelab's racing line,
- pure pursuit on the database's raceline, where the track has one (drawn toward the centerline
  until it keeps racelab's margin from the edges: `racelab.control.racing_line.within_margin`),

with the settings every other command uses (`racelab.experiments.drive`). Beside them: the lap
time racelab's speed profile plans for its line, t = sum_i 2 ds_i / (v_i + v_{i+1}), and the
same sum over the database raceline's own vx column (its planner's car and limits, not
racelab's, so it is a reference, not a like-for-like comparison).

The table is rewritten after every track, so a long run can be watched and a killed one keeps
what finished.
"""
from __future__ import annotations

import signal
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from racelab.control.racing_line import RacingLine
from racelab.experiments.drive import default_car, drive, reference_line
from racelab.experiments.provenance import git_commit
from racelab.sim.track import Track, TrackFileError
from racelab.sim.vehicle import vehicle_preset

CONTROLLERS = (("pure_pursuit", "race"), ("ftg", "center"), ("mpc", "race"))
HEADER = ("| track | length m | pure pursuit s | Follow the Gap s | MPC s | pure pursuit, database line s | "
          "racelab line planned s | database raceline vx s |")


def lap_cell(episode) -> str:
    """A lap time, or how far the car got and why it stopped."""
    if episode.completed:
        return f"{episode.lap_time:.2f}"
    why = "crash" if episode.crashed else "time out"
    return f"{why} at {100 * min(episode.progress, 1.0):.0f} %"


def drive_track(path: Path) -> dict:
    """One database track: lap times of every controller and of both lines' speed profiles."""
    name = path.name.removesuffix("_centerline.csv")
    track = Track.from_csv(path, name=name)
    car = vehicle_preset(default_car(track))
    row = {"track": name, "length_m": track.length, "planned_s": reference_line(track, car, "race").lap_time}
    for controller, line in CONTROLLERS:
        row[controller] = lap_cell(drive(controller, track, line=line)[0])
    raceline = path.with_name(f"{name}_raceline.csv")
    row["database_line"] = database_line_cell(track, raceline) if raceline.exists() else "-"
    row["database_s"] = RacingLine.from_csv(raceline).lap_time if raceline.exists() else None
    return row


def database_line_cell(track: Track, raceline: Path) -> str:
    """Pure pursuit's lap on the database's line, or why the line file is refused (the track still drives)."""
    try:
        return lap_cell(drive("pure_pursuit", track, line=str(raceline))[0])
    except TrackFileError as exc:
        return f"refused: {exc}"


def markdown(rows: list[dict]) -> str:
    lines = [HEADER, "| --- " * 8 + "|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['track']} | refused: {r['error']} | | | | | | |")
            continue
        database = "-" if r["database_s"] is None else f"{r['database_s']:.2f}"
        lines.append(f"| {r['track']} | {r['length_m']:.1f} | {r['pure_pursuit']} | {r['ftg']} | {r['mpc']} | "
                     f"{r['database_line']} | {r['planned_s']:.2f} | {database} |")
    return "\n".join(lines) + "\n"


def drive_all(directory: str | Path, out: str | Path | None = None, jobs: int = 1) -> list[dict]:
    """Drive every ``*_centerline.csv`` in `directory` or its folders (the f1tenth_racetracks layout has
    one per track), `jobs` tracks at a time; write the Markdown table to `out` each time a track
    finishes (rows in file-name order)."""
    paths = sorted(Path(directory).rglob("*_centerline.csv"), key=lambda p: p.name)
    if not paths:
        raise ValueError(f"{directory}: no *_centerline.csv files (racetrack-database layout)")
    rows, start, commit = {}, time.perf_counter(), git_commit()
    with ProcessPoolExecutor(max_workers=jobs, initializer=_end_with_parent) as pool:
        futures = {pool.submit(tabulated_track, path): path for path in paths}
        for future in as_completed(futures):
            rows[futures[future]] = future.result()
            if out:
                done = [rows[p] for p in paths if p in rows]
                Path(out).write_text(f"{markdown(done)}\n*{len(done)} of {len(paths)} tracks, "
                                     f"{time.perf_counter() - start:.0f} s wall time; made by `racelab tracks "
                                     f"--drive-all DIR --out {out} --jobs {jobs}` at commit {commit}, DIR holding "
                                     "the database's centerline and raceline CSVs.*\n")
    return [rows[p] for p in paths]


def _end_with_parent() -> None:
    """A pool worker's first act: ask Linux to end it when its parent ends (``PR_SET_PDEATHSIG``), so a
    killed `drive_all` leaves no worker driving on; elsewhere nothing is done."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def tabulated_track(path: Path) -> dict:
    """`drive_track`, or the reason the file is refused."""
    try:
        return drive_track(path)
    except TrackFileError as exc:
        return {"track": path.name, "error": str(exc)}
