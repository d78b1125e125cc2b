"""racelab/TileRace-v1: TileRace as Gymnasium's CarRacing-v3 plays it, measured beside CarRacing-v3
itself (`racelab.experiments.carracing_calibration`), and the rules it added to RaceEnv."""
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import racelab  # noqa: F401  (registers the ids)
from racelab.envs.wrappers import CARRACING_V3_ACTIONS
from racelab.experiments import carracing_calibration as calibration
from racelab.rollout import ending
from racelab.sim.track_generator import checkpoint_track
from racelab.sim.vehicle import CARRACING, CARRACING_M_PER_UNIT, body_forces, longitudinal_forces

V1 = "racelab/TileRace-v1"
CALIBRATION_TRACKS = range(5)


@pytest.mark.slow
def test_the_same_driver_scores_within_3_percent_on_carracing_and_tilerace_v1_both_at_least_900():
    scores = {}
    for name, drive in (("carracing", calibration.drive_carracing), ("tilerace", calibration.drive_tilerace)):
        scores[name] = [drive(seed, calibration.TileDriver(), discrete=False)["score"] for seed in CALIBRATION_TRACKS]
    carracing, tilerace = np.mean(scores["carracing"]), np.mean(scores["tilerace"])
    assert carracing >= 900 and tilerace >= 900, scores
    assert abs(tilerace / carracing - 1) <= 0.03, scores


def test_sizes_and_speeds_match_carracing_measured_side_by_side():
    seeds = range(10)
    carracing, tilerace = calibration.carracing_facts(seeds), calibration.tilerace_facts(seeds)
    m = CARRACING_M_PER_UNIT
    assert tilerace["road width"] == pytest.approx(carracing["road width"] * m, rel=1e-3)
    assert tilerace["top speed"] == pytest.approx(carracing["top speed"] * m, rel=0.01)
    for name in ("speed after 1 s at gas 1", "speed after 1 s at gas 0.2", "speed after 5 s at gas 0.2"):
        assert tilerace[name] == pytest.approx(carracing[name] * m, rel=0.04), name
    assert tilerace["deceleration at brake 0.8"] == pytest.approx(carracing["deceleration at brake 0.8"] * m, rel=0.1)
    # different random streams, the same generator: the laps' mean within one standard deviation
    (mean_cr, std_cr), (mean_tr, _) = carracing["lap length"], tilerace["lap length"]
    assert abs(mean_tr - mean_cr * m) < std_cr * m


def test_checkpoint_tracks_are_carracings_length_replay_by_seed_and_start_on_a_straight_heading():
    laps = np.array([checkpoint_track(seed).length for seed in range(30)]) / CARRACING_M_PER_UNIT
    gym_laps = []
    env = gym.make("CarRacing-v3")
    for seed in range(30):
        env.reset(seed=seed)
        xy = np.array([t[2:4] for t in env.unwrapped.track])
        gym_laps.append(np.sum(np.hypot(*(np.roll(xy, -1, axis=0) - xy).T)))
    assert abs(laps.mean() - np.mean(gym_laps)) < 0.5 * np.std(gym_laps)
    assert 0.5 < laps.std() / np.std(gym_laps) < 2.0
    a, b = checkpoint_track(7), checkpoint_track(7)
    assert np.array_equal(a.xy, b.xy) and not np.array_equal(a.xy, checkpoint_track(8).xy)


def test_discrete_actions_are_carracing_v3s_and_steer_the_way_they_say():
    env = gym.make(V1, discrete_actions=True, frame_stack=1)
    assert env.action_space == gym.spaces.Discrete(5)
    assert CARRACING_V3_ACTIONS[3] == (0.2, 0.0) and CARRACING_V3_ACTIONS[4] == (-0.8, 0.0)
    yaw_turned = {}
    for action in (1, 2):
        _, info = env.reset(seed=0)
        for _ in range(60):
            _, _, _, _, start = env.step(3)
        for _ in range(10):
            _, _, _, _, info = env.step(action)
        yaw_turned[action] = math.remainder(info["pose"][2] - start["pose"][2], math.tau)
    assert yaw_turned[1] > 0.05 and yaw_turned[2] < -0.05  # 1 is left (counter-clockwise), 2 right


def test_off_the_road_is_grass_the_car_keeps_going_with_less_grip_until_the_playfield_ends_it():
    env = gym.make(V1, frame_stack=1)
    env.reset(seed=3)
    race, grips, info = env.unwrapped, [], {}
    for step in range(1000):  # full gas, wheels straight: off the road at the first turn, then out
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0]))
        if info["tires_off"] == 4:
            grips.append(race.car.grip)
        if terminated or truncated:
            break
    assert grips and all(g == pytest.approx((0.6, 0.6)) for g in grips)
    assert terminated and info["out_of_bounds"] and not info["contact"]
    assert info["reward_terms"]["out_of_bounds"] == -100.0 and reward < -99
    assert ending(terminated, truncated, info, lapped=False, crashed=True) == "out of the playfield"


def test_grip_scales_only_the_friction_limit():
    sliding = (3.0, 1.0, 0.0, 0.0, 0.0, CARRACING, 0.01)  # slip angle 0.32 rad on both axles
    full, grass = body_forces(*sliding), body_forces(*sliding, grip=(0.6, 0.6))
    assert grass[1] == pytest.approx(0.6 * full[1], rel=1e-6)  # saturated: the lateral force scales with grip
    gentle = (3.0, 0.001, 0.0, 0.0, 0.0, CARRACING, 0.01)
    assert body_forces(*gentle, grip=(0.6, 0.6)) == pytest.approx(body_forces(*gentle))  # within the limit


def test_power_throttle_pulls_hard_at_light_gas_from_standstill_then_at_a_share_of_the_power():
    m, a = CARRACING.mass, CARRACING.max_accel
    assert sum(longitudinal_forces(0.1, 0.2, CARRACING, 0.01)) == pytest.approx(m * a)  # capped force
    v = 1.5 * CARRACING.v_switch  # below v_max
    assert sum(longitudinal_forces(v, 0.2, CARRACING, 0.01)) == pytest.approx(m * a * 0.2 * CARRACING.v_switch / v)
    assert sum(longitudinal_forces(v, 1.0, CARRACING, 0.01)) == pytest.approx(m * a / 1.5)
    assert longitudinal_forces(CARRACING.v_max, 1.0, CARRACING, 0.01) == (0.0, 0.0)


@pytest.mark.parametrize("kwargs, message", [
    ({"playfield_m": None}, "playfield_m=None is not allowed: terminate_on 'out_of_bounds' and playfield_m go together"),
    ({"terminate_on": ("laps",)}, "playfield_m=35.67 is not allowed: terminate_on 'out_of_bounds'"),
    ({"playfield_m": 5.0}, "playfield_m=5.0 is not allowed on track 'checkpoint_1000': the road reaches"),
    ({"off_road_grip": 0.0}, r"off_road_grip=0.0 is not allowed"),
    ({"track_length_m": (90, 120)}, "track_length_m"),
])
def test_bad_arguments_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make(V1, **kwargs)


def test_a_pinned_track_seed_gives_that_track_and_the_spawn_an_unpinned_reset_would():
    env = gym.make("racelab/F1TenthGenerated-v0", track_length_m=(40.0, 45.0), track_width_m=(1.8, 2.0),
                   lidar_pool=10, spawn="random")
    obs, info = env.reset(seed=3)
    pinned, pinned_info = env.reset(seed=3, options={"track_seed": info["track_seed"]})
    assert np.array_equal(obs, pinned) and pinned_info["pose"] == info["pose"]
    _, other = env.reset(seed=3, options={"track_seed": 12})
    assert other["track_seed"] == 12 and env.unwrapped.track.name == "random_12"
    with pytest.raises(ValueError, match="reset option track_seed=1.5 is not allowed"):
        env.reset(options={"track_seed": 1.5})


@pytest.mark.timeout(300)
def test_evaluation_on_distinct_tracks_draws_each_held_out_track_once(tmp_path, capsys):
    from racelab import cli

    env_kwargs = json.dumps({"discrete_actions": True, "frame_skip": 3, "max_negative_steps": 3})
    assert cli.main(["train", "dqn", "--env", V1, "--track", "generated", "--steps", "120", "--learning-starts", "100",
                     "--buffer-size", "400", "--env-kwargs", env_kwargs, "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    model = str(tmp_path / "model.pt")
    seeds = {}
    for distinct in (True, False):
        assert cli.main(["evaluate", "--checkpoint", model, "--env-kwargs", '{"track_seeds": [0, 25]}', "--episodes",
                         "25", "--json", *(["--distinct-tracks"] if distinct else [])]) == 0
        seeds[distinct] = json.loads(capsys.readouterr().out)["track_seeds"]
    assert sorted(seeds[True]) == list(range(25))
    draws = []
    for seed in ("10000", "10000", "7"):  # --seed draws fresh episodes; the default replays the recorded ones
        assert cli.main(["evaluate", "--checkpoint", model, "--env-kwargs", '{"track_seeds": [0, 1000]}', "--episodes",
                         "3", "--distinct-tracks", "--seed", seed, "--json"]) == 0
        draws.append(json.loads(capsys.readouterr().out)["track_seeds"])
    assert draws[0] == draws[1] != draws[2]
    assert len(set(seeds[False])) < 25  # each reset drawing its own repeats some
    assert cli.main(["evaluate", "--checkpoint", model, "--env-kwargs", '{"track_seeds": [0, 5]}', "--episodes", "6",
                     "--distinct-tracks"]) == 2
    assert "needs at least 6 track seeds" in capsys.readouterr().err
    assert cli.main(["evaluate", "--checkpoint", model, "--track", "default", "--episodes", "1", "--distinct-tracks"]) == 2
    assert "--distinct-tracks draws racelab's generated tracks" in capsys.readouterr().err


def test_the_action_table_gives_full_gas_or_refuses_an_unknown_name():
    from racelab.envs.wrappers import ACTION_TABLES, DiscreteActions

    def table(env):
        while not isinstance(env, DiscreteActions):
            env = env.env
        return env.table

    np.testing.assert_allclose(table(gym.make(V1, discrete_actions=True)), CARRACING_V3_ACTIONS)
    full = table(gym.make(V1, discrete_actions=True, action_table="full_gas"))
    assert full[3].tolist() == [1.0, 0.0]
    np.testing.assert_allclose(full, ACTION_TABLES["full_gas"])
    with pytest.raises(ValueError, match="TileRace-v1 argument action_table='gas' is not allowed: action_table must be one of 'carracing_v3', 'full_gas'"):
        gym.make(V1, discrete_actions=True, action_table="gas")


def test_full_gas_lifts_the_discrete_driver_that_carracing_v3s_gas_holds_back():
    """With CarRacing-v3's five actions (gas 0.2) the calibration's driver runs out of frames before the lap
    ends; the same five with gas 1.0 finish sooner and score more (chapter 04's action ablation)."""
    driver = calibration.TileDriver()
    own = [calibration.drive_tilerace(seed, driver, True) for seed in (0, 1)]
    full = [calibration.drive_tilerace(seed, driver, True, "full_gas") for seed in (0, 1)]
    assert all(e["frames"] == 1000 for e in own) and all(e["frames"] < 1000 for e in full)
    assert np.mean([e["score"] for e in full]) > np.mean([e["score"] for e in own]) + 50
