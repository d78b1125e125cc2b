"""Speed benchmarks: environment steps per second, single process, random actions, resets included.

Each case is made with `gymnasium.make` and its default wrappers, as a user would; the first
episode (JIT compilation, caches) is run before the clock starts.
"""
from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

import racelab  # noqa: F401  (registers the ids)

CASES = {
    "f1tenth_lidar1080": ("racelab/F1Tenth-v0", {}),
    "sparse_lidar21": ("racelab/SparseRace-v0", {}),
    "camera96": ("racelab/TileRace-v0", {}),
    "deepracer_camera_lidar64": ("racelab/DeepRacer-v0", {}),
}


def env_steps_per_second(env_id: str, kwargs: dict, steps: int, seed: int = 0) -> dict:
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    for _ in range(200):  # warm-up
        if any(env.step(env.action_space.sample())[2:4]):
            env.reset()
    episodes = 0
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
            episodes += 1
    elapsed = time.perf_counter() - start
    env.close()
    return {"steps_per_s": round(steps / elapsed, 1), "us_per_step": round(1e6 * elapsed / steps, 2),
            "steps": steps, "episodes_reset": episodes}


def physics_steps_per_second(steps: int, seed: int = 0) -> dict:
    """One car's tire model and pymunk step on the default track, random commands, no sensors."""
    from racelab.track import load_track
    from racelab.vehicle import F1TENTH
    from racelab.world import World

    track = load_track("default")
    world = World(track, 0.0)
    car = world.add_car(F1TENTH)
    car.place(*track.pose_at(0.0))
    commands = np.random.default_rng(seed).uniform(-1, 1, size=(steps, 2))
    start = time.perf_counter()
    for motor, steer in commands:
        world.step([(motor, steer)], 0.01)
    elapsed = time.perf_counter() - start
    return {"steps_per_s": round(steps / elapsed, 1), "us_per_step": round(1e6 * elapsed / steps, 2), "steps": steps}


def run(steps: int = 20000, cases: list[str] | None = None) -> dict:
    names = cases or [*CASES, "physics_only"]
    unknown = [n for n in names if n not in CASES and n != "physics_only"]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; known: {', '.join([*CASES, 'physics_only'])}")
    results = {}
    for name in names:
        if name == "physics_only":
            results[name] = physics_steps_per_second(steps)
        else:
            env_id, kwargs = CASES[name]
            results[name] = {"env_id": env_id, **env_steps_per_second(env_id, kwargs, steps)}
    return results
