"""The course mechanics: notebook hygiene, stubs reported unfinished, the grader's messages."""
import ast
import inspect
import json
from pathlib import Path

import pytest

from racelab.course.exercises import EXERCISES, chapter_notebook, load_answers
from racelab.course.notebook import use_exercise
from racelab.course.report import grade

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebooks_are_committed_without_outputs(path):
    notebook = json.loads(path.read_text())
    for index, cell in enumerate(notebook["cells"]):
        if cell["cell_type"] == "code":
            assert not cell.get("outputs"), f"{path.name} cell {index + 1} has outputs"
            assert cell.get("execution_count") is None, f"{path.name} cell {index + 1} has an execution count"


def _stub_definitions(chapter):
    notebook = json.loads(chapter_notebook(chapter).read_text())
    found = {}
    for cell in notebook["cells"]:
        if cell["cell_type"] != "code":
            continue
        tree = ast.parse("".join(cell["source"]))
        for node in tree.body:
            if isinstance(node, ast.FunctionDef):
                found[node.name] = node
    return found


@pytest.mark.parametrize("chapter", sorted(EXERCISES))
def test_every_stub_has_the_reference_signature(chapter):
    stubs = _stub_definitions(chapter)
    for exercise in EXERCISES[chapter]:
        assert exercise.name in stubs, f"chapter {chapter}'s notebook has no stub for {exercise.name}"
        stub = [a.arg for a in stubs[exercise.name].args.args]
        reference = list(inspect.signature(exercise.reference_function()).parameters)
        assert stub == reference, f"{exercise.name}: stub {stub} vs reference {reference}"


@pytest.mark.timeout(120)
@pytest.mark.parametrize("chapter", sorted(EXERCISES))
def test_shipped_stubs_are_reported_unfinished(chapter):
    rows = grade(chapter, str(chapter_notebook(chapter)))
    assert [r["status"] for r in rows] == ["UNFINISHED"] * len(rows), rows


def _notebook_with(tmp_path, sources):
    path = tmp_path / "student.ipynb"
    cells = [{"cell_type": "code", "source": s, "metadata": {}, "outputs": [], "execution_count": None}
             for s in sources]
    path.write_text(json.dumps({"cells": cells, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}))
    return path


@pytest.mark.timeout(120)
def test_grader_reports_pass_fail_and_the_students_own_errors(tmp_path):
    path = _notebook_with(tmp_path, [
        "import math",
        "print('this cell is not run by the grader')\nraise SystemExit",
        # 0.1 right
        "def slip_angle(v_long, v_lat, v_low):\n    return -math.atan2(v_lat, max(abs(v_long), v_low))",
        # 0.2 wrong: never scales
        "def friction_circle(fx, fy, limit):\n    return fx, fy",
        # 0.3 raises in the student's own line
        "def steering_servo(delta, command, p, dt):\n    return delta + undefined_name",
    ])
    rows = {r["name"]: r for r in grade(0, str(path))}
    assert rows["slip_angle"]["status"] == "PASSED"
    assert rows["friction_circle"]["status"] == "FAILED"
    assert "expected" in rows["friction_circle"]["message"] and "returned" in rows["friction_circle"]["message"]
    assert rows["steering_servo"]["status"] == "FAILED"
    assert "undefined_name" in rows["steering_servo"]["message"]


@pytest.mark.timeout(120)
def test_grader_survives_syntax_errors_and_infinite_loops(tmp_path):
    path = _notebook_with(tmp_path, [
        "def slip_angle(v_long, v_lat, v_low)\n    return 0.0",  # missing colon
        "def friction_circle(fx, fy, limit):\n    while True:\n        pass",
        "def steering_servo(delta, command, p, dt):\n    raise NotImplementedError('Exercise 0.3')",
    ])
    rows = {r["name"]: r for r in grade(0, str(path))}
    assert rows["slip_angle"]["status"] == "FAILED" and "SyntaxError" in rows["slip_angle"]["message"]
    assert rows["friction_circle"]["status"] == "FAILED" and "Timeout" in rows["friction_circle"]["message"]
    assert rows["steering_servo"]["status"] == "UNFINISHED"


def test_hard_coding_the_visible_examples_fails(tmp_path):
    path = _notebook_with(tmp_path, [
        "def slip_angle(v_long, v_lat, v_low):\n"
        "    return {(10.0, 0.0, 1.0): -0.0, (0.0, 0.5, 1.0): -0.4636476090008061}.get((v_long, v_lat, v_low), 0.0)",
    ])
    rows = {r["name"]: r for r in grade(0, str(path))}
    assert rows["slip_angle"]["status"] == "FAILED"


def test_load_answers_refuses_a_missing_or_broken_notebook(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such notebook"):
        load_answers(tmp_path / "nope.ipynb", 0)
    broken = tmp_path / "broken.ipynb"
    broken.write_text("{ not json")
    with pytest.raises(ValueError, match="not a Jupyter notebook"):
        load_answers(broken, 0)


def test_use_exercise_falls_back_to_the_reference_once(capsys):
    def slip_angle(v_long, v_lat, v_low):
        raise NotImplementedError("Exercise 0.1")
    wrapped = use_exercise(slip_angle, "0.1")
    assert wrapped(10.0, 1.0, 1.0) == pytest.approx(-0.0996686524911620)
    wrapped(5.0, 1.0, 1.0)
    out = capsys.readouterr().out
    assert out.count("unfinished") == 1 and "racelab.sim.vehicle:slip_angle" in out
    with pytest.raises(ValueError, match="no exercise"):
        use_exercise(slip_angle, "9.9")
