import math

import pytest

from racelab.envs.rewards import PRESETS, TERMS, Reward, StepFacts


def facts(**changes) -> StepFacts:
    base = dict(dt=0.04, steps=10, speed=2.0, progress_delta=0.08, lap_fraction=0.5, previous_lap_fraction=0.49,
                checkpoints_passed=0, lap_completed=False, lap_time=math.nan, lap_steps=10, lateral_offset=0.0,
                track_width=2.0, reference_error=0.0, tires_off=0, contact=False, standing_still=False,
                new_tiles=0, n_tiles=0, obstacle_distance=math.inf)
    base.update(changes)
    return StepFacts(**base)


def test_paper000_sparse_reward_k1_k2_k3():
    reward = Reward("sparse", {"t_standard": 160.0})
    assert reward(facts())[0] == 0.0
    assert reward(facts(checkpoints_passed=1))[0] == 3.0
    total, parts = reward(facts(checkpoints_passed=1, lap_completed=True, lap_time=117.0))
    assert total == pytest.approx(3.0 + 43.0) and parts["lap_time"] == pytest.approx(43.0)
    assert reward(facts(tires_off=2))[0] == 0.0  # two tires off is allowed
    assert reward(facts(tires_off=3))[0] == -5.0  # more than two is penalised


def test_paper000_dense_baseline():
    reward = Reward("dense", {"beta": 0.5})
    assert reward(facts(speed=3.0, reference_error=-0.4))[0] == pytest.approx(3.0 * (1 - 0.5 * 0.4))


def test_paper001_progress_reward_with_time_and_standstill_penalties():
    reward = Reward("progress")
    w = PRESETS["progress"]
    assert reward(facts(progress_delta=0.05))[0] == pytest.approx(0.05 + w["step"])
    assert reward(facts(progress_delta=0.0, standing_still=True))[0] == pytest.approx(w["step"] + w["standstill"])
    crash = Reward({"crash_energy": -0.1})
    assert crash(facts(contact=True, speed=4.0))[0] == pytest.approx(-1.6)


def test_paper002_deepracer_reward_terms():
    reward = Reward("deepracer")
    total, parts = reward(facts(lateral_offset=0.25, track_width=1.0, lap_fraction=0.5))
    assert parts["center"] == pytest.approx(0.33 * math.exp(-0.8 * 0.25))
    assert parts["progress_percent"] == pytest.approx(0.33 * 0.5)
    assert parts["completion_bonus"] == 0.0
    bonus = reward(facts(previous_lap_fraction=0.97, lap_fraction=0.981, lap_steps=500))[1]["completion_bonus"]
    assert bonus == pytest.approx(10 * 0.5)  # 250 / 500 = 0.5, the lower clip
    bonus = reward(facts(previous_lap_fraction=0.97, lap_fraction=0.99, lap_steps=100))[1]["completion_bonus"]
    assert bonus == pytest.approx(10 * 1.5)  # 250 / 100 clipped to 1.5
    assert reward(facts(previous_lap_fraction=0.985, lap_fraction=0.99))[1]["completion_bonus"] == 0.0  # once
    assert reward(facts(lap_completed=True))[1]["lap_complete"] == 20.0
    assert reward(facts(contact=True))[1]["crash"] == -10.0
    near = reward(facts(obstacle_distance=0.5))[1]["obstacle"]
    assert near == pytest.approx(-0.33 * min(1.0, 1.5 * math.exp(-1.0 / (0.5 + 1e-5))))
    assert reward(facts(obstacle_distance=1.5))[1]["obstacle"] == 0.0


def test_paper003_tile_reward():
    reward = Reward("tiles")
    assert reward(facts(new_tiles=1, n_tiles=300))[0] == pytest.approx(1000 / 300 - 0.1)
    assert reward(facts(n_tiles=300))[0] == pytest.approx(-0.1)


def test_custom_weights_and_clear_errors():
    reward = Reward({"progress": 2.0, "step": -0.5})
    assert reward(facts(progress_delta=1.0))[0] == pytest.approx(1.5)
    with pytest.raises(ValueError, match="known terms"):
        Reward({"speeed": 1.0})
    with pytest.raises(ValueError, match="known presets"):
        Reward("fast")
    with pytest.raises(ValueError, match="finite"):
        Reward({"progress": float("nan")})
    with pytest.raises(ValueError, match="known parameters"):
        Reward("sparse", {"t_standrd": 1.0})


def test_every_preset_uses_known_terms():
    used = {name for weights in PRESETS.values() for name in weights}
    assert used <= set(TERMS)
