"""The package's folders are its layers; a module may import only from its own layer and the ones below.

    base (racelab/__init__, paths, rollout, atomic, events)
    sim  <-  envs  <-  control          agents (Gymnasium, numpy, torch only)
                 experiments (all of the above)  <-  course  <-  cli

The simulator stays free of Gymnasium and torch, and nothing below the agents knows they exist.
"""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

import racelab

PACKAGE = Path(racelab.__file__).resolve().parent
BASE = {"racelab", "racelab.paths", "racelab.rollout", "racelab.atomic", "racelab.events"}
ALLOWED = {  # layer -> the racelab layers its modules may import
    "base": {"base"},
    "sim": {"base", "sim"},
    "envs": {"base", "sim", "envs"},
    "control": {"base", "sim", "control"},
    "agents": {"base", "agents"},
    "experiments": {"base", "sim", "envs", "control", "agents", "experiments"},
    "course": {"base", "sim", "envs", "control", "agents", "experiments", "course"},
    "cli": {"base", "sim", "envs", "control", "agents", "experiments", "course", "cli"},
}
FORBIDDEN_THIRD_PARTY = {"sim": {"gymnasium", "torch", "stable_baselines3"},
                         "envs": {"torch", "stable_baselines3"},
                         "control": {"torch", "gymnasium", "stable_baselines3"},
                         "agents": {"stable_baselines3"}}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> str:
    if module in BASE:
        return "base"
    if module in ("racelab.cli", "racelab.__main__"):
        return "cli"
    return module.split(".")[1]


def imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module)
            if node.module == "racelab":  # `from racelab import x` imports racelab.x
                found.update(f"racelab.{alias.name}" for alias in node.names)
    return found


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_known_layer():
    for path in MODULES:
        assert layer_of(module_name(path)) in ALLOWED, f"{path}: not in a layer folder ({', '.join(ALLOWED)})"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down(path):
    layer = layer_of(module_name(path))
    for name in imports(path):
        top = name.split(".")[0]
        if top == "racelab":
            target = layer_of(name if name in BASE or name.count(".") == 0 else ".".join(name.split(".")[:2]))
            assert target in ALLOWED[layer], f"{path.relative_to(PACKAGE)} ({layer}) imports {name} ({target})"
        assert top not in FORBIDDEN_THIRD_PARTY.get(layer, ()), f"{path.relative_to(PACKAGE)} ({layer}) imports {name}"


def test_making_an_env_loads_neither_torch_nor_the_agents():
    code = ("import sys, gymnasium as gym, racelab\n"
            "for i in racelab.ENV_IDS: gym.make(i).reset(seed=0)\n"
            "bad = [m for m in sys.modules if m.split('.')[0] == 'torch' or m.startswith(('racelab.agents', "
            "'racelab.experiments', 'racelab.course', 'racelab.control'))]\n"
            "print(bad); sys.exit(bool(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
