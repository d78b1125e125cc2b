import numpy as np
import pytest

from racelab.experiments.demos import (DEMO_SCHEMA, SCHEMA_VERSION, collect_mpc_demonstrations, lap_time_stats,
                                      load_demonstrations, save_demonstrations)


@pytest.fixture(scope="module")
def demos():
    return collect_mpc_demonstrations("ciirc", episodes=2, seed=0, progress=False)


def test_mpc_demonstrations_complete_laps_in_the_sparse_race_layout(demos):
    assert demos["obs"].shape[1] == 60 and demos["obs"].dtype == np.float32
    assert len(demos["obs"]) == len(demos["action"]) == len(demos["next_obs"])
    assert set(np.unique(demos["episode_id"])) == {0, 1}
    assert np.all(np.isfinite(demos["episode_lap_time"]))  # the MPC finishes its laps
    assert np.all(np.abs(demos["action"]) <= 1.0)
    # next_obs of a step is the obs of the next step within an episode
    same = demos["episode_id"][1:] == demos["episode_id"][:-1]
    assert np.array_equal(demos["next_obs"][:-1][same], demos["obs"][1:][same])
    stats = lap_time_stats(demos)
    assert stats["completed"] == 2 and stats["mean_lap_time_s"] > 0


def test_save_and_load_round_trip(demos, tmp_path):
    path = tmp_path / "demos.npz"
    save_demonstrations(demos, path)
    loaded = load_demonstrations(path)
    for field in DEMO_SCHEMA:
        assert np.array_equal(loaded[field], demos[field], equal_nan=True)
    assert loaded["meta"]["schema_version"] == SCHEMA_VERSION


def test_loader_refuses_missing_fields_wrong_versions_and_other_files(demos, tmp_path):
    missing = {k: v for k, v in demos.items() if k != "reward"}
    save_demonstrations(missing, tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="missing field 'reward'"):
        load_demonstrations(tmp_path / "missing.npz")
    old = dict(demos, meta={**demos["meta"], "schema_version": 0})
    save_demonstrations(old, tmp_path / "old.npz")
    with pytest.raises(ValueError, match="schema_version is 0"):
        load_demonstrations(tmp_path / "old.npz")
    (tmp_path / "junk.npz").write_bytes(b"not an archive")
    with pytest.raises(ValueError, match="not a demonstration file"):
        load_demonstrations(tmp_path / "junk.npz")
    with pytest.raises(FileNotFoundError):
        load_demonstrations(tmp_path / "nothing.npz")
    shape = dict(demos, reward=demos["reward"][:, None])
    save_demonstrations(shape, tmp_path / "shape.npz")
    with pytest.raises(ValueError, match="field 'reward'"):
        load_demonstrations(tmp_path / "shape.npz")
