"""Chapter 04's report, built from small synthetic run directories (what `sweep chapter04` writes)."""
import csv
import json

import numpy as np
import pytest

import racelab.experiments.records as records_module
from racelab import cli
from racelab.experiments.chapters import chapter04


def write_run(root, name, algorithm, seed, returns, heldout=None, carracing=None, final=None, env_id="racelab/TileRace-v0",
              env_kwargs=None, endings=None, full=None, heldout_early_stop=None):
    directory = root / "chapter04" / name
    directory.mkdir(parents=True)
    record = {"command": f"python -m racelab train {algorithm} ...", "commit": "abcdef123456", "wall_s": 600.0,
              "algorithm": algorithm, "env_id": env_id, "env_kwargs": {"track": "generated", **(env_kwargs or {})},
              "seed": seed, "steps": 10 * len(returns), "env_steps_per_s": 20.0, "first_lap_step": None,
              "fastest_training_lap": None}
    (directory / "model.json").write_text(json.dumps(record))
    with open(directory / "log.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["env_step", "episode", "return", "length", "lap_completed", "lap_time_s", "wall_s"])
        for k, value in enumerate(returns):
            writer.writerow([10 * (k + 1), k, value, 10, "", "", k])
    for file, values in (("eval_heldout.json", heldout), ("eval_on_carracing.json", carracing),
                         ("eval_fullepisodes.json", full), ("eval_heldoutearlystop.json", heldout_early_stop),
                         ("eval.json", final or [0.0])):
        if values is not None:
            episodes = endings if file == "eval_heldout.json" and endings else []
            (directory / file).write_text(json.dumps({"returns": values, "episodes": episodes, "seed": 10_000}))


@pytest.fixture
def runs_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(records_module, "RUNS_DIR", tmp_path)
    # dqn seeds reach 500 in training after 150 and 120 episodes, seed 2 never
    write_run(tmp_path, "dqn_generated_s0", "dqn", 0, [0.0] * 100 + [1000.0] * 100, heldout=[910.0, 890.0],
              carracing=[905.0])
    write_run(tmp_path, "dqn_generated_s1", "dqn", 1, [0.0] * 70 + [1000.0] * 130, heldout=[700.0, 700.0])
    write_run(tmp_path, "dqn_generated_s2", "dqn", 2, [100.0] * 200, heldout=[300.0, 300.0, 300.0],
              endings=[{"ended_by": why, "steps": steps, "progress": progress, "top_speed": speed}
                       for why, steps, progress, speed in (("stuck off the road", 100, 0.1, 12.0), ("off the road", 80, -0.05, 14.0),
                                                           ("stuck off the road", 90, 0.25, 13.0))])
    write_run(tmp_path, "ppo_generated_s0", "ppo", 0, [50.0] * 50, heldout=[60.0])
    write_run(tmp_path, "dqn_stack1_generated_s0", "dqn", 0, [20.0] * 120, heldout=[40.0, 60.0],
              env_kwargs={"frame_stack": 1})
    write_run(tmp_path, "dqn_noearlystop_generated_s0", "dqn", 0, [20.0] * 60, heldout=[-50.0, -30.0],
              heldout_early_stop=[10.0, 30.0], env_kwargs={"max_negative_steps": 0})
    with open(tmp_path / "chapter04" / "dqn_generated_s2" / "losses.csv", "w") as fh:  # Q rises 1, 3, then a quarter without updates, 6
        fh.write("env_step,episode,updates,loss_q,q_mean,epsilon,lr\n"
                 + "".join(f"{step},{k},4,0.5,{q},0.5,0.0005\n" for k, (step, q) in enumerate(((100, 0.5), (500, 1.5), (900, 3.0), (2000, 6.0)))))
    # TileRace-v1's DQN, 4,000 decisions: its last 100 episodes by step 2,000 (v0's budget) average 250
    write_run(tmp_path, "dqn_v1_generated_s0", "dqn", 0, [0.0] * 150 + [500.0] * 50 + [800.0] * 200,
              heldout=[400.0, 600.0], env_id="racelab/TileRace-v1")
    write_run(tmp_path, "ppo_v1_generated_s0", "ppo", 0, [10.0] * 50, heldout=[20.0], env_id="racelab/TileRace-v1")
    write_run(tmp_path, "ppo_v1_generated_s0_800steps", "ppo", 0, [30.0] * 80, heldout=[40.0], env_id="racelab/TileRace-v1")
    write_run(tmp_path, "dqn_v1fullgas_generated_s0", "dqn", 0, [900.0] * 120, heldout=[950.0, 850.0],
              env_id="racelab/TileRace-v1", env_kwargs={"action_table": "full_gas"},
              endings=[{"ended_by": "lap", "completed": True, "steps": 300, "progress": 1.0, "top_speed": 9.0},
                       {"ended_by": "time limit", "completed": False, "steps": 334, "progress": 0.9, "top_speed": 8.0}])
    write_run(tmp_path, "dqn_carracingv3_generated_s0", "dqn", 0, [10.0] * 30, final=[100.0, 300.0],
              env_id="racelab/CarRacingFrames-v0", full=[50.0, 150.0, 250.0])
    return tmp_path


def test_scores_are_each_seeds_mean_then_over_seeds_and_the_paper_is_beside_them(runs_dir):
    runs = {r["name"]: r for r in chapter04.runs()}
    assert runs["dqn_stack1_generated_s0"]["tag"] == "stack1" and runs["dqn_generated_s0"]["tag"] == ""
    assert runs["dqn_carracingv3_generated_s0"]["tag"] == "carracingv3"
    assert chapter04.greedy_score(runs["dqn_generated_s0"]["heldout"]) == 900.0
    assert chapter04.training_average(runs["dqn_generated_s0"]) == 1000.0  # the last 100 episodes
    assert chapter04.episodes_to_reach(runs["dqn_generated_s0"], 500) == 150  # mean of episodes 51-150 is 500
    assert chapter04.episodes_to_reach(runs["dqn_generated_s0"], 100) == 110
    assert chapter04.average_at(runs["dqn_generated_s0"], 1000) == 0.0  # episodes 1-100 end by env step 1000
    assert chapter04.average_at(runs["dqn_generated_s0"], 1500) == 500.0
    assert np.isnan(chapter04.average_at(runs["dqn_generated_s0"], 5))  # no episode had ended
    assert chapter04.episodes_to_reach(runs["dqn_generated_s2"], 500) is None
    assert chapter04.episodes_to_reach(runs["ppo_generated_s0"], 100) is None  # fewer than 100 episodes
    text = chapter04.report()
    # over seeds: the IQM and its 95 % bootstrap interval (of 3 seeds: their mean, and the range here)
    assert chapter04.spread([900.0, 700.0, 300.0]) == "633.3 [300.0, 900.0] (3)" and chapter04.spread([None]) == "-"
    # How the held-out episodes end, for the runs whose evaluation recorded it.
    assert "| dqn_generated_s2 | stuck off the road 2, off the road 1 | 90 | 10.0 | 1 | 13.0 |" in text  # one behind its start
    assert "| dqn_generated_s0 | evaluated before episodes recorded how they end |" in text
    assert "| dqn_carracingv3_generated_s0 (whole episodes) | evaluated before" in text  # CarRacing's two evaluations
    assert "| dqn_carracingv3_generated_s0 (early stop) |" in text
    assert chapter04._mean_text([0.1, 0.2], 100) == "15.0" and chapter04._mean_text([1.0, None]) == "-"
    assert chapter04._mean_text([float("nan")]) == "-"  # CarRacing reports no progress
    assert chapter04._behind_text([0.1, -0.2, -0.01]) == "2" and chapter04._behind_text([float("nan")]) == "-"
    assert "| dqn_generated_s0 | 0.0 | 0.0 | 500.0 | 1000.0 |" in text  # at 25, 50, 75 and 100 % of 2,000 steps
    v1_table, v0_table = text.split("## Table III analog on TileRace-v1")[1].split("## Table III analog on TileRace-v0")
    assert "| dqn | 4000 | 500.0 (1) |" in v1_table and "| sac | - | - |" in v1_table
    assert "| ppo | 500 | 20.0 (1) |" in v1_table and "| ppo | 800 | 40.0 (1) |" in v1_table  # a row per budget
    assert "- ppo at 500 env steps: 0 of 1 seeds" in text and "- ppo at 800 env steps: 0 of 1 seeds" in text
    assert "| ppo | 500 | 50.0 (1) | 10.0 (1) | 10.0 (1) (500) |" in text  # v0's budget: the 500 run
    assert f"| dqn | 2,000 | {chapter04.spread([1000.0, 1000.0, 100.0])} | 250.0 (1) | 800.0 (1) (4,000) |" in text  # same decisions
    actions = text.split("## TileRace-v1's DQN: CarRacing-v3's actions against full gas (seeds 0)")[1].split("##")[0]
    assert "| CarRacing-v3's (gas 0.2) | 500.0 (1) | 500.0 | 0 |" in actions
    assert "| full gas (gas 1.0) | 900.0 (1) | 900.0 | 1 | 0.0 (1) | 900.0 (1) | 900.0 |" in actions
    assert "| dqn | 4000 | 500.0 (1) |" in v1_table  # the ablation is not one of Table III's seeds
    supported = text.split("## What the held-out scores support")[1].split("##")[0]
    assert "full gas (seeds 0): full gas above gas 0.2 on one seed, an observation only" in supported
    along = text.split("## The training average along the budget")[1]
    assert along.index("| dqn_v1_generated_s0 |") < along.index("| dqn_generated_s0 |")  # v1 first
    dqn_row = next(line for line in v0_table.splitlines() if line.startswith("| dqn |"))
    header = text.splitlines().index(next(line for line in text.splitlines() if line.startswith("| agent |")))
    assert text.splitlines()[header].count("|") == text.splitlines()[header + 1].count("|") == dqn_row.count("|")
    assert "633.3 [300.0, 900.0] (3)" in dqn_row and "905, 4000, Stable" in dqn_row
    assert "| 110, 100, 100 | 150, 120, never |" in dqn_row and "905.0 (1)" in dqn_row  # reach; carracing: one seed evaluated
    assert "| sac | - |" in text and "850, 7000, Moderate" in text  # no sac run yet, the paper's row still there
    assert "- dqn: 1 of 3 seeds (best 900.0, shortfall 0.0)" in text
    assert "| stack1 | frame_stack=1 | 50.0 (1) | 50.0 (1) |" in text  # trained with the early stop
    assert "| noearlystop | max_negative_steps=0 | -40.0 (1) | 20.0 (1) |" in text
    assert "| racelab DQN seed 0 (greedy, early stop) | CarRacing-v3 | 200.0 ± 100.0 |" in text
    assert f"| racelab DQN seed 0 (greedy, whole episodes) | CarRacing-v3 | 150.0 ± {np.std([50, 150, 250]):.1f} |" in text
    assert "| 3 episodes |" in text
    assert "| dqn_generated_s2 | 1.00 | 3.00 | nan | 6.00 |" in text  # Q by quarter of 2,000 env steps
    assert "| dqn_generated_s0 | " not in text.split("Q estimates along")[1].split("##")[0]  # no losses.csv: left out
    assert "862.5 ± 97.3" in text and "4M timesteps" in text and "906 ± 21" in text  # public results, with budgets
    assert "Not recorded yet:" in text and "sac_generated_s0 (not run)" in text


def test_report_command_prints_it_and_draws_the_figures(runs_dir, tmp_path, capsys):
    assert cli.main(["report", "chapter04", "--figures", str(tmp_path / "figures")]) == 0
    out = capsys.readouterr().out
    assert "Table III analog" in out
    for name in chapter04.FIGURES.values():
        assert f"wrote {tmp_path / 'figures' / name}" in out and (tmp_path / "figures" / name).stat().st_size > 0
