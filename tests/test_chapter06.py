"""Chapter 06's plumbing: the sweep grid, TD3 train/evaluate on other tracks and settings, and the
report built from run directories."""
import csv
import json

import numpy as np
import pytest

import racelab.experiments.records as records_module
from racelab.experiments.chapters import chapter06
from racelab.experiments.chapters.chapter06 import (CHAPTER06_ABLATIONS, CHAPTER06_ENV, CHAPTER06_VARIANTS, LIDAR_PREPROCESSING,
                                                    PAPER001_TRACKS, SLOW_LIMIT_MPS, SLOW_TAG, SPEED_LIMIT_MPS, UNLIMITED_ENV,
                                                    grid)
from racelab.experiments.runner import HEADLINE_SEEDS, train_command
from racelab.experiments.training import evaluate_checkpoint, train_run


def test_the_grid_trains_td3_on_each_paper_track_and_evaluates_it_on_all_four():
    runs = grid()
    main = [r for r in runs if not r.tag and r.track != "generated"]
    many, = [r for r in runs if r.track == "generated"]
    assert many.env_id == "racelab/F1TenthGenerated-v0" and many.cross_tracks == PAPER001_TRACKS
    assert ("model.pt", "eval_heldout.json", None, {"track_seeds": [0, 1000]}) in many.evaluations
    assert sorted((r.track, r.seed) for r in main) == sorted((t, s) for t in PAPER001_TRACKS for s in (0, 1))
    assert {r.tag for r in runs} == {"", "nolimit", SLOW_TAG, *CHAPTER06_VARIANTS, *CHAPTER06_ABLATIONS}
    slow = [r for r in runs if r.tag == SLOW_TAG]  # the same grid at the slower limit
    assert sorted((r.track, r.seed) for r in slow) == sorted((t, s) for t in PAPER001_TRACKS for s in HEADLINE_SEEDS)
    assert all(r.identity["env_kwargs"] == {**CHAPTER06_ENV, "speed_limit_mps": SLOW_LIMIT_MPS} for r in slow)
    assert len({r.name for r in runs}) == len(runs)
    unlimited = [r for r in runs if r.tag == "nolimit"]
    assert sorted(r.track for r in unlimited) == sorted(PAPER001_TRACKS) and CHAPTER06_ENV["speed_limit_mps"] == 5.0
    assert all(r.identity["env_kwargs"] == UNLIMITED_ENV for r in unlimited)
    for r in runs:  # each ablation undoes one choice of chapter 06's set-up
        if r.tag in CHAPTER06_ABLATIONS:
            changed = {k for k, v in r.identity["env_kwargs"].items() if CHAPTER06_ENV.get(k) != v}
            assert changed == set(CHAPTER06_ABLATIONS[r.tag]) and r.track == "columbia"
    command = train_command("chapter06", main[0])
    assert command[command.index("--env") + 1] == "racelab/F1Tenth-v0"
    assert json.loads(command[command.index("--env-kwargs") + 1]) == CHAPTER06_ENV
    evaluations = main[0].evaluations
    assert [e[1] for e in evaluations] == ["eval_best.json", *(f"eval_on_{t}.json" for t in PAPER001_TRACKS),
                                           "eval.json"]
    assert main[0].identity["env_kwargs"] == CHAPTER06_ENV and CHAPTER06_ENV["reward"] == "progress_crash"
    paper = next(r for r in runs if r.tag == "paper")
    assert paper.config["exploration_noise"] == 0.0
    command = train_command("chapter06", paper)
    assert command[command.index("--exploration-noise") + 1] == "0.0"


def test_td3_trains_then_evaluates_on_another_track_and_other_settings(tmp_path):
    record = train_run("td3", "racelab/F1Tenth-v0", "ciirc", 160, 0, tmp_path / "run", progress=False,
                       env_kwargs=LIDAR_PREPROCESSING, hidden=(8, 8), batch_size=8, learning_starts=120)
    assert record["env_kwargs"] == {"track": "ciirc", **LIDAR_PREPROCESSING} and record["algorithm"] == "td3"
    result = evaluate_checkpoint(tmp_path / "run" / "model.pt", episodes=2, track="columbia")
    assert result["track"] == "columbia" and len(result["episodes"]) == 2 and 0 <= result["action_saturation"] <= 1
    noisy = evaluate_checkpoint(tmp_path / "run" / "model.pt", episodes=1, env_kwargs={"lidar_noise_std": 0.05})
    assert noisy["env_kwargs"] == {"lidar_noise_std": 0.05} and noisy["track"] == "ciirc"
    with pytest.raises(ValueError, match=r"--env-kwargs: RaceEnv argument lidar_pool=7 is not allowed"):
        evaluate_checkpoint(tmp_path / "run" / "model.pt", episodes=1, env_kwargs={"lidar_pool": 7})
    with pytest.raises(ValueError, match=r"frame_stack=0 is not allowed"):
        evaluate_checkpoint(tmp_path / "run" / "model.pt", episodes=1, env_kwargs={"frame_stack": 0})
    with pytest.raises(ValueError, match=r"its observation space differs \(shape \(216,\) against the env's \(1, 108\)"
                                         r"|observation space differs"):
        evaluate_checkpoint(tmp_path / "run" / "model.pt", episodes=1, env_kwargs={"frame_stack": 1})
    with pytest.raises(ValueError, match="--env-kwargs names the track; give it with --track"):
        train_run("td3", "racelab/F1Tenth-v0", "ciirc", 10, 0, tmp_path / "other", env_kwargs={"track": "austria"})


def fake_run(root, name, track, laps_on, seed=0, steps=1000, length=(40, 40, 6000)):
    """A recorded run directory: model.json, log.csv, and 2 evaluation episodes per track, lapping
    (in 10 s + the track's index) on the tracks of ``laps_on``."""
    directory = root / name
    directory.mkdir(parents=True)
    record = {"algorithm": "td3", "env_id": "racelab/F1Tenth-v0", "env_kwargs": {"track": track}, "seed": seed,
              "steps": steps, "wall_s": 600.0, "env_steps_per_s": 1.7, "commit": "abcdef123456", "command": "x",
              "first_lap_step": None, "fastest_training_lap": None}
    (directory / "model.json").write_text(json.dumps(record))
    with open(directory / "log.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["env_step", "episode", "return", "length", "lap_completed", "lap_time_s", "wall_s"])
        for i, n in enumerate(length):
            writer.writerow([100 * (i + 1), i, 5.0 * i, n, 0, "", 1.0])
    for i, t in enumerate(PAPER001_TRACKS):
        lap = t in laps_on
        episodes = [{"completed": lap, "lap_time_s": 10.0 + i if lap else None, "progress": 1.0 if lap else 0.25,
                     "crashed": not lap}] * 2
        (directory / f"eval_on_{t}.json").write_text(json.dumps({"episodes": episodes, "seed": 10_000,
                                                                 "action_saturation": 0.0}))
    (directory / "eval.json").write_text((directory / "eval_on_columbia.json").read_text())  # marks it recorded


def test_the_report_tabulates_own_track_and_cross_track_results_and_standstill(tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    monkeypatch.setattr(chapter06, "RESULTS_DIR", tmp_path)
    def write_ftg(limit, lap_on, progress=0.5):  # a baseline table, Follow the Gap lapping in lap_on(index, track)
        rows = [{"track": t, "controller": "ftg", "completion_rate": float(lap_on(i, t) is not None),
                 "mean_lap_time_s": lap_on(i, t), "mean_progress": progress} for i, t in enumerate(PAPER001_TRACKS)]
        chapter06.baseline_file(limit).write_text(json.dumps({"rows": rows}))
    write_ftg(None, lambda i, t: 15.0 + i)  # as tuned in chapter 03
    write_ftg(SPEED_LIMIT_MPS, lambda i, t: None if t == "columbia" else 15.0 + i)  # crashes on columbia
    write_ftg(SLOW_LIMIT_MPS, lambda i, t: 30.0, progress=1.0)
    root = tmp_path / "chapter06"
    fake_run(root, "td3_columbia_s0", "columbia", {"columbia", "ciirc"})
    fake_run(root, "td3_columbia_s1", "columbia", set(), seed=1)
    fake_run(root, "td3_austria_s0", "austria", set())
    (root / "td3_columbia_s1" / "eval_best.json").write_text((root / "td3_columbia_s0" / "eval_on_ciirc.json").read_text())
    fake_run(root, "td3_paper_austria_s0", "austria", set())
    fake_run(root, "td3_nolimit_ciirc_s0", "ciirc", {"ciirc"})
    fake_run(root, "td3_onescan_columbia_s0", "columbia", set())
    fake_run(root, "td3_nostill_columbia_s1", "columbia", set(), seed=1, length=(40, 41, 6000))
    fake_run(root, "td3_generated_s0", "generated", {"ciirc"})
    (root / "td3_generated_s0" / "eval_heldout.json").write_text((root / "td3_generated_s0" / "eval_on_ciirc.json").read_text())
    fake_run(root, f"td3_{SLOW_TAG}_austria_s0", "austria", {"austria"})
    text = chapter06.report()
    slow = text.split(f"## On the training track at {SLOW_LIMIT_MPS:g} m/s")[1].split("## Cross-track at")[0]
    assert f"FTG at {SLOW_LIMIT_MPS:g} m/s: completion / lap" in slow and f"{SPEED_LIMIT_MPS:g} m/s" not in slow
    assert next(line for line in slow.splitlines() if line.startswith("| austria |")).startswith("| austria | 1/1 | 100 %")
    own = next(line for line in text.splitlines() if line.startswith("| columbia |"))
    assert own == "| columbia | 1/2 | 50 % | 62 % | 10.00 ± 0.00 | 100 % / 100 % / 13.00 ± 0.00 (seeds: 1) | 100 % / 15.00 | 0 % / - | not TD3: it completes 50 % of its episodes, Follow the Gap 100 % |"
    row = next(line for line in text.splitlines() if line.startswith("| TD3 columbia |"))
    assert row == ("| TD3 columbia | 50 % / 62 % / 10.00 ± 0.00 | 0 % / 25 % / - | 0 % / 25 % / - "
                   "| 50 % / 62 % / 13.00 ± 0.00 |")
    assert "Unseen tracks: 1 of 6 (training, evaluation) pairs had a lap." in text
    assert "td3_austria_s0 33 % (0 of 2)" in text  # one of three training episodes ran into the time limit
    assert "| td3_paper_austria_s0 | paper 001's (1080 ranges in m, 100 Hz, start line, its reward, SB3 defaults) | 0 % | 0 % |" in text
    unlimited = text[text.index("## Without the speed limit"):text.index("## Standing still")]
    assert "| ciirc | 1/1 | 100 % | 100 % | 13.00 ± 0.00 |" in unlimited and "| columbia |" not in unlimited
    # two columbia runs of chapter 06's set-up, one ablation; the log's episodes end at steps 100, 200, 300
    assert '| chapter 06 | {} | 2 | 0, 0 | 5.0, 5.0 | 2 | - | - |' in text
    assert '| onescan | {"frame_stack": 1} | 1 | 0 | 5.0 | 2 | 0 % / 25 % | 3 of 3 |' in text  # the same log as seed 0's
    assert '| 1 | 0 | 5.0 | 2 | 0 % / 25 % | 1 of 3 |' in text.split("| nostill |")[1]  # its second episode differs
    assert ("| td3_generated_s0 | 0 % / 25 % / - | 0 % / 25 % / - | 0 % / 25 % / - | 100 % / 100 % / 13.00 ± 0.00 "
            "| 100 % / 100 % / 13.00 ± 0.00 |") in text
    assert "Not recorded yet:" in text and "td3_ciirc_s1 (not run)" in text
    monkeypatch.setattr(chapter06, "_plot_td3_vs_ftg", lambda main, path: None)  # it drives real checkpoints
    paths = chapter06.figures(tmp_path / "figures")
    assert {"curves", "cross_track", "collapse", "ablations"} <= set(paths) and all(p.stat().st_size > 1000 for p in paths.values())
    assert {f"curves_{SLOW_TAG}", f"cross_track_{SLOW_TAG}"} <= set(paths)  # the 3 m/s grid's own figures
    assert paths[f"cross_track_{SLOW_TAG}"].name == f"chapter06_cross_track_{SLOW_TAG}.png"
    assert np.isclose(chapter06.standstill_share(chapter06.runs()[0]), 1 / 3)


def test_evaluation_timeouts_count_the_episodes_that_neither_lapped_nor_crashed():
    episodes = [{"completed": False, "crashed": False}, {"completed": True, "crashed": False},
                {"completed": False, "crashed": True}]
    run = {"track": "columbia", "cross": {"columbia": {"episodes": episodes}}, "eval": None}
    assert chapter06.evaluation_timeouts(run) == (1, 3)
    generated = {"track": "generated", "cross": {}, "eval": {"episodes": episodes[:1]}}
    assert chapter06.evaluation_timeouts(generated) == (1, 1)  # its own track is the evaluation's
    assert chapter06.evaluation_timeouts({"track": "ciirc", "cross": {"ciirc": None}, "eval": None}) is None


def test_faster_weighs_completion_first_then_the_interval_of_the_seeds_mean_laps():
    def seed(*laps):  # one seed's evaluation: a lap time per episode, None for an episode without a lap
        return {"episodes": [{"completed": t is not None, "lap_time_s": t, "progress": 1.0 if t else 0.5,
                              "crashed": t is None} for t in laps]}

    ftg = [{"completion_rate": 1.0, "mean_lap_time_s": 27.58}, {"completion_rate": 1.0, "mean_lap_time_s": 30.0}, None]
    three = chapter06._faster([seed(17.0, 17.1), seed(17.2, 17.0), seed(16.9, 17.0)], ftg)
    assert three.startswith("TD3 ([") and three.endswith("an observation: a claim needs 5 seeds)")
    five = chapter06._faster([seed(17.0, 17.1), seed(17.2, 17.0), seed(16.9, 17.0), seed(17.0), seed(17.1)], ftg)
    assert five.startswith("TD3 ([") and five.endswith("over 5 seeds, below 27.58 s)")
    assert chapter06._faster([seed(29.0, 29.5), seed(28.8, 29.1)], ftg).startswith("FTG (27.58 s")
    assert chapter06._faster([seed(25.0, 25.0), seed(30.0, 30.0)], ftg).startswith("neither (27.58 s within")
    assert chapter06._faster([seed(17.0, None), seed(17.0, 17.0)], ftg) == (
        "not TD3: it completes 75 % of its episodes, Follow the Gap 100 %")  # a faster lap, fewer of them
    assert chapter06._faster([seed(17.0, 17.0), seed(None, None)], ftg).startswith("not TD3")
    assert chapter06._faster([seed(17.0, 17.0)], ftg).startswith("neither: one seed laps")  # no interval
    assert chapter06._faster([seed(None, None)], ftg) == "-" and chapter06._faster([seed(17.0)], [None]) == "-"