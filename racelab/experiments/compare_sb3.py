"""Our SAC against Stable-Baselines3's SAC: same env, budget, networks, batch and one torch thread.

    python -m racelab.experiments.compare_sb3 --env Pendulum-v1 --steps 10000 --seeds 0 1 --json
    python -m racelab.experiments.compare_sb3 --env racelab/SparseRace-v0 --env-kwargs '{"reward": "progress"}' ...

``--env-kwargs`` (JSON) goes to ``gymnasium.make``; racelab's ids are registered on import.

For each implementation and seed: train for ``--steps`` env steps, then report the mean
undiscounted return of ``--eval-episodes`` deterministic episodes (`common.evaluate`, starting
from reset seeds 10_000 + i) and the training speed in env steps per second (wall clock of the
whole training run, warm-up included; also per CPU second of the process, which a busy machine
distorts less). The hyper-parameters are mapped one to one: SB3's ``tau``
is 1 − polyak, ``ent_coef="auto_<alpha>"`` starts its learned temperature where ours starts, and
``train_freq`` / ``gradient_steps`` are our ``update_every`` / ``gradient_steps``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import SAC as SB3SAC

import racelab  # noqa: F401  (registers the racelab/... ids)
from racelab.agents.common import evaluate
from racelab.agents.sac import SACConfig, train
from racelab.experiments.provenance import provenance

EVAL_SEED = 10_000


class Clock:
    """Wall-clock and CPU time since creation; CPU time is the fairer figure on a shared machine."""

    def __init__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def rates(self, steps: int) -> dict:
        return {"steps_per_s": steps / (time.perf_counter() - self.wall),
                "steps_per_cpu_s": steps / (time.process_time() - self.cpu)}


def run_ours(make_env, steps: int, seed: int, config: SACConfig, episodes: int) -> tuple[dict, list[float]]:
    clock = Clock()
    agent, _ = train(make_env(), config, steps, seed=seed, progress=False, threads=1)
    rates = clock.rates(steps)
    return rates, evaluate(lambda o: agent.act(o, deterministic=True), make_env(), episodes, EVAL_SEED)


def run_sb3(make_env, steps: int, seed: int, config: SACConfig, episodes: int) -> tuple[dict, list[float]]:
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    model = SB3SAC("MlpPolicy", make_env(), learning_rate=config.lr_actor, buffer_size=config.buffer_size,
                   learning_starts=config.learning_starts, batch_size=config.batch_size, tau=1 - config.polyak,
                   gamma=config.gamma, train_freq=config.update_every, gradient_steps=config.gradient_steps,
                   ent_coef=f"auto_{config.alpha}" if config.autotune else config.alpha,
                   policy_kwargs={"net_arch": list(config.hidden)}, seed=seed, device="cpu", verbose=0)
    clock = Clock()
    model.learn(steps)
    rates = clock.rates(steps)
    torch.set_num_threads(previous_threads)
    policy = lambda o: model.predict(o, deterministic=True)[0]  # noqa: E731
    return rates, evaluate(policy, make_env(), episodes, EVAL_SEED)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON keyword arguments of gymnasium.make")
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of a table")
    args = parser.parse_args(argv)
    config = SACConfig(hidden=tuple(args.hidden), batch_size=args.batch_size, lr_actor=args.lr, lr_critic=args.lr,
                       lr_alpha=args.lr, learning_starts=args.learning_starts)
    def make_env():
        return gym.make(args.env, **args.env_kwargs)

    results = {"env": args.env, "env_kwargs": args.env_kwargs, "steps": args.steps, "eval_episodes": args.eval_episodes, "config": asdict(config),
               "versions": {"torch": torch.__version__, "stable_baselines3": stable_baselines3.__version__},
               "runs": []}
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])  # pay torch's one-off lazy imports outside the clocks
    start = time.perf_counter()
    for name, run in (("racelab", run_ours), ("sb3", run_sb3)):
        for seed in args.seeds:
            rates, returns = run(make_env, args.steps, seed, config, args.eval_episodes)
            results["runs"].append({"impl": name, "seed": seed, "mean_return": float(np.mean(returns)),
                                    "std_return": float(np.std(returns)), **rates})
            if not args.json:
                print(f"{name:8s} seed {seed}: return {np.mean(returns):9.1f} ± {np.std(returns):6.1f}   "
                      f"{rates['steps_per_s']:6.1f} env steps/s ({rates['steps_per_cpu_s']:6.1f} per CPU s)",
                      flush=True)
    for name in ("racelab", "sb3"):
        runs = [r for r in results["runs"] if r["impl"] == name]
        results.setdefault("summary", {})[name] = {k: float(np.mean([r[k] for r in runs]))
                                                   for k in ("mean_return", "steps_per_s", "steps_per_cpu_s")}
    call = " ".join(["python -m racelab.experiments.compare_sb3", *(sys.argv[1:] if argv is None else argv)])
    results = {"provenance": provenance(time.perf_counter() - start, call=call), **results}
    if args.json:
        print(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
