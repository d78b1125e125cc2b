"""`python -m racelab grade N [--notebook PATH]`: one line per exercise, from the chapter's pytest file."""
from __future__ import annotations

import contextlib
import datetime
import io
import re
from pathlib import Path

import pytest

from racelab.course.exercises import chapter_notebook, exercises
from racelab.course.grading import UNFINISHED
from racelab.paths import REPO_DIR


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


def grade(chapter: int, notebook: str | None = None) -> list[dict]:
    """Grade one chapter; returns a row per exercise: number, name, status, message."""
    test_file = REPO_DIR / "tests" / "chapters" / f"test_ch{chapter:02d}.py"
    chapter_exercises = exercises(chapter)
    if not test_file.exists():
        raise ValueError(f"no grading tests for chapter {chapter} ({test_file})")
    collector = _Collector()
    args = [str(test_file), "-q", "--tb=no", "-p", "no:cacheprovider", "--rootdir", str(REPO_DIR)]
    if notebook:
        args += ["--notebook", str(notebook)]
    with contextlib.redirect_stdout(io.StringIO()):  # our own report replaces pytest's
        pytest.main(args, plugins=[collector])
    rows = []
    for exercise in chapter_exercises:
        test_name = f"test_{exercise.number.replace('.', '_')}_{exercise.name}"
        status, message = collector.results.get(test_name, ("FAILED", "the grading test did not run"))
        rows.append({"number": exercise.number, "name": exercise.name, "status": status, "message": message})
    return rows


def print_report(chapter: int, notebook: str | None) -> int:
    if notebook and not Path(notebook).is_file():
        raise ValueError(f"{notebook}: no such notebook")
    rows = grade(chapter, notebook)
    if notebook:
        saved = datetime.datetime.fromtimestamp(Path(notebook).stat().st_mtime)
        print(f"notebook: {notebook} (saved {saved:%Y-%m-%d %H:%M:%S}; the grader reads the saved file)")
    else:
        print("grading racelab's reference solutions (give --notebook PATH to grade yours, e.g. "
              f"{chapter_notebook(chapter).relative_to(REPO_DIR)})")
    for row in rows:
        print(f"exercise {row['number']:<5} {row['name']:<24} {row['status']}")
        if row["status"] == "FAILED":
            print(re.sub(r"^", "    ", row["message"].strip(), flags=re.M))
    passed = sum(r["status"] == "PASSED" for r in rows)
    print(f"{passed} of {len(rows)} exercises passed")
    return 0 if passed == len(rows) else 1
