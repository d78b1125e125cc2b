"""Chapter 05's report, built from small synthetic run directories, and the reward-hack measurement."""
import csv
import json

import gymnasium as gym
import numpy as np
import pytest

import racelab.experiments.records as records_module
from racelab.cli import main
from racelab.envs.wrappers import TermTotals
from racelab.experiments.chapters import chapter05
from racelab.experiments.curriculum import stage_converged
from racelab.experiments.chapters.chapter05 import PAPER002_MODES, PAPER002_TRACKS


def fake_run(root, name, curriculum, seed, laps, progress=0.5, switches=((5000, "budget"), (9000, "converged")),
             steps=20000, env_id="racelab/DeepRacer-v1"):
    """A recorded chapter05 run: model.json, log.csv, curriculum.json and 5 evaluation episodes per
    cell of the grid; ``laps[(mode, track)]`` = (episodes lapped of 5, lap time) where it laps."""
    directory = root / name
    directory.mkdir(parents=True)
    record = {"algorithm": "ppo", "env_id": env_id, "curriculum": curriculum, "seed": seed,
              "env_kwargs": {"discrete_actions": True, "track": "new_york", "mode": "time_trial"}, "steps": steps,
              "wall_s": 1200.0, "env_steps_per_s": 16.7, "commit": "abcdef123456", "command": "x", "episodes": 30,
              "first_lap_step": 13200}
    (directory / "model.json").write_text(json.dumps(record))
    with open(directory / "log.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["env_step", "episode", "return", "length", "lap_completed", "lap_time_s", "wall_s"])
        for i in range(30):
            writer.writerow([600 * (i + 1), i, float(i), 600, int(i > 20), 30.0 if i > 20 else "", 1.0])
    stages, start = [], 0
    for k, (end, ended) in enumerate(list(switches) + [(20000, "budget")]):
        stages.append({"stage": k + 1, "name": f"stage_{k + 1}", "start_step": start, "end_step": end, "budget": 5000,
                       "episodes": 10, "laps": 8 if ended == "converged" else 1, "ended": ended, "why": f"why {k + 1}",
                       "wall_s": 300.0, "settings": {"track": "new_york", "spawn": "random", "direction": "random",
                                                     "mode": "time_trial"}})
        start = end
    (directory / "curriculum.json").write_text(json.dumps({"curriculum": curriculum, "stages": stages}))
    for mode in PAPER002_MODES:
        for track in PAPER002_TRACKS:
            lapped, lap = laps.get((mode, track), (0, None))
            episodes = [{"completed": k < lapped, "lap_time_s": lap if k < lapped else None,
                         "progress": 1.0 if k < lapped else progress, "crashed": k >= lapped} for k in range(5)]
            (directory / f"eval_{mode}_on_{track}.json").write_text(json.dumps({"episodes": episodes, "seed": 10_000}))
    (directory / "eval.json").write_text((directory / "eval_time_trial_on_new_york.json").read_text())


def _row(text, start):
    return next(line for line in text.splitlines() if line.startswith(start))


def test_the_report_gives_mean_and_std_over_seeds_beside_the_paper(tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    monkeypatch.setattr(chapter05, "REWARD_HACK", tmp_path / "missing.json")
    root = tmp_path / "chapter05"
    wide, ny = ("time_trial", "reinvent2019_wide"), ("time_trial", "new_york")
    fake_run(root, "ppo_paper_s0", "paper", 0, {wide: (5, 30.0), ny: (5, 36.0), ("obstacles", "new_york"): (1, 40.0)})
    fake_run(root, "ppo_paper_s1", "paper", 1, {wide: (5, 32.0), ny: (3, 38.0)}, progress=0.3)
    fake_run(root, "ppo_none_s0", "none", 0, {ny: (5, 35.0)}, switches=())
    fake_run(root, "ppo_hazards_s0", "hazards", 0, {("obstacles", "new_york"): (4, 41.0)}, progress=0.7)
    text = chapter05.report()
    paper = text.split("curriculum `paper`")[1].split("## ")[0]
    # seed 0 laps 5/5 in 30 s, seed 1 5/5 in 32 s: completion 100 ± 0 %, lap 31 ± 1 s
    assert _row(paper, "| time_trial | reinvent2019_wide |") == (
        "| time_trial | reinvent2019_wide | 2 | 100 % ± 0 % | 100 % ± 0 % | 31.00 ± 1.00 | 100 % / 100 % / 92 |")
    # 5/5 and 3/5: 80 ± 20 %; progress 1.0 and (3 + 2 * 0.3) / 5 = 0.72: 86 ± 14 %
    assert _row(paper, "| time_trial | new_york |") == (
        "| time_trial | new_york | 2 | 80 % ± 20 % | 86 % ± 14 % | 37.00 ± 1.00 | 100 % / 100 % / 431 |")
    # one seed of two lapped (1 of 5): 10 ± 10 %, its lap alone
    assert _row(paper, "| obstacles | new_york |").startswith(
        "| obstacles | new_york | 2 | 10 % ± 10 % | 45 % ± 15 % | 40.00 (1 of 2 seeds lapped) | 22 % / < 30 % / - |")
    assert _row(paper, "| head_to_bot | new_york |").endswith("| - | ~30 % / 40-50 % / - |")
    none = text.split("curriculum `none`")[1].split("## ")[0]
    assert _row(none, "| time_trial | new_york |") == (
        "| time_trial | new_york | 1 | 100 % | 100 % | 35.00 | 100 % / 100 % / 431 |")
    assert "| ppo_paper_s1 | paper | 1 | 20000 | 20.0 | 16.7 | 30 | 13200 | abcdef12 |" in text
    assert "| ppo_paper_s0 | 2 stage_2 | new_york, random, random, time_trial | 5000-9000 | 5000 | 10 | 8 | why 2 | 300 |" in text
    assert "- `paper`, time trial: completion 100 %, 0 %, 80 % on" in text
    assert "below 90 % on reinvent2019_track, new_york." in text
    assert "- `paper`, lap times order the tracks reinvent2019_wide < new_york, not as the paper does" in text
    assert "- `none`, laps new_york alone: no order to compare (centreline length over lap time: " \
           "new_york 0.63 m/s" in text
    # the time base: 92 s at 0.36 wall-clock s a step is 256 steps; at 0.6 m/s 16.64 m take 27.7 s
    assert "imply reinvent2019_wide 0.18 m/s" in text and "its laps are 256, 839, 1197 steps" in text
    assert "(27.7 s, 38.5 s, 36.5 s on reinvent2019_wide" in text
    # hazards (one seed, 4 of 5) against paper (two seeds, 10 % on average) on obstacles/new_york: +70 points,
    # one hazards seed: no interval to claim a difference with
    assert "| obstacles | new_york | +70 points (one seed: no interval) | +49 points (one seed: no interval) |" in text
    assert "Not recorded yet:" in text and "ppo_hazards_s2 (not run)" in text
    assert "Not measured yet: python -m racelab report chapter05 --reward-hack" in text
    paths = chapter05.figures(tmp_path / "figures")  # no model.pt: no trajectories, no hack file: no hack figure
    assert set(paths) == {"grid", "fig4", "curves"} and all(p.stat().st_size > 1000 for p in paths.values())


def test_a_larger_budget_is_its_own_group_in_every_table(tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    monkeypatch.setattr(chapter05, "REWARD_HACK", tmp_path / "missing.json")
    root, ny = tmp_path / "chapter05", ("time_trial", "new_york")
    fake_run(root, "ppo_paper_s0", "paper", 0, {})
    fake_run(root, "ppo_hazards_s0", "hazards", 0, {})
    fake_run(root, "ppo_paper_s0_60000steps", "paper", 0, {ny: (5, 36.0)}, steps=60000)
    fake_run(root, "ppo_hazards_s0_60000steps", "hazards", 0, {ny: (2, 40.0)}, steps=60000)
    assert chapter05.groups(chapter05.runs()) == ["paper", "hazards", "paper, 60k steps", "hazards, 60k steps"]
    text = chapter05.report()
    long = text.split("curriculum `paper, 60k steps`")[1].split("## ")[0]
    assert _row(long, "| time_trial | new_york |").startswith("| time_trial | new_york | 1 | 100 % | 100 % | 36.00 |")
    short = text.split("curriculum `paper` ")[1].split("## ")[0]
    assert _row(short, "| time_trial | new_york |").startswith("| time_trial | new_york | 1 | 0 % |")  # not mixed
    # hazards against paper once per budget: 0 - 0 at 20k; at 60k 2/5 - 5/5, progress (2 + 3 * 0.5) / 5 - 1
    at_60k = text.split("future work), 60000 steps")[1].split("## ")[0]
    assert "| time_trial | new_york | -60 points (one seed: no interval) | -30 points (one seed: no interval) |" in at_60k
    assert "future work), 20000 steps" in text
    assert chapter05._panels(chapter05.runs()).shape == (2, 2)
    assert set(chapter05.figures(tmp_path / "figures")) == {"grid", "fig4", "curves"}


def test_the_time_trial_bar_counts_the_seeds_that_lap_every_track_and_v1_is_set_against_v0(tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    monkeypatch.setattr(chapter05, "REWARD_HACK", tmp_path / "missing.json")
    root = tmp_path / "chapter05"
    every = {("time_trial", t): (5, 30.0) for t in PAPER002_TRACKS}
    for seed in range(4):
        fake_run(root, f"ppo_paper_s{seed}", "paper", seed, every)
    fake_run(root, "ppo_paper_s4", "paper", 4, {**every, ("time_trial", "new_york"): (4, 30.0)})  # 80 %: below
    for seed in range(5):
        fake_run(root, f"ppo_paper_v0_s{seed}", "paper", seed, {}, progress=-2.0, env_id="racelab/DeepRacer-v0")
        fake_run(root, f"ppo_hazards_s{seed}", "hazards", seed, {("obstacles", "new_york"): (3 + seed % 2, 30.0)})
    all_runs = chapter05.runs()
    assert chapter05.groups(all_runs) == ["paper", "hazards", "paper_v0"]
    text = chapter05.report()
    bar = text.split("### `paper`")[1].split("###")[0]
    assert "| 4 | 100 % | 100 % | 80 % | no |" in bar and "| 3 | 100 % | 100 % | 100 % | yes |" in bar
    assert "4 of 5 seeds (0, 1, 2, 3) complete at least 90 % on all three tracks: the bar is met." in bar
    assert "0 of 5 seeds (none) complete at least 90 % on all three tracks: the bar is not met." in text
    ablation = text.split("## Why seeds split: `paper_v0`, DeepRacer-v0: no reversed episode end")[1].split("## ")[0]
    # every v0 evaluation episode ran up negative progress: 9 cells x 5 episodes x 5 seeds
    assert "| `paper_v0` | 5 |" in ablation and "| 225 of 225 |" in ablation
    assert "paper above paper_v0: their intervals do not overlap" in ablation
    assert "## Why seeds split: `paper_unscaled`" not in text  # not recorded: no section
    hazards = text.split("## Obstacles and bots: the `hazards` curriculum")[1].split("## ")[0]
    # 60 or 80 % on obstacles/new_york over five seeds, against paper 002's 22 %
    assert _row(hazards, "| obstacles | new_york |").endswith("| 22 % | above, beyond the interval |")
    assert _row(hazards, "| obstacles | reinvent2019_wide |").endswith("| 15 % | below, beyond the interval |")


def test_the_reward_hack_section_reads_the_measurement(tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    fake_run(tmp_path / "chapter05", "ppo_paper_s0", "paper", 0, {})
    rows = [{"track": "new_york", "driver": f"pure pursuit at {v:g} m/s", "completed": True, "lap_time_s": 22.0 / v,
             "steps": int(22.0 / v / 0.06), "return": 10.0 / v, "per_step_terms": 10.0 / v - 20.0, "lap_terms": 20.0,
             "return_per_s": 0.45} for v in (0.5, 1.0)]
    rows.append({**rows[0], "driver": "holds (0.6 m/s, full left)", "completed": False, "lap_time_s": None})
    result = {"command": "racelab report chapter05 --reward-hack", "commit": "0123456789ab", "wall_s": 12.0, "rows": rows,
              "fits": {"new_york": {"slope": 0.45, "laps": 2, "slowest_over_fastest": 2.0}}}
    (tmp_path / "hack.json").write_text(json.dumps(result))
    monkeypatch.setattr(chapter05, "REWARD_HACK", tmp_path / "hack.json")
    text = chapter05.report()
    assert "| new_york | pure pursuit at 0.5 m/s | yes | 44.0 | 733 | 20.0 | 0.0 | 20.0 | 0.0 | 0.45 |" in text
    assert "| new_york | holds (0.6 m/s, full left) | no | - |" in text
    assert "the return grows by 0.45 per second of lap time; the slowest lap pays 2.0 times the fastest" in text
    path = chapter05.figures(tmp_path / "figures")["reward_hack"]
    assert path.stat().st_size > 1000


@pytest.mark.timeout(120)
def test_a_slower_lap_earns_more_of_paper_002s_reward():
    result = chapter05.reward_hack(speeds=(0.5, 1.0), tracks=("reinvent2019_wide",))
    slow, fast, circle, stopped = result["rows"]
    assert slow["completed"] and fast["completed"] and slow["lap_time_s"] > 1.8 * fast["lap_time_s"]
    assert slow["return"] > 1.5 * fast["return"]  # the per-step terms outweigh the bonus for speed
    assert fast["terms"]["completion_bonus"] > slow["terms"]["completion_bonus"]  # which does reward the fast lap
    assert np.isclose(slow["return"], sum(slow["terms"].values()), atol=1e-2)
    assert not circle["completed"] and abs(circle["progress"]) < 0.1 and circle["return"] > fast["return"]
    assert circle["driver"].endswith("on DeepRacer-v0") and circle["steps"] == 3000  # paid until the time limit
    assert stopped["driver"].endswith("on DeepRacer-v1") and stopped["steps"] < 60 and stopped["return"] < 10
    assert result["fits"]["reinvent2019_wide"]["slope"] > 0


def test_term_totals_add_up_the_reward_terms():
    env = TermTotals(gym.make("racelab/DeepRacer-v0", sensors=("velocity",)))
    env.reset(seed=0)
    total = 0.0
    for _ in range(5):
        _, reward, _, _, info = env.step(np.array([0.5, 0.0], dtype=np.float32))
        total += reward
    assert np.isclose(sum(info["episode_terms"].values()), total) and info["episode_terms"]["center"] > 0
    env.reset(seed=0)
    assert env.totals == {}


def test_the_stage_switch_rule():
    assert stage_converged([1] * 8 + [0] * 2, 0.8, 10) and not stage_converged([1] * 7 + [0] * 3, 0.8, 10)
    assert not stage_converged([1] * 9, 0.8, 10)  # fewer episodes than the window
    assert stage_converged([0] * 20 + [1] * 8 + [0, 0], 0.8, 10)  # only the last 10 count
    assert not stage_converged([1] * 10, None, 10)  # a stage that ends on its budget only


def test_the_reward_hack_option_is_chapter05s(capsys):
    assert main(["report", "chapter06", "--reward-hack"]) == 2
    assert "--reward-hack measures paper 002's reward (chapter05)" in capsys.readouterr().err


def test_hazards_against_paper_says_whether_the_seeds_intervals_are_apart():
    from racelab.experiments.chapters import chapter05

    high, low = [{"progress": p} for p in (0.5, 0.6, 0.55)], [{"progress": p} for p in (0.1, 0.2, 0.15)]
    assert chapter05._change(high, low, "progress") == "+40 points ([50, 60] against [10, 20]: apart)"
    assert chapter05._change(high, high[::-1], "progress").endswith(": overlap)")


@pytest.mark.timeout(120)
def test_the_value_loss_outpulls_the_policy_loss_on_the_shared_encoder_and_the_report_says_so(tmp_path, monkeypatch):
    untrained = chapter05.loss_gradients(steps=64)
    assert untrained["reward_scale"] == 1.0 and untrained["gradient_norms"]["policy"] > 0
    assert untrained["value_over_policy"] > 100  # paper 002's settings: the critic's loss owns the encoder
    result = {"command": "x", "commit": "0123456789ab", "rows": [{**untrained, "run": "ppo_paper_unscaled_s0"}]}
    lines = chapter05.loss_gradient_lines(result)
    assert lines[0] == "## Why seeds split: the value loss on the shared encoder"
    assert lines[-2].startswith("| ppo_paper_unscaled_s0 | 1 | ") and lines[-2].endswith(
        f"| {untrained['value_over_policy']:.3g} |")
    assert "Not measured yet" in chapter05.loss_gradient_lines(None)[2]
