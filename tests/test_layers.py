"""The package's folders are its layers; a module may import only from its own layer and the ones below.

    base (racelab/__init__, paths, rollout, atomic, events, named)
    sim  <-  envs  <-  control          agents (Gymnasium, numpy, torch only)
                 experiments (all of the above)  <-  course  <-  cli

The simulator stays free of Gymnasium and torch, and nothing below the agents knows they exist.
Inside experiments, bottom to top (function-level imports included, and no cycle at all):

    records (what a run directory holds)  <-  runner (processes, kills, resume)  <-  training
        <-  curriculum  <-  resume, reporting  <-  chapters (each chapter's grid, report, figures)
"""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

import racelab

PACKAGE = Path(racelab.__file__).resolve().parent
BASE = {"racelab", "racelab.paths", "racelab.rollout", "racelab.atomic", "racelab.events", "racelab.named"}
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


EXPERIMENTS = PACKAGE / "experiments"
# The ranked modules of experiments/, bottom to top; a module imports only from its rank and those below.
EXPERIMENT_RANKS = {"racelab.experiments.records": 0, "racelab.experiments.runner": 1,
                    "racelab.experiments.training": 2, "racelab.experiments.curriculum": 3,
                    "racelab.experiments.resume": 4, "racelab.experiments.reporting": 4,
                    "racelab.experiments.chapters": 5}
# The tools above the chapters: the benchmarks time chapter 04's own settings.
ABOVE_CHAPTERS = {"racelab.experiments.bench"}


def experiment_imports(path: Path) -> set[str]:
    """The experiments modules ``path`` imports anywhere (in functions too), as module names."""
    found = set()
    for name in imports(path):
        if name.startswith("racelab.experiments."):
            found.add(name)
    for node in ast.walk(ast.parse(path.read_text(), str(path))):  # `from racelab.experiments[.chapters] import x`
        if isinstance(node, ast.ImportFrom) and node.module in ("racelab.experiments", "racelab.experiments.chapters"):
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return {name for name in found if (PACKAGE.parent / name.replace(".", "/")).with_suffix(".py").exists()
            or (PACKAGE.parent / name.replace(".", "/")).is_dir()}


def rank_of(module: str) -> int | None:
    return next((rank for prefix, rank in EXPERIMENT_RANKS.items()
                 if module == prefix or module.startswith(prefix + ".")), None)


EXPERIMENT_MODULES = sorted(EXPERIMENTS.rglob("*.py"))


@pytest.mark.parametrize("path", EXPERIMENT_MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_experiments_import_down_their_ranks_and_only_the_chapters_import_a_chapter(path):
    module, where = module_name(path), path.relative_to(PACKAGE)
    for name in experiment_imports(path) - {module}:
        if rank_of(module) is not None and rank_of(name) is not None:
            assert rank_of(name) <= rank_of(module), f"{where} imports {name}, a layer above it"
        if rank_of(name) == EXPERIMENT_RANKS["racelab.experiments.chapters"]:
            assert rank_of(module) == rank_of(name) or module in ABOVE_CHAPTERS, f"{where} imports the chapter {name}"


def test_the_experiments_modules_import_each_other_without_a_cycle():
    graph = {module_name(p): experiment_imports(p) - {module_name(p)} for p in EXPERIMENT_MODULES}
    done, path = set(), []

    def visit(module):
        if module in path:
            raise AssertionError(f"an import cycle: {' -> '.join(path[path.index(module):] + [module])}")
        if module in done:
            return
        path.append(module)
        for name in graph.get(module, ()):
            visit(name)
        path.pop()
        done.add(module)

    for module in graph:
        visit(module)


# Imported inside a function on purpose: modules that load torch (a report stays free of it) or
# matplotlib (a table without its figure does not need it).
LAZY = {"racelab.experiments.imagination", "racelab.experiments.plots"}


@pytest.mark.parametrize("path", EXPERIMENT_MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_experiments_modules_import_each_other_at_the_top(path):
    """No import hidden in a function, but of the lazy ones: the layer order above is the whole story."""
    tree = ast.parse(path.read_text(), str(path))
    for function in (n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
        for node in ast.walk(function):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("racelab.experiments"):
                assert node.module in LAZY, (f"{path.relative_to(PACKAGE)}:{node.lineno} imports {node.module} "
                                             "inside a function; import it at the top")
