"""`python -m racelab train` / `evaluate`: the SAC family on a racelab setup, with provenance.

The agents (racelab.agents) know only Gymnasium; this module is where a racelab env, the
shipped demonstrations and an agent meet. A run directory holds:

- ``model.pt``: the final checkpoint (its metadata names the env id and its keyword arguments);
- ``best.pt`` / ``best.json``: the checkpoint at the end of the episode with the fastest training
  lap (paper 000 evaluates each algorithm's best model), when any episode lapped;
- ``log.csv``: one row per episode (env step, return, length, lap completed, lap time, wall time);
- ``model.json``: the command, seed, steps, wall time, env steps per second and commit.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import racelab  # noqa: F401  (registers the ids)
from racelab.experiments.demos import load_demonstrations
from racelab.paths import DATA_DIR
from racelab.experiments.provenance import provenance
from racelab.rollout import rollout
from racelab.sim.track import load_track

ALGORITHMS = ("sac", "sacfd", "sacbc", "sac_lambda", "sac_d")
DEMO_DIR = DATA_DIR / "demos"


def env_kwargs(algorithm: str, track: str) -> dict:
    """The env's keyword arguments: SAC-d (paper 000's dense baseline) is SAC on the dense reward
    |v| (1 - beta e_y), e_y measured from the racing line."""
    kwargs = {"track": track}
    if algorithm == "sac_d":
        from racelab.experiments.drive import reference_line
        from racelab.sim.vehicle import F1TENTH

        kwargs.update(reward="dense", reference_line=reference_line(load_track(track), F1TENTH, "race").xy.tolist())
    return kwargs


def default_demos(track: str) -> Path:
    return DEMO_DIR / f"{load_track(track).name}_mpc.npz"


def train_run(algorithm: str, env_id: str, track: str, steps: int, seed: int, out: str | Path,
              demos: str | Path | None = None, progress: bool = True, **config) -> dict:
    from racelab.agents.sac import SACConfig, train

    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; valid: {', '.join(ALGORITHMS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    kwargs = env_kwargs(algorithm, track)
    env = gym.make(env_id, **kwargs)
    variant = "sac" if algorithm == "sac_d" else algorithm
    demonstrations = None
    if variant != "sac":
        demonstrations = load_demonstrations(demos or default_demos(track))
    start = time.perf_counter()
    fastest = {"lap_time_s": float("inf")}
    base = {"algorithm": algorithm, "env_id": env_id, "env_kwargs": kwargs, "seed": seed}

    def keep_fastest(agent, row) -> bool:
        if row["lap_completed"] and row["lap_time_s"] is not None and row["lap_time_s"] < fastest["lap_time_s"]:
            fastest.update(lap_time_s=row["lap_time_s"], env_step=row["env_step"])
            meta = {**base, "training_lap_time_s": row["lap_time_s"], "env_step": row["env_step"]}
            agent.save(out / "best.pt", metadata=meta)
            (out / "best.json").write_text(json.dumps(meta, indent=2))
        return False

    agent, history = train(env, SACConfig(variant=variant, **config), total_steps=steps, seed=seed,
                           demonstrations=demonstrations, log_csv=out / "log.csv", progress=progress,
                           callback=keep_fastest)
    wall = time.perf_counter() - start
    call = (f"racelab.experiments.training.train_run({algorithm!r}, {env_id!r}, {track!r}, steps={steps}, seed={seed}, "
            f"out={str(out)!r}" + (f", demos={str(demos)!r}" if demos else "") + "".join(f", {k}={v!r}" for k, v in config.items()) + ")")
    record = provenance(wall, call=call, **base, steps=steps, fastest_training_lap=fastest if "env_step" in fastest else None,
                        env_steps_per_s=round(steps / wall, 1), episodes=len(history),
                        first_lap_step=next((row["env_step"] for row in history if row["lap_completed"]), None))
    agent.save(out / "model.pt", metadata=record)
    (out / "model.json").write_text(json.dumps(record, indent=2))
    env.close()
    return record


def evaluate_checkpoint(checkpoint: str | Path, episodes: int = 20, seed: int = 10_000) -> dict:
    """Deterministic-policy episodes from the checkpoint's own env; the same JSON shape as `drive`."""
    from racelab.agents.sac import SAC
    from racelab.experiments.drive import summarise

    agent = SAC.load(checkpoint)
    meta = agent.metadata
    env = gym.make(meta["env_id"], **meta["env_kwargs"])
    runs = [rollout(env, lambda obs, info: agent.act(obs, deterministic=True), seed=seed + k) for k in range(episodes)]
    env.close()
    result = summarise(load_track(meta["env_kwargs"]["track"]).name, meta["algorithm"], None, runs)
    result["checkpoint"] = str(checkpoint)
    result["seed"] = seed  # episode k is reset with seed + k
    result["returns"] = [float(np.round(r.total_reward, 3)) for r in runs]
    return result
