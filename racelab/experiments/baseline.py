"""The classical-control baseline table: every controller on paper 001's four tracks.

Paper 001 (Sec. 7) reports Follow the Gap completing Columbia and CIIRC, crashing in
Austria's sharp turns and sometimes in Treitlstrasse's chicane. Each run here starts from a
random place on its own line (a full lap from there) so that the runs differ.
"""
from __future__ import annotations

from racelab.experiments.drive import drive, summarise
from racelab.sim.track import load_track

PAPER001_TRACKS = ("columbia", "austria", "treitlstrasse", "ciirc")
CONFIGURATIONS = (("ftg", "center"), ("pure_pursuit", "center"), ("pure_pursuit", "race"), ("mpc", "center"),
                  ("mpc", "race"))


def baseline_table(tracks=None, runs: int = 5, seed: int = 0, plot: str | None = None,
                   env_kwargs: dict | None = None) -> list[dict]:
    """Rows of completion and lap times; with `plot`, a figure of every track's Follow the Gap runs
    above its pure-pursuit-on-the-racing-line runs (paper 001 Fig. 7.2 style). `env_kwargs`: further
    env arguments for every run, e.g. ``{"speed_limit_mps": 5.0}``."""
    rows, panels = [], {}
    for name in tracks or PAPER001_TRACKS:
        track = load_track(name)
        for controller, line in CONFIGURATIONS:
            episodes = drive(controller, track, line=line, episodes=runs, seed=seed, spawn="random",
                             env_kwargs=env_kwargs)
            row = summarise(track.name, controller, line, episodes)
            row.pop("episodes")
            rows.append(row)
            panels[(controller, line, name)] = (f"{controller} ({line}) on {name}", episodes, track)
    if plot:
        from racelab.experiments.plots import plot_trajectories

        names = tracks or PAPER001_TRACKS
        figure = [panels[("ftg", "center", n)] for n in names] + [panels[("pure_pursuit", "race", n)] for n in names]
        plot_trajectories(None, figure, plot, columns=len(names))
    return rows


def markdown_table(rows: list[dict]) -> str:
    def seconds(value):
        return "-" if value is None else f"{value:.2f}"

    lines = ["| track | controller | line | completed | mean lap s | min | max | progress |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['track']} | {r['controller']} | {r['line'] or '-'} | {100 * r['completion_rate']:.0f} % | "
                     f"{seconds(r['mean_lap_time_s'])} | {seconds(r['min_lap_time_s'])} | "
                     f"{seconds(r['max_lap_time_s'])} | {100 * r['mean_progress']:.0f} % |")
    return "\n".join(lines)
