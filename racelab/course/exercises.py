"""Exercises: which function each one asks for, and how to read a student's answer from a notebook.

Every exercise asks for a function that racelab itself has (same name, same signature): the
reference. The shipped notebook holds a stub that raises ``NotImplementedError("Exercise N.M")``.

`notebook_cells` reads the *saved* .ipynb as JSON and picks only the cells that import things
and the cells that define an exercise's function, so a grader never runs a training loop or
opens a widget; `racelab.course.sandbox` runs them in a child process. A cell that does not
compile or raises is recorded against the exercises it defines, with the student's own line,
and never stops the grader.
"""
from __future__ import annotations

import ast
import importlib
import json
from dataclasses import dataclass
from pathlib import Path

from racelab.paths import REPO_DIR

NOTEBOOKS_DIR = REPO_DIR / "notebooks"


@dataclass(frozen=True)
class Exercise:
    number: str  # "1.2": chapter 1, exercise 2
    name: str  # the function the student writes
    reference: str  # "module:function" of racelab's own implementation

    def reference_function(self):
        module, name = self.reference.split(":")
        return getattr(importlib.import_module(module), name)


EXERCISES = {
    0: (Exercise("0.1", "slip_angle", "racelab.sim.vehicle:slip_angle"),
        Exercise("0.2", "friction_circle", "racelab.sim.vehicle:friction_circle"),
        Exercise("0.3", "steering_servo", "racelab.sim.vehicle:steering_servo")),
    1: (Exercise("1.1", "frenet_coordinates", "racelab.sim.path:frenet_coordinates"),
        Exercise("1.2", "progress_delta", "racelab.sim.laps:progress_delta"),
        Exercise("1.3", "ray_segment_distance", "racelab.sim.lidar:ray_segment_distance")),
    2: (Exercise("2.1", "center", "racelab.envs.rewards:center"),
        Exercise("2.2", "obstacle", "racelab.envs.rewards:obstacle"),
        Exercise("2.3", "completion_bonus", "racelab.envs.rewards:completion_bonus")),
    3: (Exercise("3.1", "widest_gap", "racelab.control.follow_the_gap:widest_gap"),
        Exercise("3.2", "pure_pursuit_steering", "racelab.control.pure_pursuit:pure_pursuit_steering"),
        Exercise("3.3", "speed_profile", "racelab.control.racing_line:speed_profile")),
    4: (Exercise("4.1", "stack_frames", "racelab.agents.frames:stack_frames"),
        Exercise("4.2", "td_target", "racelab.agents.dqn:td_target"),
        Exercise("4.3", "epsilon_at", "racelab.agents.dqn:epsilon_at")),
    5: (Exercise("5.1", "gae_advantages", "racelab.agents.ppo:gae_advantages"),
        Exercise("5.2", "clipped_surrogate_loss", "racelab.agents.ppo:clipped_surrogate_loss"),
        Exercise("5.3", "stage_converged", "racelab.experiments.curriculum:stage_converged"),
        Exercise("5.4", "stage_budget", "racelab.experiments.curriculum:stage_budget")),
    6: (Exercise("6.1", "clipped_double_q_target", "racelab.agents.td3:clipped_double_q_target"),
        Exercise("6.2", "smoothed_target_action", "racelab.agents.td3:smoothed_target_action"),
        Exercise("6.3", "pool_beams", "racelab.sim.lidar:pool_beams")),
    7: (Exercise("7.1", "rssm_step", "racelab.agents.rssm:rssm_step"),
        Exercise("7.2", "kl_loss", "racelab.agents.rssm:kl_loss"),
        Exercise("7.3", "lambda_returns", "racelab.agents.dreamer:lambda_returns")),
    8: (Exercise("8.1", "pu_objective", "racelab.agents.sac:pu_objective"),
        Exercise("8.2", "augmented_critic_target", "racelab.agents.sac:augmented_critic_target"),
        Exercise("8.3", "adaptive_prior", "racelab.agents.sac:adaptive_prior")),
}


def chapter_notebook(chapter: int) -> Path:
    matches = sorted(NOTEBOOKS_DIR.glob(f"{chapter:02d}_*.ipynb"))
    if not matches:
        raise ValueError(f"no notebook for chapter {chapter} in {NOTEBOOKS_DIR}")
    return matches[0]


def exercises(chapter: int) -> tuple[Exercise, ...]:
    if chapter not in EXERCISES:
        raise ValueError(f"no graded exercises for chapter {chapter}; chapters with exercises: "
                         f"{', '.join(map(str, EXERCISES))}")
    return EXERCISES[chapter]


@dataclass(frozen=True)
class Cell:
    index: int  # 0-based position in the notebook
    filename: str  # "NAME.ipynb, cell N": what a traceback shows
    source: str
    defines: frozenset  # the exercise functions it defines (empty for an import-only cell)


@dataclass(frozen=True)
class NotebookCells:
    """The cells of a notebook the grader runs, and the exercises whose cell does not even parse."""
    notebook: Path
    cells: list
    errors: dict  # exercise name -> message (with the student's line)


DEFINITIONS = (ast.Import, ast.ImportFrom, ast.FunctionDef, ast.ClassDef)


def _is_constant(node: ast.stmt) -> bool:
    """``NAME = literal`` (or annotated): a constant a helper or an exercise may use."""
    if not isinstance(node, (ast.Assign, ast.AnnAssign)) or node.value is None:
        return False
    try:
        ast.literal_eval(node.value)
    except ValueError:
        return False
    return True


def _cell_kind(tree: ast.Module, names: set[str]) -> set[str] | None:
    """The exercise names a cell defines, an empty set for a cell of only imports, functions, classes and
    constants (the helpers an exercise may use), None for any other cell."""
    defined = {node.name for node in tree.body if isinstance(node, (ast.FunctionDef, ast.ClassDef))}
    if defined & names:
        return defined & names
    if tree.body and all(isinstance(node, DEFINITIONS) or _is_constant(node) for node in tree.body):
        return set()
    return None


def _bound(node: ast.stmt) -> set[str]:
    """The names a definition binds."""
    if isinstance(node, (ast.Import, ast.ImportFrom)):
        return {(alias.asname or alias.name).split(".")[0] for alias in node.names}
    if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
        return {node.name}
    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
    return {n.id for target in targets for n in ast.walk(target) if isinstance(n, ast.Name)}


def _mentioned(tree: ast.AST) -> set[str]:
    return {node.id for node in ast.walk(tree) if isinstance(node, ast.Name)}


def _read_cells(notebook: Path) -> list:
    if not notebook.is_file():
        raise FileNotFoundError(f"{notebook}: no such notebook")
    try:
        cells = json.loads(notebook.read_text(encoding="utf-8"))["cells"]
        sources = [(c.get("cell_type"), "".join(c.get("source", []))) for c in cells]
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, AttributeError) as exc:
        reason = str(exc) if isinstance(exc, (json.JSONDecodeError, UnicodeDecodeError)) else "no list of cells"
        raise ValueError(f"{notebook}: not a Jupyter notebook ({reason}); save it again from Jupyter") from None
    return sources


def notebook_cells(notebook: str | Path, chapter: int) -> NotebookCells:
    """The cells `AnswerProcess` runs: those that define an exercise's function, and the imports, helper
    functions, classes and constants they use.

    Reads the *saved* .ipynb as JSON (never runs it). Of a cell of only imports, functions, classes
    and ``NAME = literal`` constants, only the statements that bind a name the exercise cells use,
    directly or through a kept helper, are kept (the others become blank lines, so line numbers stay
    the notebook's): grading does not wait for a plotting or training import, and a helper may live
    in a cell of its own. A cell that does not parse is recorded against the exercises it was
    meant to define, with the student's line.
    """
    notebook = Path(notebook)
    names = {e.name for e in exercises(chapter)}
    parsed, errors = [], {}
    for index, (cell_type, source) in enumerate(_read_cells(notebook)):
        if cell_type != "code":
            continue
        filename = f"{notebook.name}, cell {index + 1}"
        try:
            tree = ast.parse(source, filename)
        except SyntaxError as exc:
            for name in names:  # a broken cell counts against the exercise it was meant to define
                if f"def {name}(" in source:
                    errors[name] = f"SyntaxError in {filename}, line {exc.lineno}: {exc.msg}\n    {exc.text or ''}"
            continue
        kind = _cell_kind(tree, names)
        if kind is not None:
            parsed.append((Cell(index, filename, source, frozenset(kind)), tree))
    used = set().union(*(_mentioned(tree) for cell, tree in parsed if cell.defines))
    kept = _used_definitions([tree for cell, tree in parsed if not cell.defines], used)
    cells = [cell if cell.defines else _only(cell, tree, kept) for cell, tree in parsed]
    return NotebookCells(notebook, [cell for cell in cells if cell.source.strip()], errors)


def _used_definitions(trees: list, used: set[str]) -> set[int]:
    """The ids of the definitions the exercise cells use, directly or through a kept helper."""
    kept, grown = set(), True
    while grown:
        grown = False
        for node in (node for tree in trees for node in tree.body):
            if id(node) not in kept and _bound(node) & (used | {"*"}):
                kept.add(id(node))
                used |= _mentioned(node)
                grown = True
    return kept


def _only(cell: Cell, tree: ast.Module, kept: set[int]) -> Cell:
    """The cell with only its ``kept`` definitions (the others become blank lines, so line numbers stay the notebook's)."""
    lines = cell.source.splitlines(True)
    for node in tree.body:
        if id(node) not in kept:
            for line in range(node.lineno - 1, node.end_lineno):
                lines[line] = "\n"
    return Cell(cell.index, cell.filename, "".join(lines), cell.defines)
