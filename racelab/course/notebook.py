"""Helpers for the chapter notebooks: falling back to the reference while an exercise is unfinished."""
from __future__ import annotations

import functools

from racelab.course.exercises import EXERCISES


def use_exercise(student_function, number: str):
    """The student's function for exercise `number`, or racelab's reference while the stub is unfinished.

    The first call that raises NotImplementedError prints one line and switches to the
    reference for good, so the notebook still runs top to bottom.
    """
    exercise = next((e for chapter in EXERCISES.values() for e in chapter if e.number == number), None)
    if exercise is None:
        raise ValueError(f"no exercise {number!r}")
    reference = exercise.reference_function()
    state = {"function": student_function}

    @functools.wraps(reference)
    def call(*args, **kwargs):
        try:
            return state["function"](*args, **kwargs)
        except NotImplementedError:
            if state["function"] is reference:
                raise
            print(f"Exercise {number} ({exercise.name}) is unfinished: using racelab's reference {exercise.reference}.")
            state["function"] = reference
            return reference(*args, **kwargs)
    return call


def rssm_with_seed(seed: int, embed_dim: int, act_dim: int, deter: int, stoch: int, classes: int, hidden: int):
    """The RSSM a grading case used: its weights drawn after ``torch.manual_seed(seed)`` (a failing case
    prints this call, so the same module can be rebuilt in the notebook)."""
    import torch

    from racelab.agents.rssm import RSSM

    torch.manual_seed(seed)
    return RSSM(embed_dim, act_dim, deter, stoch, classes, hidden)
