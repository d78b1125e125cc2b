"""What a Dreamer's world model foresees, against what happened: its imagined lidar over the
horizon beside the real scans, and its reward prediction error (chapter 07's diagnostics).

`record_episode` drives one episode with the agent (deterministic, as evaluated); `open_loop_errors`
cuts it into windows of ``context + horizon`` steps laid out as the sequence replay stores them
(`replay_layout`: o_t, the action a_{t−1} that led to it, the reward r_t received on arriving,
``first`` at the episode's start), filters the first ``context`` steps of each with the posterior and imagines the
remaining ``horizon`` from the recorded actions alone (`racelab.agents.rssm.WorldModel.open_loop`).
The errors per step ahead k = 1 … horizon:

    lidar RMSE_k  = sqrt(mean over windows and beams of (ô_{t0+c+k−1} − o_{t0+c+k−1})²)
    reward MAE_k  = mean over windows of |r̂ − r|

in the observation's own units (a share of the 10 m range with ``lidar_normalize``).
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from racelab.agents.dreamer import SequenceReplay
from racelab.experiments.training import env_from_metadata, load_agent
from racelab.rollout import rollout


def record_episode(agent, env: gym.Env, seed: int, max_steps: int | None = None) -> dict[str, np.ndarray]:
    """One deterministic episode of `agent` in `env` from ``reset(seed)``: the observations (T+1, D),
    the actions in the agent's [-1, 1] units (T, A), the rewards (T,) and whether it terminated."""
    agent.reset()
    episode = rollout(env, lambda obs, info: agent.act(obs, deterministic=True), seed=seed, max_steps=max_steps,
                      record=True)
    steps = episode.transitions
    observations = [np.ravel(o) for o in steps["obs"]] + [np.ravel(steps["next_obs"][-1])]
    return {"obs": np.array(observations, dtype=np.float32),
            "action": agent.normalize_action(np.array(steps["action"])),
            "reward": np.array(steps["reward"], dtype=np.float32), "terminated": bool(steps["terminated"][-1])}


def replay_layout(episode: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The episode as Dreamer trains on it: written into a `SequenceReplay` (o_t, a_{t−1}, r_t,
    first, terminal at every step t), its arrays."""
    obs, action = episode["obs"], episode["action"]
    replay = SequenceReplay(obs.shape[1], action.shape[1], capacity=len(obs))
    last = len(action) - 1
    for t in range(len(action)):
        replay.add(obs[t], action[t], episode["reward"][t], obs[t + 1], episode["terminated"] and t == last, episode=0)
    return {k: getattr(replay, k) for k in SequenceReplay.KEYS}


def open_loop_errors(world_model, episode: dict[str, np.ndarray], context: int = 5, horizon: int = 15,
                     stride: int = 10) -> dict:
    """The world model's open-loop errors on `episode` (`record_episode`), windows starting every
    `stride` steps: ``lidar_rmse`` and ``reward_mae`` per step ahead (horizon,), ``filtered_lidar_rmse``
    over the context steps, and the first window's real and imagined observations (context + horizon, D)."""
    layout = replay_layout(episode)
    length = context + horizon
    starts = list(range(0, len(layout["obs"]) - length + 1, stride))
    if not starts:
        raise ValueError(f"the episode has {len(layout['obs'])} steps, fewer than context + horizon = {length}: "
                         f"record a longer one or shorten the horizon")
    batch = {k: torch.as_tensor(np.stack([v[s:s + length] for s in starts]), dtype=torch.float32)
             for k, v in layout.items()}
    predicted = world_model.open_loop(batch, context)
    squared = (predicted["obs"] - batch["obs"]).pow(2)
    reward_error = (predicted["reward"] - batch["reward"]).abs()
    return {"context": context, "horizon": horizon, "windows": len(starts),
            "lidar_rmse": squared[:, context:].mean((0, 2)).sqrt().tolist(),
            "filtered_lidar_rmse": float(squared[:, :context].mean().sqrt()),
            "reward_mae": reward_error[:, context:].mean(0).tolist(),
            "real": batch["obs"][0].numpy(), "imagined": predicted["obs"][0].numpy()}


def diagnose(checkpoint, seed: int = 10_000, context: int = 5, horizon: int = 15, max_steps: int | None = None) -> dict:
    """`open_loop_errors` of a Dreamer checkpoint on one episode of its own env (reset with `seed`)."""
    agent = load_agent(checkpoint)
    if not hasattr(agent, "world_model"):
        raise ValueError(f"checkpoint {checkpoint} is a {agent.metadata.get('algorithm')} agent: only a Dreamer "
                         f"has a world model to diagnose")
    env_id, kwargs = env_from_metadata(f"checkpoint {checkpoint}", agent.metadata, None)
    env = gym.make(env_id, **kwargs)
    episode = record_episode(agent, env, seed, max_steps)
    env.close()
    return {**open_loop_errors(agent.world_model, episode, context, horizon), "episode_steps": len(episode["reward"])}


def plot_imagination(result: dict, out, title: str = "") -> None:
    """Real against imagined lidar at a few steps of the first window (beams left to right), and the
    errors against the steps ahead."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    context, horizon = result["context"], result["horizon"]
    shown = [context - 1, context, context + horizon // 2, context + horizon - 1]
    fig, axes = plt.subplots(1, len(shown) + 1, figsize=(3.2 * (len(shown) + 1), 3.0))
    for ax, t in zip(axes, shown):
        ax.plot(result["real"][t], color="k", lw=1.0, label="real")
        ax.plot(result["imagined"][t], color="tab:orange", lw=1.0, label="imagined")
        ax.set_title("filtered" if t < context else f"{t - context + 1} steps ahead")
        ax.set_xlabel("beam")
    axes[0].legend(fontsize=7)
    ahead = np.arange(1, horizon + 1)
    axes[-1].plot(ahead, result["lidar_rmse"], "o-", label="lidar RMSE")
    axes[-1].plot(ahead, result["reward_mae"], "s--", label="reward MAE")
    axes[-1].set_xlabel("steps ahead")
    axes[-1].legend(fontsize=7)
    fig.suptitle(title or f"imagined against real over the horizon ({result['windows']} windows)")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
