"""Chapter 05's curriculum (racelab/experiments/curriculum.py): the stage rule, the budget split, the
curricula, a run's stage switches and checkpoints, resuming bit for bit, the CLI's refusals."""
import csv
import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import racelab.experiments.curriculum as curriculum
from racelab.agents.ppo import PPO
from racelab.cli import main
from racelab.experiments.curriculum import (CURRICULA, NEW_YORK, PAPER, TRACK, WIDE, Stage, curriculum_stages,
                                            stage_budget, train_curriculum_run)
from racelab.experiments.resume import resume_run
from racelab.experiments.training import evaluate_checkpoint

# A small network and short episodes (2 s, 33 steps at most), so a run of a few hundred steps is quick.
TINY = dict(rollout_steps=32, minibatch_size=32, epochs=1, cnn_channels=(4, 8, 8), vector_hidden=(16, 16),
            fusion_dim=32)
SHORT = {"max_time_s": 2.0}
# The first stage converges at its first episode's end (any share of 1 episode is >= 0), the second
# spends the rest.
TWO_STAGES = (Stage("first", WIDE, advance_laps=0.0, window=1),
              Stage("second", NEW_YORK, spawn="random", direction="random", mode="obstacles"))


def test_a_stage_converges_once_its_share_of_the_last_window_episodes_lapped():
    stage = Stage("s", WIDE, advance_laps=0.8, window=10)
    assert not stage.converged([1] * 9)  # fewer than window episodes
    assert stage.converged([0, 0, 0] + [1] * 8 + [0, 0])  # 8 of the last 10
    assert not stage.converged([1] * 7 + [0] * 3)
    assert not Stage("s", WIDE, advance_laps=None).converged([1] * 50)


@pytest.mark.parametrize("used", [[5000, 5000, 5000], [1200, 300, 9000], [0, 0, 0], [4000, 17, 2]])
def test_the_budget_goes_to_the_stages_left_by_share_and_the_total_is_what_was_asked(used):
    total, shares, spent = 20_000, [1.0, 1.0, 2.0, 1.0], 0
    for k in range(len(shares)):
        budget = stage_budget(total, spent, shares[k:])
        if k == 0:
            assert budget == 4000
        spent += budget if k == len(shares) - 1 else min(used[k], budget)  # a stage may converge early
    assert spent == total


def test_the_curricula_are_the_papers_its_final_stage_alone_and_the_paper_then_hazards():
    assert [(s.track, s.spawn, s.direction, s.mode) for s in curriculum_stages("paper")] == [
        (WIDE, "start", "forward", "time_trial"), (WIDE, "random", "forward", "time_trial"),
        (TRACK, "random", "random", "time_trial"), (NEW_YORK, "random", "random", "time_trial")]
    assert curriculum_stages("none") == (PAPER[-1],)
    hazards = curriculum_stages("hazards")
    assert hazards[:4] == PAPER and [s.mode for s in hazards[4:]] == ["obstacles", "head_to_bot"]
    assert all(s.settings() | {"mode": "time_trial"} == PAPER[-1].settings() for s in hazards[4:])
    with pytest.raises(ValueError, match="unknown curriculum 'papr'; known: paper, none, hazards"):
        curriculum_stages("papr")


@pytest.fixture(scope="module")
def two_stages():
    with pytest.MonkeyPatch.context() as patch:
        patch.setitem(CURRICULA, "two", TWO_STAGES)
        yield


@pytest.fixture(scope="module")
def whole(two_stages, tmp_path_factory):
    """A two-stage run, never stopped: its directory and model.json record."""
    out = tmp_path_factory.mktemp("whole")
    return out, run_two(out)


def run_two(out, **kwargs):
    return train_curriculum_run("two", 160, 3, out, progress=False, env_kwargs=SHORT, resume_every=32,
                                **TINY, **kwargs)


def log_rows(path):
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(open(path))]


def stage_records(out):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in json.loads((out / "curriculum.json").read_text())["stages"]]


def test_a_run_switches_stages_by_its_rule_and_records_each_switch_and_checkpoint(whole):
    out, record = whole
    log = list(csv.DictReader(open(out / "log.csv")))
    first, second = json.loads((out / "curriculum.json").read_text())["stages"]
    assert first["ended"] == "converged" and first["end_step"] == int(log[0]["env_step"]) and first["episodes"] == 1
    assert first["why"].startswith("converged: ")
    assert second["start_step"] == first["end_step"] and second["end_step"] == 160 and second["ended"] == "budget"
    assert second["budget"] == 160 - first["end_step"] and second["settings"]["mode"] == "obstacles"
    steps = [int(row["env_step"]) for row in log]
    assert steps == sorted(steps) and steps[-1] <= 160 and [int(r["episode"]) for r in log] == list(range(len(log)))
    assert len(log) == first["episodes"] + second["episodes"]
    assert record["steps"] == 160 and record["run"]["curriculum"] == "two" and record["stages"][0]["name"] == "first"
    assert sorted(p.name for p in out.iterdir()) == ["curriculum.json", "log.csv", "losses.csv", "model.json",
                                                          "model.pt", "stage1_first.pt", "stage2_second.pt",
                                                          "tensorboard"]
    events = EventAccumulator(str(out / "tensorboard"))  # the whole run's curves, steps counted from its start
    events.Reload()
    assert [e.step for e in events.Scalars("episode/return")] == steps
    assert [e.value for e in events.Scalars("episode/return")] == pytest.approx([float(r["return"]) for r in log])
    # each checkpoint is evaluated by default on its stage's track and mode from the start line, forwards
    stage1 = PPO.load(out / "stage1_first.pt")
    assert stage1.metadata["env_kwargs"] == {"discrete_actions": True, "max_time_s": 2.0, "track": WIDE,
                                             "mode": "time_trial"}
    assert stage1.metadata["stage"]["settings"]["spawn"] == "start"
    assert PPO.load(out / "model.pt").metadata["env_kwargs"]["mode"] == "obstacles"


def test_a_stage_checkpoint_evaluates_on_another_track_and_mode(whole):
    result = evaluate_checkpoint(whole[0] / "stage1_first.pt", episodes=2, track=TRACK,
                                 env_kwargs={"mode": "head_to_bot"})
    assert result["track"] == TRACK and len(result["episodes"]) == 2 and result["env_kwargs"] == {"mode": "head_to_bot"}


def test_evaluation_seeds_put_the_obstacles_at_new_places():
    env = gym.make("racelab/DeepRacer-v0", track=NEW_YORK, mode="obstacles", discrete_actions=True)
    places = []
    for k in range(5):  # `evaluate` resets episode k with seed 10_000 + k
        env.reset(seed=10_000 + k)
        places.append(np.array([c.mean(axis=0) for _, c in env.unwrapped.world.obstacles]))
    assert all(p.shape == (6, 2) for p in places)
    assert min(np.abs(a - b).max() for i, a in enumerate(places) for b in places[i + 1:]) > 0.1


class Crash(Exception):
    pass


def test_a_run_killed_in_its_second_stage_resumes_bit_for_bit(tmp_path, whole, monkeypatch):
    full = whole[0]
    first_end = stage_records(full)[0]["end_step"]
    first_updates = sum(int(row["env_step"]) <= first_end for row in log_rows(full / "losses.csv"))
    original, calls = PPO.update, []

    def update_then_crash(self, batch, rng):
        calls.append(1)
        if len(calls) == first_updates + 2:  # stage 2's resume file holds its first update
            raise Crash
        return original(self, batch, rng)
    monkeypatch.setattr(PPO, "update", update_then_crash)
    with pytest.raises(Crash):
        run_two(tmp_path / "cut")
    partial = tmp_path / "cut" / "in_progress"
    assert len(json.loads((partial / "curriculum.json").read_text())["stages"]) == 1
    assert (partial / "stage2" / "resume.pt").exists()
    monkeypatch.setattr(PPO, "update", original)
    resume_run(tmp_path / "cut", progress=False, resume_every=32)  # `train --resume DIR`
    for name in ("log.csv", "losses.csv"):
        assert log_rows(tmp_path / "cut" / name) == log_rows(full / name)
    assert stage_records(tmp_path / "cut") == stage_records(full)
    never_stopped, resumed = PPO.load(full / "model.pt"), PPO.load(tmp_path / "cut" / "model.pt")
    assert all(torch.equal(a, b) for a, b in zip(never_stopped.net.state_dict().values(),
                                                 resumed.net.state_dict().values()))
    assert not (tmp_path / "cut" / "in_progress").exists()


@pytest.mark.parametrize("argv, message", [
    (["--curriculum", "papr"], "error: unknown curriculum 'papr'; known: paper, none, hazards"),
    (["--curriculum", "paper", "--track", "new_york"], "error: --curriculum names the tracks of its stages"),
    (["--curriculum", "paper", "--env-kwargs", '{"spawn": "random"}'], "error: --env-kwargs names spawn"),
    (["--curriculum", "paper", "--env", "racelab/Race-v0"], "error: the curricula are paper 002's, on racelab/DeepRacer-v1 or racelab/DeepRacer-v0"),
])
def test_the_cli_refuses_a_bad_curriculum_run_in_one_line(tmp_path, capsys, argv, message):
    base = ["train", "ppo", "--env", "racelab/DeepRacer-v0", "--steps", "100", "--out", str(tmp_path / "run")]
    assert main(base + argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()
