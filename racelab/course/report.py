"""`python -m racelab grade N [--notebook PATH | --reference]`: one line per exercise, from the chapter's pytest file.

By default the chapter's notebook in notebooks/ (the file the student edits) is graded;
``--notebook`` names another, ``--reference`` grades racelab's own solutions.
"""
from __future__ import annotations

import contextlib
import datetime
import io
import re
from pathlib import Path

import pytest

from racelab.course.exercises import chapter_notebook, exercises, notebook_cells
from racelab.course.grading import UNFINISHED, grading_seed
from racelab.paths import REPO_DIR


# Installed pytest plugins the graders do not use (hypothesis alone takes seconds to import).
UNUSED_PLUGINS = ("cacheprovider", "hypothesispytest", "benchmark", "anyio", "platformdirs")


class _Collector:
    """A pytest plugin that keeps each test's outcome and message."""

    def __init__(self):
        self.results: dict[str, tuple[str, str]] = {}

    def pytest_runtest_logreport(self, report):
        name = report.nodeid.split("::")[-1]
        if report.when == "call" or report.outcome != "passed":
            if report.skipped:
                reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
                reason = reason.removeprefix("Skipped: ")
                status = UNFINISHED if reason.startswith(UNFINISHED) else "SKIPPED"
                self.results[name] = (status, reason)
            elif report.failed:
                self.results.setdefault(name, ("FAILED", report.longreprtext))
            else:
                self.results.setdefault(name, ("PASSED", ""))


def grade(chapter: int, notebook: str | Path | None = None, reference: bool = False,
          seed: int | None = None) -> list[dict]:
    """Grade one chapter: `notebook` (default: the chapter's notebook), or racelab's references.

    Returns a row per exercise: number, name, status, message. Raises ValueError for a notebook
    that is not one (before any grading), FileNotFoundError for a missing one.
    """
    test_file = REPO_DIR / "tests" / "chapters" / f"test_ch{chapter:02d}.py"
    chapter_exercises = exercises(chapter)
    if not test_file.exists():
        raise ValueError(f"no grading tests for chapter {chapter} ({test_file})")
    args = [str(test_file), "-q", "--tb=no", "--rootdir", str(REPO_DIR), "--grading-seed", str(grading_seed() if seed is None else seed)]
    for plugin in UNUSED_PLUGINS:
        args += ["-p", f"no:{plugin}"]
    if not reference:
        notebook = notebook or chapter_notebook(chapter)
        notebook_cells(notebook, chapter)  # a broken notebook is one error here, not one per exercise
        args += ["--notebook", str(notebook)]
    collector = _Collector()
    with contextlib.redirect_stdout(io.StringIO()):  # our own report replaces pytest's
        pytest.main(args, plugins=[collector])
    rows = []
    for exercise in chapter_exercises:
        test_name = f"test_{exercise.number.replace('.', '_')}_{exercise.name}"
        status, message = collector.results.get(test_name, ("FAILED", "the grading test did not run"))
        rows.append({"number": exercise.number, "name": exercise.name, "status": status, "message": message})
    return rows


def print_report(chapter: int, notebook: str | None = None, reference: bool = False) -> int:
    """Print the grade of one chapter; the exit code is 0 when every exercise passed, else 1."""
    if notebook and reference:
        raise ValueError("give --notebook PATH or --reference, not both")
    exercises(chapter)  # a chapter without exercises is refused before anything else
    seed = grading_seed()
    path = None if reference else Path(notebook) if notebook else chapter_notebook(chapter)
    rows = grade(chapter, path, reference, seed)
    if reference:
        print("grading racelab's reference solutions (without --reference: your notebook)")
    else:
        shown = notebook or path.relative_to(REPO_DIR)
        saved = datetime.datetime.fromtimestamp(path.stat().st_mtime)
        print(f"notebook: {shown} (saved {saved:%Y-%m-%d %H:%M:%S}; the grader reads the saved file)")
    replay = f"RACELAB_GRADING_SEED={seed} python -m racelab grade {chapter}"
    replay += " --reference" if reference else f" --notebook {notebook}" if notebook else ""
    print(f"hidden cases from seed {seed}; replay them with: {replay}")
    for row in rows:
        print(f"exercise {row['number']:<5} {row['name']:<24} {row['status']}")
        if row["status"] == "FAILED":
            print(re.sub(r"^", "    ", row["message"].strip(), flags=re.M))
    passed = sum(r["status"] == "PASSED" for r in rows)
    print(f"{passed} of {len(rows)} exercises passed")
    return 0 if passed == len(rows) else 1
