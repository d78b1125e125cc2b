"""Held-out stress (racelab.experiments.stress): breaking points from the points, the table, and the command."""
import json

import pytest

from racelab import cli
from racelab.experiments import stress


def points(driver, effect, completions, values=None):
    values = values or stress.STRESS[effect][:len(completions)]
    return [{"driver": driver, "track": "ciirc", "setting": effect, "value": v, "completion_rate": c,
             "mean_lap_time_s": 12.0 if c else None, "mean_progress": 1.0, "episodes": 10}
            for v, c in zip(values, completions)]


def test_the_breaking_point_is_the_first_value_lapped_in_fewer_than_half_the_episodes():
    noise = points("a", "lidar_noise_std", [1.0, 1.0, 0.5, 0.4, 1.0])
    assert stress.breaking_point(noise) == {"holds": 0.05, "breaks": 0.1}  # holding again later does not count
    assert stress.breaking_point(points("a", "friction_scale", [0.2, 1.0])) == {"holds": None, "breaks": 1.0}
    assert stress.breaking_point(points("a", "action_delay_s", [1.0, 0.6])) == {"holds": 0.04, "breaks": None}


def test_seeds_are_grouped_by_their_run_name():
    assert stress.group_name("td3_3mps_ciirc_s3") == "td3_3mps_ciirc"
    assert stress.group_name("dreamer_3mps_ciirc_s0:best") == "dreamer_3mps_ciirc:best"
    assert stress.driver_name("data/runs/chapter07/dreamer_3mps_ciirc_s0/best.pt") == "dreamer_3mps_ciirc_s0:best"


def test_the_table_gives_the_seeds_median_range_and_the_ones_that_hold_or_never_lap():
    found = (points("td3_s0", "lidar_noise_std", [1, 1, 1, 0]) + points("td3_s1", "lidar_noise_std", [1, 1, 1, 1, 1, 0])
             + points("td3_s2", "lidar_noise_std", [1] * 8) + points("td3_s3", "lidar_noise_std", [0]))
    result = {"sweeps": {"lidar_noise_std": list(stress.STRESS["lidar_noise_std"])},
              "breaking_points": stress.breaking_points(found)}
    row = stress.markdown(result).splitlines()[2]
    assert row == "| td3 | ciirc | 0.15 (0.1-0.2) in 2; holds to 0.5 in 1; no lap in 1 (4 seeds) |"


@pytest.mark.timeout(120)
def test_stress_drives_a_checkpoint_and_follow_the_gap_on_its_track(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(stress, "STRESS", {"friction_scale": (1.0, 0.2), "action_delay_s": (0.0,)})
    checkpoint = "data/runs/chapter06/td3_3mps_ciirc_s0/model.pt"
    out = tmp_path / "stress.json"
    assert cli.main(["stress", checkpoint, "--ftg", "--episodes", "1", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result["drivers"]) == {"td3_3mps_ciirc_s0", "ftg_ciirc"}
    assert result["drivers"]["td3_3mps_ciirc_s0"] == {"checkpoint": checkpoint, "track": "ciirc"}
    assert len(result["points"]) == 2 * 3 and result["seed"] == stress.STRESS_SEED
    friction = {b["driver"]: b for b in result["breaking_points"] if b["effect"] == "friction_scale"}
    assert friction["ftg_ciirc"]["holds"] == 1.0  # Follow the Gap laps CIIRC at full grip
    assert "| ftg_ciirc | ciirc |" in capsys.readouterr().out
