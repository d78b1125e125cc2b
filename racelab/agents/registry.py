"""The algorithms racelab trains, one `Algorithm` entry each, registered by name.

An entry says where the agent lives (its module, agent class, config dataclass and ``train``
function), what its training needs (demonstrations, a vector env, a controller's prefill, the dense
reward) and the SAC variant it is. `ALGORITHMS` maps every name to its entry: adding an agent is one
`register(Algorithm(...))` call here, and `racelab train`, its options, `racelab evaluate` and the
sweeps know it. An entry names its module rather than importing it, so that listing the algorithms
(the command line's choices, a report) loads no torch; the module is imported when the entry's
classes are asked for.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType

from racelab.named import Registry


@dataclass(frozen=True)
class Algorithm:
    name: str
    module: str  # the agent's module, e.g. "racelab.agents.sac"
    agent: str  # its agent class, with ``kind``, ``save`` and ``load``
    config: str  # its hyper-parameter dataclass
    variant: str | None = None  # SACConfig.variant, for the SAC family
    demonstrations: bool = False  # trains from demonstrations too (`train(..., demonstrations=...)`)
    on_policy: bool = False  # on-policy: trains on a vector env of ``make_env`` (`train(make_env, ...)`)
    prefill: bool = False  # a controller drives its first ``learning_starts`` steps (`train(..., prefill_policy=...)`)
    dense_reward: bool = False  # trains on paper 000's dense reward, measured from the track's racing line

    def load(self) -> ModuleType:
        return importlib.import_module(self.module)

    @property
    def config_class(self) -> type:
        return getattr(self.load(), self.config)

    @property
    def agent_class(self) -> type:
        return getattr(self.load(), self.agent)

    @property
    def train(self):
        return self.load().train

    def make_config(self, **values):
        """The config dataclass from ``values``, with the entry's SAC variant."""
        return self.config_class(**values, **({"variant": self.variant} if self.variant else {}))


ALGORITHMS: Registry = Registry("algorithm")
register = ALGORITHMS.register
algorithm = ALGORITHMS.lookup  # the entry of a name; a ValueError naming the known ones otherwise


def agent_classes() -> dict[str, type]:
    """{checkpoint kind: agent class} of every registered agent."""
    classes = {entry.agent_class for entry in ALGORITHMS.values()}
    return {cls.kind: cls for cls in sorted(classes, key=lambda cls: cls.kind)}


def config_classes() -> dict[type, list[str]]:
    """{config dataclass: the algorithms that use it}, in registration order."""
    found: dict[type, list[str]] = {}
    for entry in ALGORITHMS.values():
        found.setdefault(entry.config_class, []).append(entry.name)
    return found


# Paper 000's family: SAC, SACfD (demonstrations in the replay), SACBC (and a behaviour-cloning loss),
# SAC(λ) (and the discriminator's λ-weighted bonus), SAC-d (SAC on the dense reward).
register(Algorithm("sac", "racelab.agents.sac", "SAC", "SACConfig", variant="sac"))
register(Algorithm("sacfd", "racelab.agents.sac", "SAC", "SACConfig", variant="sacfd", demonstrations=True))
register(Algorithm("sacbc", "racelab.agents.sac", "SAC", "SACConfig", variant="sacbc", demonstrations=True))
register(Algorithm("sac_lambda", "racelab.agents.sac", "SAC", "SACConfig", variant="sac_lambda", demonstrations=True))
register(Algorithm("sac_d", "racelab.agents.sac", "SAC", "SACConfig", variant="sac", dense_reward=True))
register(Algorithm("td3", "racelab.agents.td3", "TD3", "TD3Config"))
register(Algorithm("ppo", "racelab.agents.ppo", "PPO", "PPOConfig", on_policy=True))
register(Algorithm("dqn", "racelab.agents.dqn", "DQN", "DQNConfig"))
register(Algorithm("dreamer", "racelab.agents.dreamer", "Dreamer", "DreamerConfig", prefill=True))
