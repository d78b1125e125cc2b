"""Fixtures for grading: each chapter test asks `solution(name)` for the function under test."""
import numpy as np
import pytest

from racelab.course.exercises import exercises, load_answers
from racelab.course.grading import grading_seed


@pytest.fixture(scope="module")
def answers(request):
    path = request.config.getoption("--notebook")
    return load_answers(path, request.module.CHAPTER) if path else None


@pytest.fixture
def solution(answers, request):
    """`solution(name) -> (function under test, reference, label)`; the reference itself without --notebook."""
    by_name = {e.name: e for e in exercises(request.module.CHAPTER)}

    def get(name):
        exercise = by_name[name]
        reference = exercise.reference_function()
        label = f"exercise {exercise.number} ({name})"
        if answers is None:
            return reference, reference, label
        if name in answers.errors:
            pytest.fail(f"{label}: the notebook cell that defines it does not run:\n{answers.errors[name]}",
                        pytrace=False)
        if name not in answers.functions:
            pytest.fail(f"{label}: {answers.notebook} defines no function {name}", pytrace=False)
        return answers.functions[name], reference, label
    return get


@pytest.fixture
def rng():
    seed = grading_seed()
    print(f"hidden cases from seed {seed} (RACELAB_GRADING_SEED={seed} replays them)")
    return np.random.default_rng(seed)
