"""How the evaluation episodes that ran out of time end: replays a recorded chapter 06 run's final
model on its own track with the evaluation's reset seeds (10,000 + e, as `racelab evaluate`), and
prints per episode how it ended, its progress, the share of its steps below the env's standstill
speed, the share driven backwards, and its speed over the second half.

    python data/runs/chapter06_pilots/standstill.py td3_3mps_columbia_s1 ... > standstill.txt
"""
import sys

import gymnasium as gym
import numpy as np

import racelab  # noqa: F401  (registers the envs)
from racelab.experiments.training import env_from_metadata, load_agent
from racelab.rollout import rollout

for name in sys.argv[1:]:
    checkpoint = f"data/runs/chapter06/{name}/model.pt"
    agent = load_agent(checkpoint)
    env_id, kwargs = env_from_metadata(checkpoint, agent.metadata, None)
    env = gym.make(env_id, **kwargs)
    still = env.unwrapped.standstill_mps
    for e in range(5):
        forward = []

        def policy(obs, info):
            forward.append(info["velocity"][0])
            return agent.act(obs, deterministic=True)

        episode = rollout(env, policy, seed=10_000 + e)
        v = np.abs(np.array(forward))
        end = "lap" if episode.completed else "crash" if episode.crashed else "time limit"
        print(f"{name} episode {e}: {end}, progress {episode.progress:.2f}, {episode.steps} steps, "
              f"{np.mean(v < still):.0%} of them below {still:g} m/s, {np.mean(np.array(forward) < -0.05):.0%} "
              f"backwards; second half mean speed {v[len(v) // 2:].mean():.2f} m/s")
