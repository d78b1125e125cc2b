"""Chapter 07: the Dreamer grid, the sim-to-real tables, the world-model diagnostics and the report."""
import csv
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import racelab.experiments.records as records_module
from racelab.agents.dreamer import Dreamer, DreamerConfig
from racelab.cli import main
from racelab.envs.setups import DOMAIN_RANDOMIZED, REAL_CAR
from racelab.experiments import imagination, sim_to_real
from racelab.experiments.chapters import chapter06, chapter07
from racelab.experiments.chapters.chapter06 import PAPER001_TRACKS, SLOW_ENV, SLOW_LIMIT_MPS, SLOW_TAG
from racelab.experiments.chapters.chapter07 import CHAPTER07_TRACKS, DREAMER_ENV, grid as chapter07_grid
from racelab.experiments.runner import HEADLINE_SEEDS, train_command
from racelab.experiments.training import evaluate_checkpoint, train_run

TINY = dict(deter=8, stoch=4, units=8, batch_size=2, batch_length=8, horizon=4, learning_starts=40, update_every=20,
            gradient_steps=1)


def test_the_grid_trains_dreamer_at_3mps_on_two_tracks_and_evaluates_everywhere_and_in_the_real_car():
    runs = chapter07_grid()
    dreamer = [r for r in runs if r.algorithm == "dreamer" and r.tag == SLOW_TAG]
    assert sorted((r.track, r.seed) for r in dreamer) == sorted((t, s) for t in CHAPTER07_TRACKS for s in HEADLINE_SEEDS)
    assert all(r.identity["env_kwargs"] == DREAMER_ENV for r in dreamer)
    assert DREAMER_ENV == {k: v for k, v in SLOW_ENV.items() if k != "frame_stack"} and "frame_stack" not in DREAMER_ENV
    files = [e[1] for e in dreamer[0].evaluations]
    assert files[-1] == "eval.json" and {f"eval_on_{t}.json" for t in PAPER001_TRACKS} <= set(files)
    assert {f"eval_real_on_{t}.json" for t in PAPER001_TRACKS} <= set(files)
    real = next(e for e in dreamer[0].evaluations if e[1] == "eval_real_on_ciirc.json")
    assert real[3] == REAL_CAR
    randomized = [r for r in runs if r.tag.endswith("dr")]
    assert sorted(r.algorithm for r in randomized) == ["dreamer", "td3"]
    as_json = json.loads(json.dumps(DOMAIN_RANDOMIZED))  # the recorded form: ranges as lists
    assert all(r.identity["env_kwargs"] == {**(DREAMER_ENV if r.algorithm == "dreamer" else SLOW_ENV), **as_json}
               for r in randomized)
    assert {r.steps for r in dreamer} == {20_000} and next(r for r in randomized if r.algorithm == "td3").steps == 100_000
    command = train_command("chapter07", dreamer[0])
    assert command[command.index("--imagine-starts") + 1] == "128" and len({r.name for r in runs}) == len(runs)


def test_the_sweep_lists_chapter07(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)  # none recorded
    assert main(["sweep", "chapter07", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "chapter07: 12 runs, 0 already recorded" in out and "dreamer_3mps_treitlstrasse_s0" in out


# --- the world model's diagnostics -------------------------------------------------------------
def tiny_dreamer(env) -> Dreamer:
    torch.manual_seed(0)
    return Dreamer(env.observation_space, env.action_space, DreamerConfig(**TINY))


def lidar_env(**kwargs):
    return gym.make("racelab/F1Tenth-v0", track="ciirc", **{**DREAMER_ENV, **kwargs})


def test_an_episode_is_laid_out_as_the_replay_stores_it():
    env = lidar_env()
    episode = imagination.record_episode(tiny_dreamer(env), env, seed=3, max_steps=25)
    assert episode["obs"].shape == (26, 108) and episode["action"].shape == (25, 2)
    layout = imagination.replay_layout(episode)
    assert np.array_equal(layout["obs"], episode["obs"]) and layout["first"].tolist() == [1.0] + [0.0] * 25
    assert np.array_equal(layout["prev_action"][1:], episode["action"]) and not layout["prev_action"][0].any()
    assert np.array_equal(layout["reward"][1:], episode["reward"]) and layout["reward"][0] == 0.0
    assert layout["terminal"][-1] == float(episode["terminated"]) and not layout["terminal"][:-1].any()


def test_open_loop_errors_of_a_tiny_untrained_model():
    env = lidar_env()
    agent = tiny_dreamer(env)
    episode = imagination.record_episode(agent, env, seed=3, max_steps=40)
    one = imagination.open_loop_errors(agent.world_model, episode, context=3, horizon=6, stride=100)
    assert one["windows"] == 1 and len(one["lidar_rmse"]) == 6 and len(one["reward_mae"]) == 6
    assert np.array_equal(one["real"], episode["obs"][:9])
    by_hand = np.sqrt(((one["imagined"] - one["real"]) ** 2)[3:].mean(axis=1))
    assert np.allclose(one["lidar_rmse"], by_hand, atol=1e-6)
    many = imagination.open_loop_errors(agent.world_model, episode, context=3, horizon=6, stride=5)
    assert many["windows"] == len(range(0, len(episode["obs"]) - 9 + 1, 5)) > 1 and np.all(np.isfinite(many["lidar_rmse"]))
    with pytest.raises(ValueError, match="fewer than context \\+ horizon"):
        imagination.open_loop_errors(agent.world_model, episode, context=30, horizon=30)


def test_a_tiny_dreamer_trains_with_domain_randomisation_then_is_diagnosed_and_driven_in_the_real_car(tmp_path):
    record = train_run("dreamer", "racelab/F1Tenth-v0", "ciirc", 80, 0, tmp_path / "run", progress=False,
                       env_kwargs={**DREAMER_ENV, **DOMAIN_RANDOMIZED}, **TINY)
    assert record["env_kwargs"]["action_delay_s"] == [0.0, 0.08]
    checkpoint = tmp_path / "run" / "model.pt"
    result = imagination.diagnose(checkpoint, context=3, horizon=5, max_steps=30)
    assert len(result["lidar_rmse"]) == 5 and result["episode_steps"] <= 30
    real = evaluate_checkpoint(checkpoint, episodes=1, track="columbia", env_kwargs=REAL_CAR)
    assert real["env_kwargs"] == REAL_CAR and real["track"] == "columbia"


# --- sim-to-real tables ------------------------------------------------------------------------
def summary_of(laps):
    episodes = [{"completed": lap is not None, "lap_time_s": lap, "progress": 1.0 if lap else 0.4, "crashed": not lap}
                for lap in laps]
    done = [lap for lap in laps if lap is not None]
    return {"completion_rate": len(done) / len(laps), "mean_lap_time_s": float(np.mean(done)) if done else None,
            "mean_progress": float(np.mean([e["progress"] for e in episodes])), "episodes": episodes}


def test_the_sim_to_real_tables_drive_each_driver_in_each_setting(monkeypatch, tmp_path):
    calls = []

    def fake(driver, checkpoint, track, env_kwargs, episodes, seed=0):
        calls.append((driver, checkpoint, track, dict(env_kwargs), episodes))
        slow = env_kwargs.get("friction_scale", 1.0) < 1.0 or env_kwargs.get("action_delay_s", 0.0) > 0
        return summary_of([None] * episodes if slow else [20.0] * episodes)
    monkeypatch.setattr(sim_to_real, "evaluate_driver", fake)
    drivers = {"ftg": None, "td3": "model.pt"}
    result = sim_to_real.sim_to_real(drivers, tracks=("ciirc",), episodes=2, sweep_episodes=1, sweep_track="columbia")
    assert [(c[0], c[3]) for c in calls[:4]] == [("ftg", sim_to_real.NOMINAL), ("ftg", REAL_CAR),
                                                 ("td3", sim_to_real.NOMINAL), ("td3", REAL_CAR)]
    swept = [c[3] for c in calls[4:] if c[0] == "ftg"]
    assert len(swept) == sum(map(len, sim_to_real.DEGRADATION.values())) and {c[2] for c in calls[4:]} == {"columbia"}
    assert all(len(set(kw) - {"speed_limit_mps"}) == 1 and kw["speed_limit_mps"] == 3.0 for kw in swept)
    text = sim_to_real.markdown(result)
    assert "| ftg | ciirc | 100 % lapped, 20.00 s | 0 % lapped, - | 23.95 s |" in text
    assert "| action_delay_s | 0.04 | 0 % lapped, - | 0 % lapped, - |" in sim_to_real.degradation_markdown(result)
    assert "| lidar_noise_std | 0.2 | 100 % lapped, 20.00 s | 100 % lapped, 20.00 s |" in sim_to_real.degradation_markdown(result)
    sim_to_real.plot_degradation(result, tmp_path / "degradation.png")
    assert (tmp_path / "degradation.png").stat().st_size > 1000


def test_sim2real_refuses_a_bad_checkpoint_argument(capsys):
    assert main(["sim2real", "--checkpoint", "no-equals-sign"]) == 2
    assert "is not NAME=PATH" in capsys.readouterr().err


# --- the report --------------------------------------------------------------------------------
def fake_run(root, name, algorithm, track, laps_on, real_laps_on=(), seed=0):
    """A recorded run directory: model.json, log.csv and 2 evaluation episodes per track, nominal
    and in the real car, lapping in 10 s + the track's index where asked."""
    directory = root / name
    directory.mkdir(parents=True)
    record = {"algorithm": algorithm, "env_id": "racelab/F1Tenth-v0", "env_kwargs": {"track": track}, "seed": seed,
              "steps": 1000, "wall_s": 600.0, "env_steps_per_s": 1.7, "commit": "abcdef123456", "command": "x",
              "first_lap_step": None}
    (directory / "model.json").write_text(json.dumps(record))
    with open(directory / "log.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["env_step", "episode", "return", "length", "lap_completed", "lap_time_s", "wall_s"])
        for i in range(3):
            writer.writerow([100 * (i + 1), i, 5.0 * i, 100, 0, "", 60.0 * (i + 1)])
    for prefix, lapping in (("eval_on", laps_on), ("eval_real_on", real_laps_on)):
        for i, t in enumerate(PAPER001_TRACKS):
            lap = t in lapping
            episodes = [{"completed": lap, "lap_time_s": 10.0 + i if lap else None, "progress": 1.0 if lap else 0.25,
                         "crashed": not lap}] * 2
            (directory / f"{prefix}_{t}.json").write_text(json.dumps({"episodes": episodes, "seed": 10_000}))
    (directory / "eval.json").write_text((directory / f"eval_on_{track}.json").read_text())


def test_the_report_sets_dreamer_beside_td3_and_ftg_nominal_and_in_the_real_car(tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    fake_run(tmp_path / "chapter07", "dreamer_3mps_ciirc_s0", "dreamer", "ciirc", {"ciirc", "columbia"}, {"ciirc"})
    best = tmp_path / "chapter07" / "dreamer_3mps_ciirc_s0" / "eval_best.json"
    best.write_text((best.parent / "eval_on_ciirc.json").read_text())  # best.pt laps its own track
    fake_run(tmp_path / "chapter07", "dreamer_3mps_ciirc_s1", "dreamer", "ciirc", set(), seed=1)
    fake_run(tmp_path / "chapter07", "td3_3mpsdr_ciirc_s0", "td3", "ciirc", {"ciirc"}, {"ciirc"})
    fake_run(tmp_path / "chapter06", "td3_3mps_columbia_s0", "td3", "columbia", {"columbia"})
    monkeypatch.setattr(chapter06, "RESULTS_DIR", tmp_path)
    rows = [{"track": t, "controller": "ftg", "completion_rate": 1.0, "mean_lap_time_s": 20.0, "mean_progress": 1.0}
            for t in PAPER001_TRACKS]
    chapter06.baseline_file(SLOW_LIMIT_MPS).write_text(json.dumps({"rows": rows}))  # Follow the Gap at 3 m/s
    monkeypatch.setattr(chapter07, "SIM_TO_REAL", tmp_path / "none.json")
    text = chapter07.report(diagnostics=False)
    assert ("| Dreamer ciirc | 50 % / 62 % / 10.00 ± 0.00 | 0 % / 25 % / - | 0 % / 25 % / - "
            "| 50 % / 62 % / 13.00 ± 0.00 |") in text
    assert "| dreamer_3mps_ciirc_s0 | 100 % / 100 % / 13.00 ± 0.00 | 1000 |" in text  # best.pt, then the budget
    assert "| dreamer_3mps_ciirc_s1 | - | 1000 |" in text
    assert "| TD3 (chapter 06) columbia | 100 % / 100 % / 10.00 ± 0.00 |" in text
    assert "| FTG at 3 m/s | 100 % / 100 % / 20.00 |" in text
    assert "| dreamer_3mps_ciirc_s0 | ciirc | 100 % / 100 % / 13.00 ± 0.00 | 100 % / 100 % / 13.00 ± 0.00 |" in text
    assert "| td3_3mpsdr_ciirc_s0 | ciirc |" in text and "Not made yet: `python -m racelab sim2real`" in text
    assert "Not recorded yet:" in text and "dreamer_3mps_treitlstrasse_s0 (not run)" in text
    result = {"table71": [{"driver": "ftg", "track": "ciirc", "setting": s, "completion_rate": 1.0,
                           "mean_lap_time_s": 14.0 + k, "mean_progress": 1.0, "episodes": 2}
                          for k, s in enumerate(("sim", "real"))],
              "drivers": {"ftg": None}, "provenance": {"command": "python -m racelab sim2real", "commit": "abc"}}
    (tmp_path / "s2r.json").write_text(json.dumps(result))
    monkeypatch.setattr(chapter07, "SIM_TO_REAL", tmp_path / "s2r.json")
    assert "| ftg | ciirc | 100 % lapped, 14.00 s | 100 % lapped, 15.00 s | 23.95 s |" in chapter07.report(diagnostics=False)
    fake_diagnosis = {"context": 2, "horizon": 3, "windows": 1, "lidar_rmse": [0.1, 0.2, 0.3], "reward_mae": [0.0] * 3,
                      "real": np.zeros((5, 4)), "imagined": np.ones((5, 4))}
    monkeypatch.setattr(imagination, "diagnose", lambda checkpoint: fake_diagnosis)
    paths = chapter07.figures(tmp_path / "figures")
    assert {"curves", "cross_track", "sim_to_real", "imagination"} <= set(paths)
    assert all(p.stat().st_size > 1000 for p in paths.values())


def test_the_first_training_lap_is_the_agents_not_follow_the_gaps_prefill():
    from racelab.experiments.reporting import budget_lines

    # Follow the Gap drives the first 400 env steps (learning_starts); the episode ending at 450
    # began in the prefill, so the agent's first whole lapped episode ends at 700.
    log = [{"env_step": str(end), "length": str(length), "lap_completed": "1"}
           for end, length in ((300, 300), (450, 150), (700, 250))]
    record = {"algorithm": "dreamer", "steps": 1000, "wall_s": 60.0, "env_steps_per_s": 16.7, "commit": "abcdef12",
              "run": {"config": {"learning_starts": 400}}}
    row = lambda rec: budget_lines([{"name": "run", "record": rec, "log": log}])[-2]
    assert row(record).endswith("| 3 | 700 | abcdef12 |")
    assert row({**record, "algorithm": "td3"}).endswith("| 3 | 300 | abcdef12 |")  # no prefill: every lap counts
    assert row({**record, "run": {"config": {}}}).endswith("| 3 | never | abcdef12 |")  # the default 5,000-step prefill
