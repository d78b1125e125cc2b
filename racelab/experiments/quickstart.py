"""`python -m racelab quickstart`: Follow the Gap and pure pursuit each drive a lap, side by side."""
from __future__ import annotations

from racelab.experiments.drive import drive
from racelab.experiments.plots import plot_trajectories
from racelab.sim.track import load_track

RUNS = (("ftg", "center", "Follow the Gap (lidar only)"),
        ("pure_pursuit", "race", "Pure pursuit on the racing line"))


def quickstart(track: str = "default", out: str = "quickstart.png") -> dict:
    track_obj = load_track(track)
    print(f"track {track_obj.name}: {track_obj.length:.2f} m, {track_obj.min_width:.2f}-{track_obj.max_width:.2f} m "
          f"wide")
    panels, results = [], {}
    for controller, line, title in RUNS:
        episode = drive(controller, track_obj, line=line)[0]
        if episode.completed:
            outcome = f"lap time {episode.lap_time:.2f} s (simulated), top speed {episode.speed.max():.1f} m/s"
        else:
            outcome = f"no lap: {'crashed' if episode.crashed else 'stopped'} at {100 * episode.progress:.0f} % of the lap"
        print(f"{title:<34} {outcome}")
        panels.append((f"{title}\n" + (f"{episode.lap_time:.2f} s" if episode.completed else "no lap"), [episode]))
        results[controller] = episode
    plot_trajectories(track_obj, panels, out)
    print(f"wrote {out} (trajectories coloured by speed)")
    return results
