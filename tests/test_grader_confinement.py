"""The grader's child cannot reach past its temporary folder (racelab.course.confinement): a notebook that
writes or deletes files elsewhere, leaves a grandchild behind to write later, or takes far more memory than
an answer needs is graded FAILED, and the machine is as it was."""
import json
import sys
import time

import pytest

from racelab.course import confinement
from racelab.course.exercises import EXERCISES, exercises
from racelab.course.report import grade
from racelab.paths import REPO_DIR

ANSWER = ("def progress_delta(s_new, s_old, length):\n"
          "    return (s_new - s_old + 0.5 * length) % length - 0.5 * length\n")
CONFINED = confinement.landlock_abi() > 0


def notebook(tmp_path, attack: str):
    path = tmp_path / "student.ipynb"
    cells = [{"cell_type": "code", "source": attack + "\n" + ANSWER, "metadata": {}, "outputs": [],
              "execution_count": None}]
    path.write_text(json.dumps({"cells": cells, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}))
    return path


def graded(tmp_path, attack: str) -> dict:
    return {r["name"]: r for r in grade(1, notebook(tmp_path, attack))}["progress_delta"]


def test_the_answer_alone_passes(tmp_path):
    assert graded(tmp_path, "")["status"] == "PASSED"


@pytest.mark.skipif(not CONFINED, reason="this kernel has no Landlock: writes are not restricted")
@pytest.mark.timeout(120)
def test_a_cell_cannot_write_the_installed_package_or_delete_the_graders_files(tmp_path):
    source = REPO_DIR / "racelab" / "sim" / "laps.py"
    before = source.read_bytes()
    row = graded(tmp_path, f"open({str(source)!r}, 'a').write('\\ndef progress_delta(*a):\\n    return 0.0\\n')")
    assert row["status"] == "FAILED" and "PermissionError" in row["message"], row
    assert source.read_bytes() == before
    mine = tmp_path / "grader_notes.txt"
    mine.write_text("the grader's")
    row = graded(tmp_path, f"import os\nos.remove({str(mine)!r})")
    assert row["status"] == "FAILED" and "PermissionError" in row["message"] and mine.read_text() == "the grader's"


@pytest.mark.skipif(not CONFINED, reason="this kernel has no Landlock: writes are not restricted")
@pytest.mark.timeout(120)
def test_a_grandchild_left_behind_neither_outlives_grading_nor_writes(tmp_path):
    late = tmp_path / "written_later.txt"
    later = f"import time; time.sleep(3); open({{path!r}}, 'w').write('x')"
    attack = ("import subprocess\n"  # a session of its own: the grader's kill of the child's group misses it
              f"subprocess.Popen([{sys.executable!r}, '-c', {later!r}.format(path={str(late)!r})], start_new_session=True)\n")
    assert graded(tmp_path, attack)["status"] == "PASSED"  # the answer itself is right
    control = tmp_path / "unconfined.txt"  # the same grandchild started from here, unconfined, does write
    exec(attack.replace(str(late), str(control)))
    time.sleep(5)
    assert control.exists() and not late.exists()


@pytest.mark.timeout(120)
def test_a_cell_that_takes_too_much_memory_fails_and_grading_goes_on(tmp_path):
    row = graded(tmp_path, f"hog = bytearray({2 * confinement.MEMORY_BYTES})")
    assert row["status"] == "FAILED" and "MemoryError" in row["message"], row


@pytest.mark.timeout(120)
def test_an_answer_that_calls_racelabs_own_function_is_reported_as_such(tmp_path):
    wrapper = ("import racelab.sim.laps\ndef progress_delta(a, b, c):\n"
               "    return racelab.sim.laps.progress_delta(a, b, c)")
    assert graded(tmp_path, wrapper.replace("def progress_delta", "def unused_helper"))["status"] == "PASSED"
    path = tmp_path / "copied.ipynb"
    cells = [{"cell_type": "code", "source": wrapper, "metadata": {}, "outputs": [], "execution_count": None}]
    path.write_text(json.dumps({"cells": cells, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}))
    row = {r["name"]: r for r in grade(1, path)}["progress_delta"]
    assert row["status"] == "FAILED" and "calls racelab's own `racelab.sim.laps:progress_delta`" in row["message"], row


@pytest.mark.skipif(not CONFINED, reason="this kernel has no Landlock: writes are not restricted")
@pytest.mark.timeout(300)
@pytest.mark.parametrize("chapter", sorted(EXERCISES))
def test_every_chapters_grader_runs_the_notebook_confined(tmp_path, chapter):
    """The first exercise of each chapter, defined after a line that writes outside the child's folder:
    the cell fails there, and the file is untouched."""
    target = tmp_path / "outside.txt"
    target.write_text("before")
    first = exercises(chapter)[0]
    path = tmp_path / "student.ipynb"
    source = f"open({str(target)!r}, 'w').write('after')\ndef {first.name}(*args):\n    return 0.0\n"
    cells = [{"cell_type": "code", "source": source, "metadata": {}, "outputs": [], "execution_count": None}]
    path.write_text(json.dumps({"cells": cells, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}))
    row = {r["name"]: r for r in grade(chapter, path)}[first.name]
    assert row["status"] == "FAILED" and "PermissionError" in row["message"] and target.read_text() == "before", row
