"""Our SAC, TD3, PPO or DQN against Stable-Baselines3's: same env, budget, networks, batch and one torch thread.

    python -m racelab.experiments.compare_sb3 --env Pendulum-v1 --steps 10000 --seeds 0 1 --json
    python -m racelab.experiments.compare_sb3 --env racelab/SparseRace-v0 --env-kwargs '{"reward": "progress"}' ...
    python -m racelab.experiments.compare_sb3 --algorithm td3 --env racelab/F1Tenth-v0 --hidden 64 64 --batch 64 ...
    python -m racelab.experiments.compare_sb3 --algorithm ppo --env racelab/DeepRacer-v0 \
        --env-kwargs '{"discrete_actions": true}' --steps 20000 --seeds 0 --config '{"num_envs": 1}'
    python -m racelab.experiments.compare_sb3 --algorithm dqn --env racelab/TileRace-v0 \
        --env-kwargs '{"discrete_actions": true, "frame_skip": 3}' --steps 3000 --seeds 0

``--env-kwargs`` (JSON) goes to ``gymnasium.make``; racelab's ids are registered on import.

For each seed, one implementation after the other: train for ``--steps`` env steps, then report the
mean undiscounted return of ``--eval-episodes`` deterministic episodes (`common.evaluate`, starting
from reset seeds 10_000 + i) and the training speed in env steps per second (wall clock of the
whole training run, warm-up included; also per CPU second of the process, which a busy machine
distorts less). ``--out FILE`` rewrites the JSON document after every run, so a long comparison
keeps what it finished. ``--hidden``, ``--batch-size``, ``--lr`` and ``--learning-starts`` default
to the algorithm's config (SAC and TD3: 256 256, 256, 3e-4, 1000; DQN: paper 003's). The
hyper-parameters are mapped one to one (`sb3_model`):

- all: ``learning_rate`` = ``--lr`` (our actor, critic and, for SAC, temperature rates),
  ``train_freq`` / ``gradient_steps`` = our ``update_every`` / ``gradient_steps``; batch, buffer,
  warm-up, γ alike.
- SAC and TD3: ``net_arch`` = ``hidden`` (actor and critics), ``tau`` = 1 − polyak.
- SAC: ``ent_coef="auto_<alpha>"`` starts SB3's learned temperature where ours starts.
- TD3: ``policy_delay``, ``target_policy_noise`` = σ̃, ``target_noise_clip`` = c, and the
  exploration noise ``NormalActionNoise(0, σ)`` with our σ unchanged: SB3 adds it to the actor's
  tanh output in [-1, 1] (``scale_action`` of the prediction, plus noise, clipped, then
  ``unscale_action``), where ours adds it too, so no rescaling by the action range.
- PPO: ``n_steps`` = ``rollout_steps / num_envs`` per env (SB3's is per env, ours all envs together),
  ``batch_size`` = ``minibatch_size``, ``n_epochs`` = ``epochs``, ``gae_lambda``, ``clip_range``,
  ``ent_coef``, ``vf_coef``, ``max_grad_norm``, ``normalize_advantage``, ``target_kl``, our ``reward_scale`` as Gymnasium's
  ``TransformReward`` around SB3's training envs, Adam's ε = 1e-8 (ours, torch's
  default; SB3's default is 1e-5), ``num_envs`` envs in a DummyVecEnv (our ``vector="sync"``) or
  SubprocVecEnv ("async"). The network is the same: on a Dict observation SB3's MultiInputPolicy
  gets our `MultimodalEncoder` as its features extractor and linear heads (``net_arch=[]``), as ours;
  on a flat one, ``net_arch`` pi = vf = ``hidden`` with tanh. The JSON's ``differences`` lists what
  is not the same (`PPO_DIFFERENCES`).

- DQN: images go through a features extractor made of our `frames.PaperCNN`'s layers (paper 003's
  conv, pool and FC layers with their dropout; SB3 scales the pixels to [0, 1] as ours does) and a
  linear layer to the Q-values, so both networks have the same parameters; a vector observation
  gets SB3's MLP of ``hidden`` (no dropout). SB3's learning rate and ε read its own counters
  through our `dqn.decayed_lr` and `dqn.epsilon_at` (`dqn_schedules`; ε per episode lags ours by one
  episode, SB3 counting an episode after the step that sets ε). Hard target copies
  (``tau`` = 1) every ``target_update_every`` gradient steps: SB3 counts its interval in env steps,
  so it gets ``target_update_every * update_every / gradient_steps`` (shifted by the warm-up); the
  Huber loss in both; no gradient clipping (SB3's default clips at norm 10). Ours stores each frame once, SB3's
  replay (o, o') pairs: 6x the memory.

For PPO ``--hidden``, ``--batch-size`` and ``--lr`` set ``hidden``, ``minibatch_size`` and ``lr``;
``--config JSON`` sets any other field of the algorithm's config.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from typing import Callable

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import DQN as SB3DQN
from stable_baselines3 import PPO as SB3PPO
from stable_baselines3 import SAC as SB3SAC
from stable_baselines3 import TD3 as SB3TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
from torch import nn

import racelab  # noqa: F401  (registers the racelab/... ids)
from racelab.agents import dqn, frames, ppo, sac, td3
from racelab.agents.common import evaluate
from racelab.atomic import write_text
from racelab.experiments.provenance import git_commit, provenance

EVAL_SEED = 10_000


class Clock:
    """Wall-clock and CPU time since creation; CPU time is the fairer figure on a shared machine."""

    def __init__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def rates(self, steps: int) -> dict:
        return {"steps_per_s": steps / (time.perf_counter() - self.wall),
                "steps_per_cpu_s": steps / (time.process_time() - self.cpu)}


def off_policy_extras(config) -> dict:
    """SB3's replay, warm-up and update-schedule arguments from an off-policy config (SAC, TD3, DQN)."""
    return {"buffer_size": config.buffer_size, "learning_starts": config.learning_starts,
            "batch_size": config.batch_size, "train_freq": config.update_every, "gradient_steps": config.gradient_steps}


def actor_critic(config) -> dict:
    """SAC's and TD3's: the off-policy arguments, their MLPs of ``hidden`` and their Polyak rate."""
    return {**off_policy_extras(config), "tau": 1 - config.polyak, "policy_kwargs": {"net_arch": list(config.hidden)}}


def sac_extras(config: sac.SACConfig, env: gym.Env) -> dict:
    """SB3's temperature: learned from our initial α (``auto_<alpha>``) or fixed at it; on images, paper
    003's encoder shared by actor and critics (`paper_features`; SB3 trains it with the actor's loss,
    ours with the critics': `SAC_IMAGE_DIFFERENCES`)."""
    extras = {**actor_critic(config), "ent_coef": f"auto_{config.alpha}" if config.autotune else config.alpha}
    if frames.is_image(env.observation_space):
        extras["policy"] = "CnnPolicy"
        extras["policy_kwargs"].update(paper_features(config.frame_hidden, 0.0), share_features_extractor=True)
    return extras


SAC_IMAGE_DIFFERENCES = [
    "the shared image encoder: SB3's learns from the actor's loss (its critics read it without gradient), "
    "ours from the critics' (the actor reads it without gradient, as in SAC-AE and DrQ): the same networks "
    "and cost per update, other gradients",
]


def td3_extras(config: td3.TD3Config, env: gym.Env) -> dict:
    """SB3's delay and target smoothing, and its exploration noise N(0, σ²) on the [-1, 1] action (as ours)."""
    n = env.action_space.shape[0]
    noise = NormalActionNoise(np.zeros(n), np.full(n, config.exploration_noise)) if config.exploration_noise else None
    return {**actor_critic(config), "policy_delay": config.policy_delay, "target_policy_noise": config.policy_noise,
            "target_noise_clip": config.noise_clip, "action_noise": noise}


class MultimodalExtractor(BaseFeaturesExtractor):
    """Our `racelab.agents.ppo.MultimodalEncoder` as an SB3 features extractor (the same layers and sizes)."""

    def __init__(self, observation_space: gym.spaces.Dict, **kwargs):
        encoder = ppo.MultimodalEncoder(observation_space, **kwargs)
        super().__init__(observation_space, encoder.features_dim)
        self.encoder = encoder

    def forward(self, obs):
        return self.encoder(obs)


PPO_DIFFERENCES = [
    "episode ends: SB3's VecEnv resets an ended env itself and adds gamma * V(final obs) to the reward of a "
    "truncated step; ours resets it by mask and bootstraps in GAE: the same targets",
    "episode starts: SB3 seeds each env once (seed + i) and lets it draw its next episodes; ours reseeds every "
    "episode from the training loop's generator (what makes a resume replayable): other episodes, same distribution",
    "SB3 preprocesses the Dict observation to float before the network; ours feeds the uint8 camera and scales "
    "it inside (both divide by 255 in the encoder: normalize_images=False on SB3's side)",
    "Adam: ours uses torch's fused CPU kernel, SB3 the default one (same update rule, eps 1e-8 on both)",
]


def ppo_extras(config: ppo.PPOConfig, env: gym.Env) -> dict:
    """SB3's PPO arguments from ours (see the module docstring), the same network on either observation."""
    policy = {}
    if isinstance(env.observation_space, gym.spaces.Dict):
        network = {"features_extractor_class": MultimodalExtractor, "net_arch": [], "normalize_images": False,
                   "features_extractor_kwargs": {"cnn_channels": config.cnn_channels,
                                                 "vector_hidden": config.vector_hidden,
                                                 "fusion_dim": config.fusion_dim}}
    elif frames.is_image(env.observation_space):  # frames: paper 003's CNN shared by linear heads, as ours
        policy, network = {"policy": "CnnPolicy"}, {**paper_features(config.frame_hidden, 0.0), "net_arch": []}
    else:
        network = {"net_arch": {"pi": list(config.hidden), "vf": list(config.hidden)}, "activation_fn": nn.Tanh}
    if isinstance(env.action_space, gym.spaces.Box):
        network["log_std_init"] = config.log_std_init
    return {**policy, "n_steps": config.rollout_steps // config.num_envs, "batch_size": config.minibatch_size,
            "n_epochs": config.epochs, "gae_lambda": config.gae_lambda, "clip_range": config.clip_coef,
            "ent_coef": config.ent_coef, "vf_coef": config.vf_coef, "max_grad_norm": config.max_grad_norm,
            "normalize_advantage": config.normalize_advantage, "target_kl": config.target_kl,
            "policy_kwargs": {**network, "optimizer_kwargs": {"eps": 1e-8}}}


def on_one_env(train: Callable) -> Callable:
    """An off-policy ``train(env, ...)`` called with an env factory, as PPO's ``train(make_env, ...)`` is."""
    return lambda make_env, *args, **kwargs: train(make_env(), *args, **kwargs)


class PaperFeatures(BaseFeaturesExtractor):
    """Paper 003's network but its last layer, for SB3: our `frames.PaperCNN`'s conv and FC layers (with
    their dropout) on the frames SB3 has already scaled to [0, 1]."""

    def __init__(self, observation_space: gym.Space, hidden, dropout: float):
        super().__init__(observation_space, features_dim=hidden[-1])
        net = frames.PaperCNN(observation_space.shape, 1, hidden, dropout)
        self.layers = torch.nn.Sequential(net.features, net.head[:-1])

    def forward(self, obs):
        return self.layers(obs)


def paper_features(hidden, dropout: float) -> dict:
    """SB3 policy arguments for paper 003's conv and FC layers (`PaperFeatures`) as the features extractor."""
    return {"features_extractor_class": PaperFeatures,
            "features_extractor_kwargs": {"hidden": tuple(hidden), "dropout": dropout}}


def dqn_extras(config: dqn.DQNConfig, env: gym.Env) -> dict:
    """Paper 003's network (images) or an MLP of ``hidden`` (vectors), hard target copies, no clipping."""
    if frames.is_image(env.observation_space):
        policy = {"policy": "CnnPolicy", "policy_kwargs": {**paper_features(config.hidden, config.dropout), "net_arch": []}}
    else:
        policy = {"policy": "MlpPolicy", "policy_kwargs": {"net_arch": list(config.hidden)}}
    # SB3 counts its target interval in env steps, ours in gradient steps: the same copies per update.
    interval = max(round(config.target_update_every * config.update_every / config.gradient_steps), 1)
    return {**off_policy_extras(config), **policy, "tau": 1.0, "target_update_interval": interval,
            "max_grad_norm": math.inf}


def dqn_schedules(model, config: dqn.DQNConfig) -> None:
    """SB3's learning rate and ε as ours, read from its gradient-step and episode counters."""
    c = config
    model.lr_schedule = lambda _: dqn.decayed_lr(c.lr, c.lr_decay, c.lr_decay_steps, model._n_updates)
    count = (lambda: model._episode_num) if c.epsilon_decay_per == "episode" else (lambda: model._n_updates)
    model.exploration_schedule = lambda _: dqn.epsilon_at(count(), c.epsilon_start, c.epsilon_end, c.epsilon_decay)


@dataclass(frozen=True)
class Algorithm:
    """One algorithm on both sides: our config and ``train`` (called with an env factory), SB3's class,
    and SB3's arguments besides the learning rate and γ (``extras(config, env)``); ``lr_fields``: our
    config's learning rates."""

    config: type
    train: Callable
    sb3: type
    extras: Callable[[object, gym.Env], dict]
    lr_fields: tuple[str, ...]
    schedules: Callable[[object, object], None] | None = None  # (model, config): settings reading the built model


ALGORITHMS = {"sac": Algorithm(sac.SACConfig, on_one_env(sac.train), SB3SAC, sac_extras,
                              ("lr_actor", "lr_critic", "lr_alpha")),
              "td3": Algorithm(td3.TD3Config, on_one_env(td3.train), SB3TD3, td3_extras, ("lr_actor", "lr_critic")),
              "ppo": Algorithm(ppo.PPOConfig, ppo.train, SB3PPO, ppo_extras, ("lr",)),
              "dqn": Algorithm(dqn.DQNConfig, on_one_env(dqn.train), SB3DQN, dqn_extras, ("lr",), dqn_schedules)}


def sb3_model(algorithm: Algorithm, config, env, seed: int):
    """SB3's model with our ``config``'s hyper-parameters (see the module docstring) on ``env`` (an env,
    or for PPO a VecEnv)."""
    rates = {getattr(config, f) for f in algorithm.lr_fields}
    if len(rates) != 1:
        raise ValueError(f"SB3 has one learning rate; give {', '.join(algorithm.lr_fields)} the same value, not "
                         f"{[getattr(config, f) for f in algorithm.lr_fields]}")
    extras = algorithm.extras(config, env)
    policy = extras.pop("policy", "MultiInputPolicy" if isinstance(env.observation_space, gym.spaces.Dict) else "MlpPolicy")
    model = algorithm.sb3(policy, env, learning_rate=rates.pop(), gamma=config.gamma, seed=seed, device="cpu",
                          verbose=0, **extras)
    if algorithm.schedules is not None:
        algorithm.schedules(model, config)
    return model


def sb3_env(algorithm: Algorithm, config, make_env):
    """SB3's training env: ours for SAC and TD3; for PPO ``num_envs`` of them in the VecEnv of our ``vector``,
    each rewarding ``reward_scale`` times the env's reward (Gymnasium's `TransformReward`) where ours scales."""
    if algorithm.sb3 is not SB3PPO:
        return make_env()
    scale = config.reward_scale

    def make_scaled():
        env = make_env()
        return env if scale == 1.0 else gym.wrappers.TransformReward(env, lambda r: scale * r)
    return make_vec_env(make_scaled, n_envs=config.num_envs,
                        vec_env_cls=DummyVecEnv if config.vector == "sync" else SubprocVecEnv)


def warm_up(make_env) -> None:
    """Pay the one-off costs outside the clocks, so the implementation that runs first is not charged
    for them: torch's lazy imports of an optimiser's first step and the env's first construction."""
    weight = torch.zeros(1, requires_grad=True)
    optimizer = torch.optim.Adam([weight])
    weight.sum().backward()
    optimizer.step()
    make_env().close()


def run_ours(algorithm: Algorithm, make_env, steps: int, seed: int, config, episodes: int):
    clock = Clock()
    agent, _ = algorithm.train(make_env, config, steps, seed=seed, progress=False, threads=1)
    rates = clock.rates(steps)
    return rates, evaluate(lambda o: agent.act(o, deterministic=True), make_env(), episodes, EVAL_SEED)


def run_sb3(algorithm: Algorithm, make_env, steps: int, seed: int, config, episodes: int):
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    model = sb3_model(algorithm, config, sb3_env(algorithm, config, make_env), seed)
    clock = Clock()
    model.learn(steps)
    rates = clock.rates(steps)
    torch.set_num_threads(previous_threads)
    policy = lambda o: model.predict(o, deterministic=True)[0]  # noqa: E731
    return rates, evaluate(policy, make_env(), episodes, EVAL_SEED)


def summary(runs: list[dict]) -> dict:
    """Each implementation's means over seeds, and our speed over SB3's (when both have runs)."""
    out, speeds = {}, ("steps_per_s", "steps_per_cpu_s")
    for name in ("racelab", "sb3"):
        mine = [r for r in runs if r["impl"] == name]
        if mine:
            out[name] = {k: float(np.mean([r[k] for r in mine])) for k in ("mean_return", *speeds)}
    if len(out) == 2:
        out["speed_ratio"] = {k: out["racelab"][k] / out["sb3"][k] for k in speeds}
    return out


def differences(algorithm: str, make_env) -> dict:
    """What is not the same on both sides, when something is."""
    if algorithm == "ppo":
        return {"differences": PPO_DIFFERENCES}
    if algorithm == "sac":
        env = make_env()
        image = frames.is_image(env.observation_space)
        env.close()
        return {"differences": SAC_IMAGE_DIFFERENCES} if image else {}
    return {}


def config_fields(args) -> dict:
    """The config fields the shared options give: SAC's and TD3's with this script's defaults; for PPO and
    DQN only those given (``--batch-size`` is PPO's ``minibatch_size``)."""
    lr_fields = ALGORITHMS[args.algorithm].lr_fields
    if args.algorithm in ("sac", "td3"):
        lr = 3e-4 if args.lr is None else args.lr
        return {"hidden": tuple(args.hidden or (256, 256)), "batch_size": args.batch_size or 256,
                "learning_starts": 1000 if args.learning_starts is None else args.learning_starts,
                **{f: lr for f in lr_fields}}
    if args.algorithm == "ppo" and args.learning_starts is not None:
        raise SystemExit("error: ppo has no warm-up: drop --learning-starts")
    given = {"hidden": tuple(args.hidden) if args.hidden else None, "learning_starts": args.learning_starts,
             ("minibatch_size" if args.algorithm == "ppo" else "batch_size"): args.batch_size,
             **{f: args.lr for f in lr_fields}}
    return {k: v for k, v in given.items() if v is not None}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", choices=sorted(ALGORITHMS), default="sac")
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON keyword arguments of gymnasium.make")
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--hidden", type=int, nargs="+", default=None, help="default: 256 256 (ppo, dqn: their config's)")
    parser.add_argument("--batch-size", type=int, default=None, help="default: 256 (ppo: PPOConfig's minibatch_size; dqn: DQNConfig's)")
    parser.add_argument("--lr", type=float, default=None, help="default: 3e-4 (ppo, dqn: their config's)")
    parser.add_argument("--learning-starts", type=int, default=None, help="default: 1000 (dqn: DQNConfig's; not for ppo)")
    parser.add_argument("--config", type=json.loads, default={}, help="JSON: other fields of the algorithm's config")
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of a table")
    parser.add_argument("--out", help="JSON file rewritten with everything finished after every run")
    args = parser.parse_args(argv)
    algorithm = ALGORITHMS[args.algorithm]
    config = algorithm.config(**config_fields(args), **args.config)
    def make_env():
        return gym.make(args.env, **args.env_kwargs)

    call = " ".join(["python -m racelab.experiments.compare_sb3", *(sys.argv[1:] if argv is None else argv)])
    results = {"provenance": None, "algorithm": args.algorithm, "env": args.env, "env_kwargs": args.env_kwargs,
               "steps": args.steps, "eval_episodes": args.eval_episodes, "config": asdict(config),
               "versions": {"torch": torch.__version__, "stable_baselines3": stable_baselines3.__version__},
               "runs": [], **differences(args.algorithm, make_env)}
    git_commit()  # the code this process runs, before an hour of training gives anyone time to check out another
    load_before = os.getloadavg()
    warm_up(make_env)
    start = time.perf_counter()
    for seed in args.seeds:
        for name, run in (("racelab", run_ours), ("sb3", run_sb3)):
            rates, returns = run(algorithm, make_env, args.steps, seed, config, args.eval_episodes)
            results["runs"].append({"impl": name, "seed": seed, "mean_return": float(np.mean(returns)),
                                    "std_return": float(np.std(returns)), **rates})
            results["summary"] = summary(results["runs"])
            results["provenance"] = provenance(time.perf_counter() - start, call=call, load_average={
                "before": list(load_before), "after": list(os.getloadavg())})
            if args.out:
                write_text(args.out, json.dumps(results, indent=2) + "\n")
            if not args.json:
                print(f"{name:8s} seed {seed}: return {np.mean(returns):9.1f} ± {np.std(returns):6.1f}   "
                      f"{rates['steps_per_s']:6.1f} env steps/s ({rates['steps_per_cpu_s']:6.1f} per CPU s)",
                      flush=True)
    if args.json:
        print(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
