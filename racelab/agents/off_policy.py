"""What every off-policy agent here (SAC, TD3, DQN) shares: the agent's plumbing and the training loop.

- `OffPolicyAgent`: a Box observation space; a Box action space with actions rescaled between the
  env's bounds and [-1, 1] (the replay buffer stores the [-1, 1] action), or for DQN
  (``ACTION_SPACE = Discrete``) a Discrete one; checkpoints (`save` / `load`, every field of a stranger's
  file checked before a network is built) and the training state a resume checkpoint holds.
  A subclass builds its networks, optimisers and replay buffer, and writes `policy` (the action
  in [-1, 1] for a batch of observations), `explore` (the action taken while training) and
  `update` (one gradient step on a batch, returning its losses); `random_action` is the warm-up's.
- `train`: the outer loop of both papers' algorithms: uniform random actions for the first
  ``learning_starts`` steps, then ``explore``; every ``update_every`` steps ``gradient_steps``
  updates; a CSV row per episode (``log.csv``) and its averaged losses (``losses.csv``);
  resume checkpoints at episode boundaries that continue the run bit for bit.
"""
from __future__ import annotations

import random
import time
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from racelab.agents.base import Agent
from racelab.agents.common import (CSV_COLUMNS, Interruption, TrainingLogs, episode_row, first_lap_time,  # noqa: F401
                                   flat_dim, read_tagged, seed_everything)
from racelab.atomic import atomic_write

# ----------------------------------------------------------------------------------------------
# Checkpoint fields, checked
# ----------------------------------------------------------------------------------------------
def finite_number(value) -> bool:
    return (isinstance(value, (float, int, torch.Tensor)) and torch.as_tensor(value).numel() == 1
            and bool(torch.isfinite(torch.as_tensor(value)).all()))


# ----------------------------------------------------------------------------------------------
# The agent's plumbing
# ----------------------------------------------------------------------------------------------
class OffPolicyAgent(Agent):
    """Spaces, action scaling and training state of an off-policy agent; its checkpoints are
    `racelab.agents.base.Agent`'s, its training state adds the replay buffer.

    A subclass sets what `Agent` asks for (``kind``, ``CONFIG``, ``MODULES``, ``NETWORKS``, ``TARGETS``,
    ``SCALARS``) and ``LOSS_COLUMNS`` (its losses.csv header); it builds ``self.buffer`` and its
    networks, and writes `policy`, `explore` and `update`.
    """

    LOSS_COLUMNS: tuple[str, ...]
    ACTION_SPACE: type = gym.spaces.Box  # the kind of action space the agent acts in (DQN: Discrete)

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, config):
        name = type(self).__name__
        for what, space, kind in (("observation", observation_space, gym.spaces.Box),
                                  ("action", action_space, self.ACTION_SPACE)):
            if not isinstance(space, kind):
                raise ValueError(f"{name} needs a {kind.__name__} {what} space, got {space} (a Dict observation can "
                                 "be flattened with gymnasium.wrappers.FlattenObservation)")
        self.config = config
        self.observation_space, self.action_space = observation_space, action_space
        self.obs_dim = flat_dim(observation_space)
        if isinstance(action_space, gym.spaces.Box):
            if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
                raise ValueError(f"{name} needs a bounded action space, got {action_space}")
            self.act_dim = flat_dim(action_space)
            self.act_low = action_space.low.astype(np.float32).ravel()
            self.act_high = action_space.high.astype(np.float32).ravel()
        self.n_updates = 0
        self.metadata: dict = {}  # what `save` was given, restored by `load`

    # --- acting -------------------------------------------------------------------------------
    def normalize_action(self, action: np.ndarray) -> np.ndarray:
        """Env units -> [-1, 1] (clipped)."""
        return np.clip(2 * (action - self.act_low) / (self.act_high - self.act_low) - 1, -1, 1).astype(np.float32)

    def to_env_action(self, action: np.ndarray) -> np.ndarray:
        """[-1, 1] -> env units."""
        return (self.act_low + (action + 1) * 0.5 * (self.act_high - self.act_low)).reshape(self.action_space.shape)

    def policy(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """The action in [-1, 1]^|A| for observations ``obs`` (no gradients needed)."""
        raise NotImplementedError

    def act(self, obs, deterministic: bool = False) -> np.ndarray:
        """An action for one observation, in the env's units."""
        with torch.no_grad():
            a = self.policy(torch.as_tensor(np.ravel(obs), dtype=torch.float32), deterministic)
        return self.to_env_action(a.numpy())

    def explore(self, obs, rng: np.random.Generator) -> np.ndarray:
        """The action taken while training (after the random warm-up), in the env's units; ``rng`` is
        the training loop's generator, saved in resume checkpoints."""
        raise NotImplementedError

    def random_action(self, rng: np.random.Generator) -> np.ndarray:
        """A warm-up action: uniform in the action box, in the env's units."""
        return self.to_env_action(rng.uniform(-1, 1, self.act_dim).astype(np.float32))

    def warmup_action(self, obs, info: dict, rng: np.random.Generator) -> np.ndarray:
        """The action of a warm-up step, given the observation and its ``info``: `random_action` (Dreamer
        prefills with a given policy instead)."""
        return self.random_action(rng)

    # --- training hooks -----------------------------------------------------------------------
    def sample_batches(self) -> tuple[dict, dict | None]:
        """The arguments of `update`: a batch from the replay buffer (and an agent's extra batch)."""
        return self.buffer.sample(self.config.batch_size, "main"), None

    def update(self, batch: dict, extra: dict | None = None) -> dict[str, float]:
        raise NotImplementedError

    def end_episode(self, episode: int, lap_time: float | None) -> int:
        """Called at each episode's end with its lap time (None: no lap)."""
        return 0

    # --- checkpoints (`racelab.agents.base.Agent`), with the replay buffer in the training state ----
    def checkpoint_state(self, ckpt: dict) -> dict:
        return {**ckpt, "buffer": None}  # a checkpoint file holds no replay buffer: keep this agent's

    def training_state(self) -> dict:
        """Everything `act` and `update` depend on, the replay buffer included (what resuming needs)."""
        return {**super().training_state(), "buffer": self.buffer.state_dict()}

    def load_training_state(self, state: dict, path) -> None:
        """Restore `training_state` (``buffer`` None: keep this agent's buffer); ``path`` names the file
        in errors. Refuses non-finite weights."""
        super().load_training_state(state, path)
        if state["buffer"] is not None:
            self.buffer.load_state_dict(state["buffer"])


# ----------------------------------------------------------------------------------------------
# Logs and resume checkpoints
# ----------------------------------------------------------------------------------------------
RESUME_FORMAT = "racelab-resume"


def loss_row(step: int, episode: int, losses: dict[str, list[float]], columns) -> dict | None:
    """The episode's losses.csv row: each of `update`'s outputs averaged over the gradient steps that
    returned it; ``updates`` counts the steps (the count of the output returned most often: every step
    returns its main loss, e.g. ``loss_q``)."""
    if not losses:
        return None
    return {"env_step": step, "episode": episode, "updates": max(len(v) for v in losses.values()),
            **{k: float(np.mean(losses[k])) if k in losses else "" for k in columns[3:]}}


def save_resume(path, agent: OffPolicyAgent, rng: np.random.Generator, env: gym.Env, logs: TrainingLogs, loop: dict,
                extra: dict | None) -> None:
    """Write the whole training state at an episode boundary (see `train`), atomically."""
    state = {"format": RESUME_FORMAT, "loop": loop, "agent": agent.training_state(), "log_sizes": logs.sizes(),
             "extra": dict(extra or {}),
             "rng": {"torch": torch.get_rng_state(), "numpy": rng.bit_generator.state, "python": random.getstate(),
                     "env": env.unwrapped.np_random.bit_generator.state}}
    with atomic_write(path, "wb") as fh:
        torch.save(state, fh)


def load_resume(path, agent: OffPolicyAgent, rng: np.random.Generator, env: gym.Env, logs: TrainingLogs, seed: int,
                extra: dict | None) -> dict:
    """Restore what `save_resume` wrote into a freshly built agent, RNGs, env and logs; returns the loop state."""
    state = read_tagged(path, RESUME_FORMAT, "resume checkpoint")
    if state["loop"]["seed"] != seed:
        raise ValueError(f"resume checkpoint {path} is of seed {state['loop']['seed']}, not {seed}")
    agent.load_training_state(state["agent"], path)
    torch.set_rng_state(state["rng"]["torch"])
    rng.bit_generator.state = state["rng"]["numpy"]
    random.setstate(state["rng"]["python"])
    env.unwrapped.np_random = np.random.Generator(np.random.PCG64())
    env.unwrapped.np_random.bit_generator.state = state["rng"]["env"]
    logs.restore(state["log_sizes"], path)
    if extra is not None:
        extra.clear()
        extra.update(state["extra"])
    return state["loop"]


# ----------------------------------------------------------------------------------------------
# The training loop
# ----------------------------------------------------------------------------------------------
def train(make_agent: Callable[[], OffPolicyAgent], env: gym.Env, total_steps: int, seed: int = 0, log_csv=None,
          progress: bool = True, callback: Callable | None = None, threads: int | None = 1, resume_file=None,
          resume_every: int | None = None, resume_extra: dict | None = None, label: str = "agent"):
    """Train the agent ``make_agent()`` builds (after seeding) on ``env`` for ``total_steps`` env steps.

    The first ``learning_starts`` steps use the agent's `warmup_action` (uniform random actions but for
    Dreamer's prefill policy); afterwards `explore`, and every
    ``update_every`` steps ``gradient_steps`` calls of ``update`` (all three from the agent's config).
    At each episode's end the episode is logged and handed to ``end_episode`` with its lap time (the
    first entry of ``info["lap_times"]`` when the env reports laps).

    ``log_csv``: path of a CSV log, one row per finished episode (`CSV_COLUMNS`); the lap columns
    are empty when the env does not report ``lap_times``. Beside it, ``losses.csv``: one row per
    episode with gradient steps, ``update``'s outputs averaged over them (the agent's ``LOSS_COLUMNS``).
    ``callback(agent, row)`` is called after each episode; returning True stops training.
    ``threads``: torch threads during training (restored afterwards); None leaves torch's setting alone.

    Resuming: with ``resume_file`` and ``resume_every``, at the end of the first episode after every
    ``resume_every`` env steps (only at episode boundaries, so no env state of an episode in progress
    needs saving), the whole training state goes to ``resume_file``: the agent (networks, optimisers,
    its scalars, the replay buffer), the RNG states (torch's, the loop's numpy generator, the buffer
    sampler's, Python's ``random``, the env's ``np_random``), the step, episode counter, history, wall
    time, the logs' lengths and ``resume_extra`` (a dict of the caller's own state, e.g. its
    callback's). When ``resume_file`` exists at the start, training continues from it (and
    ``resume_extra`` is refilled in place): the logs (but their wall_s) and the weights come out bit
    for bit as if never stopped.

    Deterministic given ``seed``: torch's generator, the numpy generator of the warm-up actions and
    exploration noise, the replay buffer's sampler and the first ``env.reset`` are all seeded from it.
    Returns (agent, history), history being the list of logged rows.
    """
    previous_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    logs = None
    with Interruption() as interruption:
        try:
            rng = seed_everything(seed)
            agent = make_agent()
            config = agent.config
            logs = TrainingLogs(log_csv, agent.LOSS_COLUMNS)
            if resume_file is not None and Path(resume_file).exists():
                loop = load_resume(resume_file, agent, rng, env, logs, seed, resume_extra)
                obs, info = env.reset()  # the env's np_random is where it was at the saved episode's end
            else:
                loop = {"seed": seed, "step": 0, "episode": 0, "history": [], "wall_s": 0.0}
                logs.start()
                obs, info = env.reset(seed=seed)
            history, episode, saved_at = loop["history"], loop["episode"], loop["step"]
            ep_return, ep_length, losses, start = 0.0, 0, {}, time.perf_counter() - loop["wall_s"]
            bar = tqdm(range(loop["step"] + 1, total_steps + 1), disable=not progress, desc=f"{label} seed {seed}",
                       initial=loop["step"], total=total_steps)
            for step in bar:
                interruption.check(step)
                if step <= config.learning_starts:
                    action = agent.warmup_action(obs, info, rng)
                else:
                    action = agent.explore(obs, rng)
                next_obs, reward, terminated, truncated, info = env.step(action)
                agent.buffer.add(obs, agent.normalize_action(np.ravel(action)), reward, next_obs, terminated, episode)
                obs, ep_return, ep_length = next_obs, ep_return + float(reward), ep_length + 1

                if step > config.learning_starts and step % config.update_every == 0:
                    for _ in range(config.gradient_steps):
                        for key, value in agent.update(*agent.sample_batches()).items():
                            losses.setdefault(key, []).append(value)

                if terminated or truncated:
                    row = episode_row(step, episode, ep_return, ep_length, info, time.perf_counter() - start)
                    agent.end_episode(episode, first_lap_time(info))
                    history.append(row)
                    logs.write(row, loss_row(step, episode, losses, agent.LOSS_COLUMNS))
                    bar.set_postfix(episode=episode, ret=f"{ep_return:.1f}")
                    if callback is not None and callback(agent, row):
                        break
                    episode, ep_return, ep_length, losses = episode + 1, 0.0, 0, {}
                    due = resume_file is not None and resume_every and step - saved_at >= resume_every
                    if due and step < total_steps:
                        save_resume(resume_file, agent, rng, env, logs, {"seed": seed, "step": step, "episode": episode,
                                    "history": history, "wall_s": time.perf_counter() - start}, resume_extra)
                        saved_at = step
                    obs, info = env.reset()
            return agent, history
        finally:
            if logs is not None:
                logs.close()
            torch.set_num_threads(previous_threads)
