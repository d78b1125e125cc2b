"""A table of named things, each registered once: the sensors (`racelab.envs.sensors.SENSORS`) and the
algorithms (`racelab.agents.registry.ALGORITHMS`)."""
from __future__ import annotations


class Registry(dict):
    """{name: item} of items with a ``name``; `register` refuses a name twice, `lookup` names the known
    ones when it is asked for an unknown one."""

    def __init__(self, kind: str):
        super().__init__()
        self.kind = kind

    def register(self, item):
        if item.name in self:
            raise ValueError(f"a {self.kind} named {item.name!r} is already registered")
        self[item.name] = item
        return item

    def lookup(self, name: str):
        if name not in self:
            raise ValueError(f"unknown {self.kind} {name!r}; valid: {', '.join(self)}")
        return self[name]
