"""What every agent shares, on- and off-policy alike (the role SB3's ``BaseAlgorithm`` plays for both
families): its checkpoints and its training state.

- `Agent.save` writes the config, the state dicts, the scalars beside them and the spaces
  (`racelab.agents.common.save_checkpoint`); ``evaluation_only`` leaves out the optimisers and the
  target networks, which acting reads neither of.
- `Agent.load` rebuilds an agent from a file that is data, not code: config, spaces and sizes are
  checked (types and bounds) before a network is built, the state dicts must be the ones the agent
  has, and the weights finite; every error names the file and what is wrong with it.
- `Agent.training_state` / `load_training_state`: everything acting and updating depend on, what a
  resume checkpoint holds beside the loop's own state (the RNG's, the env's, the logs').

A subclass sets ``kind`` (the checkpoint's kind), ``CONFIG`` (its hyper-parameter dataclass),
``MODULES`` (the state dicts a training checkpoint holds: networks and optimisers), ``NETWORKS``
(whose weights must be finite), ``TARGETS`` (each target network and the network it trails: an
evaluation-only file leaves them out, and loading one starts each from its online network) and
``SCALARS`` (the numbers beside the state dicts: `scalars` returns them, `load_scalars` checks and
restores them), and sets ``config``, the spaces, ``n_updates`` and ``metadata`` in its constructor.
"""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import gymnasium as gym
import torch

from racelab.agents.common import (build_checked, check_network_size, check_weights, config_from_checkpoint,
                                   load_checkpoint, save_checkpoint, space_from_checkpoint, space_spec)

# The errors a state dict that does not fit its module raises in `load_state_dict`.
UNFIT = (AttributeError, RuntimeError, ValueError, KeyError, TypeError, IndexError)


class Agent:
    kind: str
    CONFIG: type
    MODULES: tuple[str, ...]
    NETWORKS: tuple[str, ...]
    TARGETS: dict[str, str] = {}
    SCALARS: tuple[str, ...] = ("n_updates",)

    config: object
    observation_space: gym.Space
    action_space: gym.Space
    n_updates: int
    metadata: dict

    def _modules(self) -> tuple[str, ...]:
        """The state dicts this agent has (an agent may leave one out, e.g. DQN without a target network)."""
        return self.MODULES

    def scalars(self) -> dict:
        return {"n_updates": self.n_updates}

    def load_scalars(self, state: dict, path) -> None:
        n = state["n_updates"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"checkpoint {path}: n_updates must be a count, got {n!r}")
        self.n_updates = n

    def save(self, path, metadata: dict | None = None, evaluation_only: bool = False, half: bool = False) -> Path:
        """Save config, state dicts, `scalars` and spaces (not a replay buffer). ``evaluation_only`` (and
        ``half``, float16 weights) leaves out the optimisers and the `TARGETS` (`save_checkpoint`)."""
        spaces = {"observation": space_spec(self.observation_space), "action": space_spec(self.action_space)}
        left_out = self.TARGETS if evaluation_only or half else {}
        return save_checkpoint(path, self.kind, asdict(self.config),
                               {n: getattr(self, n).state_dict() for n in self._modules() if n not in left_out},
                               metadata, evaluation_only=evaluation_only, half=half, spaces=spaces, **self.scalars())

    @classmethod
    def load(cls, path, data: dict | None = None):
        """Rebuild an agent saved by `save` (``data``: the file as `load_checkpoint` read it, if it was)."""
        ckpt = load_checkpoint(path, cls.kind, keys=("spaces", *cls.SCALARS), data=data)
        config = config_from_checkpoint(path, ckpt["config"], cls.CONFIG)
        if not isinstance(ckpt["spaces"], dict):
            raise ValueError(f"checkpoint {path}: 'spaces' is not a dict of the observation and action spaces")
        spaces = {k: space_from_checkpoint(path, k, ckpt["spaces"].get(k)) for k in ("observation", "action")}
        check_network_size(path, spaces["observation"], config)
        try:
            agent = build_checked(path, lambda: cls(spaces["observation"], spaces["action"], config),
                                  ckpt["state_dicts"])
        except ValueError as err:  # a replay or a network too large for this machine: the file is the stranger
            if str(err).startswith(f"checkpoint {path}"):
                raise
            raise ValueError(f"checkpoint {path}: {err}") from None
        unknown = set(ckpt["state_dicts"]) - set(agent._modules())
        if unknown:
            raise ValueError(f"checkpoint {path} holds state dicts {sorted(unknown)} that this {cls.kind} agent "
                             f"does not have (it has {list(agent._modules())})")
        optional = {name for name in agent._modules() if name in agent.TARGETS
                    or isinstance(getattr(agent, name), torch.optim.Optimizer)} if ckpt.get("evaluation_only") else set()
        missing = [name for name in agent._modules() if name not in ckpt["state_dicts"] and name not in optional]
        if missing:
            raise ValueError(f"checkpoint {path} is missing the key {', '.join(repr('state_dicts.' + m) for m in missing)}"
                             " that its config and spaces call for")
        agent.load_training_state(agent.checkpoint_state(ckpt), path)
        for target, online in agent.TARGETS.items():  # left out of an evaluation-only file: start from the online net
            if target in agent._modules() and target not in ckpt["state_dicts"]:
                getattr(agent, target).load_state_dict(getattr(agent, online).state_dict())
        agent.metadata = ckpt["metadata"]
        return agent

    def checkpoint_state(self, ckpt: dict) -> dict:
        """The training state a checkpoint file restores (an off-policy agent's has no replay buffer)."""
        return ckpt

    def training_state(self) -> dict:
        """Everything `act` and `update` depend on (what resuming needs, with the loop's own state)."""
        return {"state_dicts": {n: getattr(self, n).state_dict() for n in self._modules()}, **self.scalars()}

    def load_training_state(self, state: dict, path) -> None:
        """Restore `training_state`; ``path`` names the file in errors. Refuses non-finite weights."""
        for name, values in state["state_dicts"].items():
            try:
                getattr(self, name).load_state_dict(values)
            except UNFIT as err:
                raise ValueError(f"checkpoint {path}: state dict {name!r} does not fit the agent: {err}") from err
        for name in self.NETWORKS:
            if getattr(self, name) is not None:
                check_weights(path, name, state["state_dicts"].get(name, {}), getattr(self, name).state_dict())
        self.load_scalars(state, path)
