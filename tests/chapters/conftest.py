"""Fixtures for grading: each chapter test asks `solution(name)` for the answer under test.

With ``--notebook PATH`` the answers are that notebook's functions, otherwise racelab's own
(the references, so the suite checks its graders); either way they run in a child process.
"""
import numpy as np
import pytest

from racelab.course.exercises import exercises, notebook_cells
from racelab.course.grading import Answer, grading_seed
from racelab.course.sandbox import AnswerProcess


@pytest.fixture(scope="module")
def answers(request):
    path = request.config.getoption("--notebook")
    chapter = request.module.CHAPTER
    with AnswerProcess(chapter, notebook_cells(path, chapter) if path else None) as process:
        yield process


@pytest.fixture
def solution(answers, request):
    """`solution(name) -> Answer`; fails the test at once when the notebook's function cannot be graded."""
    by_name = {e.name: e for e in exercises(request.module.CHAPTER)}

    def get(name):
        answer = Answer(by_name[name], answers)
        problem = answers.problem(name)
        if problem:
            pytest.fail(f"{answer.label}: {problem}", pytrace=False)
        return answer
    return get


@pytest.fixture(scope="session")
def seed(request):
    chosen = request.config.getoption("--grading-seed")
    return grading_seed() if chosen is None else chosen


@pytest.fixture
def rng(seed):
    print(f"hidden cases from seed {seed} (RACELAB_GRADING_SEED={seed} replays them)")
    return np.random.default_rng(seed)
