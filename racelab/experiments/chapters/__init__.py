"""The chapters' experiments, one module per chapter (``chapterNN.py``), each holding its grid of runs as
typed values (``grid(steps)``, a list of `racelab.experiments.runner.Run`; `python -m racelab sweep`),
its report (``report()``, markdown) and its figures (``figures(out)``; `python -m racelab report`).

This registry finds them by module name: adding a chapter is adding its module here, and neither the
command line nor the runner knows a chapter by name. A module is imported when its chapter is asked
for, so a sweep of one chapter loads none of the others' reports.
"""
from __future__ import annotations

import importlib
import pkgutil
from types import ModuleType

NAMES = tuple(sorted(m.name for m in pkgutil.iter_modules(__path__) if m.name.startswith("chapter")))


def chapter(name: str) -> ModuleType:
    """The module of the experiment ``name`` (e.g. "chapter08"), with its ``grid``, ``report`` and ``figures``."""
    if name not in NAMES:
        raise ValueError(f"unknown experiment {name!r}; known: {', '.join(NAMES)}")
    return importlib.import_module(f"{__name__}.{name}")


def grid(name: str, steps: int | None = None) -> list:
    """The runs of experiment ``name`` at its own budget, or at ``steps`` env steps a run."""
    return chapter(name).grid(**({"steps": steps} if steps else {}))
