"""Speed benchmarks: environment steps per second, single process, random actions, resets included.

Each case is made with `gymnasium.make` and its default wrappers, as a user would; a warm-up
(JIT compilation, caches) runs before the clock starts, and the random actions are drawn
before it too (the clock measures the environment, not the sampler).
"""
from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

import racelab  # noqa: F401  (registers the ids)
from racelab.experiments.chapters.chapter04 import CHAPTER04_CONFIG, CHAPTER04_ENVS
from racelab.experiments.drive import controller_policy, make_drive_env
from racelab.experiments.training import agent_config, train_agent

CASES = {
    "f1tenth_lidar1080": ("racelab/F1Tenth-v0", {}),
    "sparse_lidar21": ("racelab/SparseRace-v0", {}),
    "camera96": ("racelab/TileRace-v0", {}),
    "deepracer_camera_lidar64": ("racelab/DeepRacer-v0", {}),
    # Gymnasium's CarRacing-v3 as chapter 04 trains on it (frame skip 3, paper 003's early stop): a step is a decision
    "carracing_frames": ("racelab/CarRacingFrames-v0", {"max_negative_steps": 50}),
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
    actions = [env.action_space.sample() for _ in range(steps)]  # drawn before the clock starts
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
            episodes += 1
    elapsed = time.perf_counter() - start
    env.close()
    return {"steps_per_s": round(steps / elapsed, 1), "us_per_step": round(1e6 * elapsed / steps, 2),
            "steps": steps, "episodes_reset": episodes}


def physics_steps_per_second(steps: int, seed: int = 0) -> dict:
    """One car's tire model and pymunk step on the default track, random commands, no sensors."""
    from racelab.sim.track import load_track
    from racelab.sim.vehicle import F1TENTH
    from racelab.sim.world import World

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


def generated_track_resets(resets: int, seed: int = 0) -> dict:
    """CPU time per reset of F1TenthGenerated-v0 (chapter 06's lidar settings, the default track
    ranges): each generates a new track and builds its walls. CPU time, not wall time, so other
    processes on the machine do not inflate it."""
    from racelab.envs.generated_tracks import ENV_ID

    env = gym.make(ENV_ID, lidar_pool=10, lidar_normalize=True, action_repeat=4, spawn="random")
    env.reset(seed=seed)  # warm-up (JIT)
    times = []
    for _ in range(resets):
        start = time.process_time()
        env.reset()  # a track seed the generator has not drawn yet (no cache hit, as in training)
        times.append(time.process_time() - start)
    env.close()
    ms = 1e3 * np.asarray(times)
    return {"env_id": ENV_ID, "cpu_ms_per_reset_median": round(float(np.median(ms)), 1),
            "cpu_ms_per_reset_mean": round(float(np.mean(ms)), 1),
            "cpu_ms_per_reset_p90": round(float(np.percentile(ms, 90)), 1), "resets": resets}


VECTOR_CASES = {f"deepracer_{vector}{n}": (vector, n) for vector, n in
                (("sync", 1), ("sync", 2), ("sync", 4), ("async", 2), ("async", 4))}
PPO_CASES = {f"ppo_{vector}{n}": (vector, n) for vector, n in (("sync", 1), ("sync", 2), ("sync", 4), ("async", 2))}
DEEPRACER_DISCRETE = ("racelab/DeepRacer-v0", {"discrete_actions": True})


def load_average() -> float:
    import os

    return round(os.getloadavg()[0], 2)


def vector_env_steps_per_second(vector: str, num_envs: int, steps: int, seed: int = 0) -> dict:
    """DeepRacer-v0 (discrete actions) in the vector env PPO trains with (`racelab.agents.ppo.make_vector_env`:
    Sync or Async, no autoreset, an ended episode reset by mask as `ppo.train` does), random actions
    drawn before the clock starts; env steps per second over all envs (wall time; ``main_cpu_s``: this
    process' CPU time, which for async leaves out the workers')."""
    from racelab.agents import ppo

    env_id, kwargs = DEEPRACER_DISCRETE
    envs = ppo.make_vector_env(lambda: gym.make(env_id, **kwargs), ppo.PPOConfig(num_envs=num_envs, vector=vector))
    envs.action_space.seed(seed)
    actions = [envs.action_space.sample() for _ in range(steps // num_envs + 50)]
    envs.reset(seed=seed)
    for i, action in enumerate(actions):
        if i == 50:  # the first 50 vector steps warm up
            load, start, cpu = load_average(), time.perf_counter(), time.process_time()
        _, _, terminated, truncated, _ = envs.step(action)
        done = terminated | truncated
        if done.any():
            envs.reset(options={"reset_mask": done})
    elapsed = time.perf_counter() - start
    envs.close()
    cpu = time.process_time() - cpu
    n = (len(actions) - 50) * num_envs
    return {"steps_per_s": round(n / elapsed, 1), "us_per_step": round(1e6 * elapsed / n, 2), "steps": n,
            "main_cpu_s": round(cpu, 2), "load_average_1min": [load, load_average()]}


def ppo_steps_per_second(vector: str, num_envs: int, steps: int, seed: int = 0) -> dict:
    """`racelab.agents.ppo.train` on DeepRacer-v0 (discrete actions) with paper 002's settings
    (`PPOConfig`'s defaults: its network, 512-step rollouts, 5 epochs of 64-transition minibatches)
    and ``num_envs`` envs in a Sync or Async vector env: env steps per second of training, wall time
    (vector env start-up included, after a one-rollout warm-up run); ``main_cpu_s`` is the training
    process' own CPU time (async workers excluded)."""
    from racelab.agents import ppo

    env_id, kwargs = DEEPRACER_DISCRETE
    config = ppo.PPOConfig(num_envs=num_envs, vector=vector)

    def make_env():
        return gym.make(env_id, **kwargs)
    ppo.train(make_env, config, total_steps=512, seed=seed, progress=False)  # warm-up (JIT, first optimiser steps)
    load, start, cpu = load_average(), time.perf_counter(), time.process_time()
    ppo.train(make_env, config, total_steps=steps, seed=seed, progress=False)
    elapsed = time.perf_counter() - start
    return {"steps_per_s": round(steps / elapsed, 1), "us_per_step": round(1e6 * elapsed / steps, 2), "steps": steps,
            "main_cpu_s": round(time.process_time() - cpu, 2), "load_average_1min": [load, load_average()]}


# chapter 07's lidar (1080 beams pooled by 10), imagination from all 16 x 32 posterior states or from 128 of them
DREAMER_CASES = {"dreamer_update": (108, 0), "dreamer_update_128starts": (108, 128)}


def dreamer_update_cost(rays: int, imagine_starts: int, updates: int, seed: int = 0) -> dict:
    """Seconds per `racelab.agents.dreamer.Dreamer.update` (world model, imagination, actor, critic) in
    `DreamerConfig`'s compact configuration (deterministic 200, stochastic 30, 200 units, batches of
    16 x 32 steps, horizon 15; ``imagine_starts`` as `DreamerConfig`'s) on a ``rays``-beam lidar vector
    and a 2-D action, in torch's current threads (`racelab bench` under OMP_NUM_THREADS=1: one core),
    after two warm-up updates; the replay holds uniform random steps (the cost does not depend on the
    values). Wall and CPU time (on a shared machine the CPU time is the fairer figure), and the wall
    time of one acting step (filter an observation, sample the actor)."""
    import torch

    from racelab.agents.dreamer import Dreamer, DreamerConfig

    torch.manual_seed(seed)
    obs_space = gym.spaces.Box(0.0, 1.0, (rays,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    config = DreamerConfig(imagine_starts=imagine_starts)
    agent = Dreamer(obs_space, act_space, config, seed=seed)
    rng = np.random.default_rng(seed)
    for step in range(2000):
        agent.buffer.add(rng.random(rays), rng.uniform(-1, 1, 2), rng.normal(), rng.random(rays), step % 500 == 499,
                         step // 500)
    for _ in range(2):  # warm-up
        agent.update(*agent.sample_batches())
    load, start, cpu = load_average(), time.perf_counter(), time.process_time()
    for _ in range(updates):
        agent.update(*agent.sample_batches())
    per_update, cpu_per_update = (time.perf_counter() - start) / updates, (time.process_time() - cpu) / updates
    observations = [torch.as_tensor(rng.random(rays), dtype=torch.float32) for _ in range(200)]
    act_start = time.perf_counter()
    for obs in observations:
        agent.policy(obs, deterministic=False)
    per_act = (time.perf_counter() - act_start) / len(observations)
    return {"s_per_update": round(per_update, 3), "cpu_s_per_update": round(cpu_per_update, 3), "updates": updates,
            "ms_per_act": round(1e3 * per_act, 3), "torch_threads": torch.get_num_threads(), "rays": rays, "batch": [config.batch_size, config.batch_length],
            "horizon": config.horizon, "imagine_starts": imagine_starts,
            "load_average_1min": [load, load_average()]}


# chapter 04's agents from pixels on TileRace-v1 (paper 003's set-up: 3 frames of 96x96, frame skip 3), with the
# chapter's settings (`chapter04.CHAPTER04_CONFIG`, `chapter04.CHAPTER04_ENVS`)
PIXEL_CASES = {"pixels_dqn": "dqn", "pixels_sac": "sac", "pixels_ppo": "ppo"}
PIXEL_ENV_ID = "racelab/TileRace-v1"
# Ways to run paper 003's CNN on this CPU (`cnn_cost`): the default, NHWC tensors, bfloat16 autocast,
# torch without oneDNN, and torch.compile, on one thread; and the default on two.
CNN_VARIANTS = ("fp32", "channels_last", "bf16", "no_onednn", "compile")
CNN_CASE = "pixels_cnn"
CNN_RUNS = {**{f"{variant}_1thread": (variant, 1) for variant in CNN_VARIANTS}, "fp32_2threads": ("fp32", 2)}


def paper_cnn_step(net, optimizer, frames, variant: str):
    """One batch through the network (its outputs, float32) and one Adam step on a stand-in loss, the
    mean square of the outputs: a forward and backward pass of the shape an agent's update makes."""
    import torch

    if variant == "channels_last":
        frames = frames.contiguous(memory_format=torch.channels_last)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=variant == "bf16"):
        out = net(frames).float()
    optimizer.zero_grad()
    out.pow(2).mean().backward()
    optimizer.step()
    return out


def cnn_cost(variant: str = "fp32", threads: int = 1, updates: int = 30, n_out: int = 5, seed: int = 0) -> dict:
    """Paper 003's CNN (`frames.PaperCNN`, 3 x 96 x 96 frames, FC 400 256, ``n_out`` outputs) in one
    of `CNN_VARIANTS`, on ``threads`` torch threads (restored afterwards): wall ms of one batch-64 forward-backward-Adam step
    and of one action (a forward pass on one observation), and how far the variant's first outputs
    and its weights after the timed steps are from the fp32 network's on the same batches (largest
    absolute difference)."""
    import contextlib
    import copy

    import torch

    from racelab.agents.frames import PaperCNN

    if variant not in CNN_VARIANTS:
        raise ValueError(f"unknown CNN variant {variant!r}; known: {', '.join(CNN_VARIANTS)}")
    torch.manual_seed(seed)
    reference = PaperCNN((3, 96, 96), n_out, (400, 256))
    net = copy.deepcopy(reference)
    if variant == "channels_last":
        net = net.to(memory_format=torch.channels_last)
    runner = torch.compile(net) if variant == "compile" else net
    batches = torch.randint(0, 256, (updates + 3, 64, 3, 96, 96), dtype=torch.uint8,
                            generator=torch.Generator().manual_seed(seed))
    optimizers = [torch.optim.Adam(n.parameters(), 1e-4) for n in (reference, net)]
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)  # both networks on the same threads: the same sums in the same order
    try:
        with torch.backends.mkldnn.flags(enabled=False) if variant == "no_onednn" else contextlib.nullcontext():
            first = paper_cnn_step(runner, optimizers[1], batches[0], variant).detach()
            for batch in batches[1:3]:  # warm-up (compilation, oneDNN's primitive caches)
                paper_cnn_step(runner, optimizers[1], batch, variant)
            start = time.perf_counter()
            for batch in batches[3:]:
                paper_cnn_step(runner, optimizers[1], batch, variant)
            per_update = (time.perf_counter() - start) / updates
            with torch.no_grad():
                runner(batches[0, :1])  # warm-up for a batch of one
                start = time.perf_counter()
                for i in range(50):
                    runner(batches[0, i % 64:i % 64 + 1])
                per_act = (time.perf_counter() - start) / 50
        first_reference = paper_cnn_step(reference, optimizers[0], batches[0], "fp32").detach()
        for batch in batches[1:]:
            paper_cnn_step(reference, optimizers[0], batch, "fp32")
    finally:
        torch.set_num_threads(previous_threads)
    with torch.no_grad():
        weights = max(float((a - b).abs().max()) for a, b in zip(reference.parameters(), net.parameters()))
    return {"variant": variant, "ms_per_update": round(1e3 * per_update, 2), "ms_per_act": round(1e3 * per_act, 3),
            "max_output_difference": float((first - first_reference).abs().max()),
            "max_weight_difference_after_updates": weights, "updates": updates, "torch_threads": threads}


class CallClock:
    """Wall time inside an object's methods (`wrap`), counted from `start`: where a training loop's time goes."""

    def __init__(self):
        self.seconds, self.calls, self.started = {}, {}, None

    def wrap(self, owner, method: str, part: str) -> None:
        inner = getattr(owner, method)

        def timed(*args, **kwargs):
            begin = time.perf_counter()
            result = inner(*args, **kwargs)
            if self.started is not None:
                self.seconds[part] = self.seconds.get(part, 0.0) + time.perf_counter() - begin
                self.calls[method] = self.calls.get(method, 0) + 1
            return result
        setattr(owner, method, timed)  # on the instance: the class and other instances are untouched

    def start(self) -> None:
        self.started = time.perf_counter()


# the agent's methods that run its networks in the training loop: acting, and learning
AGENT_PARTS = {"dqn": {"explore": "act", "update": "update", "sample_batches": "replay"},
               "sac": {"explore": "act", "update": "update", "sample_batches": "replay"},
               "ppo": {"step": "act", "value": "act", "update": "update"}}


def pixel_training_cost(algorithm: str, decisions: int, seed: int = 0) -> dict:
    """Where a chapter 04 training run's time goes on TileRace-v1: the agent's own training loop
    (`training.train_agent`, chapter 04's settings, one torch thread) runs past its warm-up (the
    first episode that ends after ``learning_starts``; for PPO the first episode) for at least
    ``decisions`` more (to an episode's end, after one ``update`` at least), with clocks on the env's step and reset, the agent's acting (DQN's and SAC's
    ``explore``, PPO's ``step`` and ``value``), its ``update`` and the replay's ``sample_batches``.
    Reports the decisions per second of that stretch, the ms per decision of each part (``update``
    spread over the decisions), the ms of one ``update`` call, and the loop's own share: wall time
    over env + act + update, less 1 (replay sampling counts as the loop's)."""
    import torch

    config = agent_config(algorithm, {**CHAPTER04_CONFIG[algorithm],
                                      **({"buffer_size": decisions + 5000} if algorithm != "ppo" else {})})
    clock = CallClock()

    def make_env():
        env = gym.make(PIXEL_ENV_ID, track="generated", **CHAPTER04_ENVS[algorithm])
        clock.wrap(env, "step", "env")
        clock.wrap(env, "reset", "env")
        return env

    warm_up = getattr(config, "learning_starts", 0)

    def callback(agent, row):
        if clock.started is None and row["env_step"] > warm_up:
            for method, part in AGENT_PARTS[algorithm].items():
                clock.wrap(agent, method, part)
            clock.start()
            callback.from_step = row["env_step"]
        return (clock.started is not None and row["env_step"] - callback.from_step >= decisions
                and clock.calls.get("update", 0) > 0)

    load = load_average()
    _, history = train_agent(algorithm, make_env, config, total_steps=warm_up + 100 * decisions + 10_000, seed=seed,
                             progress=False, threads=1, demonstrations=None, log_csv=None, callback=callback)
    wall = time.perf_counter() - clock.started
    measured = history[-1]["env_step"] - callback.from_step
    per_decision = {part: 1e3 * clock.seconds.get(part, 0.0) / measured for part in ("env", "act", "update", "replay")}
    network_and_env = per_decision["env"] + per_decision["act"] + per_decision["update"]
    return {"env_id": PIXEL_ENV_ID, "decisions_per_s": round(measured / wall, 1),
            "ms_per_decision": {**{k: round(v, 3) for k, v in per_decision.items()},
                                "loop": round(1e3 * wall / measured - network_and_env - per_decision["replay"], 3)},
            "ms_per_update_call": round(1e3 * clock.seconds["update"] / clock.calls["update"], 2),
            "loop_overhead": round(1e3 * wall / measured / network_and_env - 1, 3),
            "decisions": measured, "warm_up_decisions": callback.from_step, "config": CHAPTER04_CONFIG[algorithm],
            "torch_threads": 1, "load_average_1min": [load, load_average()]}


CONTROLLER_CASES = {"controller_ftg": ("ftg", "center"), "controller_pure_pursuit": ("pure_pursuit", "race"),
                    "controller_mpc": ("mpc", "race")}


def controller_cost(controller: str, line: str, steps: int) -> dict:
    """Time per controller call while it drives the F1Tenth-v0 setup on the default track (the env step excluded)."""
    env = make_drive_env("default")
    policy, _ = controller_policy(controller, env, line)
    obs, info = env.reset(seed=0)
    policy(obs, info)  # warm-up (JIT)
    calls, solves = [], []
    for _ in range(steps):
        start = time.perf_counter()
        action = policy(obs, info)
        calls.append(time.perf_counter() - start)
        solves.append(getattr(policy.controller, "last_solve_seconds", np.nan))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            obs, info = env.reset()
    result = {"us_per_call_median": round(1e6 * float(np.median(calls)), 2),
              "us_per_call_mean": round(1e6 * float(np.mean(calls)), 2), "calls": steps}
    if controller == "mpc":
        result["solve_ms_median"] = round(1e3 * float(np.nanmedian(solves)), 3)
    return result


def run(steps: int = 20000, cases: list[str] | None = None) -> dict:
    known = [*CASES, "physics_only", *CONTROLLER_CASES, "generated_reset", *VECTOR_CASES, *PPO_CASES, *DREAMER_CASES,
             *PIXEL_CASES, CNN_CASE]
    names = cases or known
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; known: {', '.join(known)}")
    results = {}
    for name in names:
        if name == "physics_only":
            results[name] = physics_steps_per_second(steps)
        elif name in CONTROLLER_CASES:
            results[name] = controller_cost(*CONTROLLER_CASES[name], steps=min(steps, 3000))
        elif name in VECTOR_CASES:
            results[name] = vector_env_steps_per_second(*VECTOR_CASES[name], steps=steps)
        elif name in PPO_CASES:
            results[name] = ppo_steps_per_second(*PPO_CASES[name], steps=min(steps, 2048))
        elif name in DREAMER_CASES:
            results[name] = dreamer_update_cost(*DREAMER_CASES[name], updates=max(3, min(steps // 1000, 20)))
        elif name in PIXEL_CASES:
            results[name] = pixel_training_cost(PIXEL_CASES[name], decisions=min(steps, 5000))
        elif name == CNN_CASE:
            results[name] = {run: cnn_cost(variant, threads, updates=max(3, min(steps // 500, 40)))
                             for run, (variant, threads) in CNN_RUNS.items()}
        elif name == "generated_reset":
            results[name] = generated_track_resets(resets=max(1, min(steps // 500, 40)))
        else:
            env_id, kwargs = CASES[name]
            results[name] = {"env_id": env_id, **env_steps_per_second(env_id, kwargs, steps)}
    return results
