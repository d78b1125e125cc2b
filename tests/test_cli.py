"""The command line as a user runs it: python -m racelab ..."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from racelab.sim.track import load_track, track_names

ROOT = Path(__file__).resolve().parent.parent


def racelab(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "racelab", *args], cwd=cwd or ROOT, capture_output=True,
                          text=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"})


def test_tracks_json_lists_every_shipped_track():
    result = racelab("tracks", "--json")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)
    assert [r["name"] for r in rows] == track_names()
    for row in rows:
        assert set(row) == {"name", "length_m", "min_width_m", "max_width_m", "clockwise"}
        assert row["length_m"] == pytest.approx(load_track(row["name"]).length, abs=1e-3)


def test_tracks_check_accepts_a_good_file_and_names_the_line_of_a_broken_one(tmp_path):
    good = tmp_path / "good.csv"
    load_track("default").to_csv(good)
    assert racelab("tracks", "--check", str(good)).returncode == 0
    lines = good.read_text().splitlines()
    lines[5] = lines[5].replace(",", ", nan,", 1).rsplit(",", 1)[0]
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    result = racelab("tracks", "--check", str(bad))
    assert result.returncode == 1
    assert f"{bad}:6:" in result.stderr


def test_drive_json_has_the_documented_shape(tmp_path):
    out = tmp_path / "drive.png"
    result = racelab("drive", "--controller", "pure_pursuit", "--track", "ciirc", "--episodes", "2", "--json",
                     "--plot", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert {"track", "controller", "completion_rate", "mean_lap_time_s", "episodes"} <= set(summary)
    assert summary["track"] == "ciirc" and summary["completion_rate"] == 1.0
    assert len(summary["episodes"]) == 2
    assert set(summary["episodes"][0]) == {"completed", "lap_time_s", "progress", "crashed"}
    assert out.stat().st_size > 10_000


@pytest.mark.parametrize("args, message", [
    (("drive", "--controller", "lqr", "--track", "ciirc"), "valid names: ftg, pure_pursuit, mpc"),
    (("drive", "--controller", "ftg", "--track", "monaco"), "known tracks"),
    (("drive", "--controller", "pure_pursuit", "--line", "fast"), "valid lines"),
])
def test_bad_names_list_the_valid_ones(args, message):
    result = racelab(*args)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr


def test_quickstart_prints_lap_times_and_writes_the_figure(tmp_path):
    result = racelab("quickstart", "--out", "lap.png", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.count("lap time") == 2
    assert (tmp_path / "lap.png").stat().st_size > 10_000


def test_bench_prints_steps_per_second_json():
    result = racelab("bench", "physics_only", "f1tenth_lidar1080", "--steps", "300", "--json")
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    assert set(figures) == {"physics_only", "f1tenth_lidar1080"}
    assert all(np.isfinite(f["steps_per_s"]) and f["steps_per_s"] > 0 for f in figures.values())
