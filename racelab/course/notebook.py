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


def failing_arrays_file(key: str):
    """Where the grader keeps the large arrays of a failing case: in the temporary folder, by the key its
    message prints (the exercise's name and a hash of the arrays)."""
    import tempfile
    from pathlib import Path

    return Path(tempfile.gettempdir()) / "racelab-failing-cases" / f"{key}.npz"


def failing_arrays(key: str) -> dict:
    """The large arrays and tensors of a failing case, by argument name, as the grader passed them (a
    failure message names them as ``failing_arrays("KEY")["ARGUMENT"]``, so the call it prints runs as
    it is). Read as data: no pickles."""
    import numpy as np

    with np.load(failing_arrays_file(key), allow_pickle=False) as stored:
        arrays = {key: stored[key] for key in stored.files}
    out = {}
    for key, value in arrays.items():
        if key.endswith(".torch"):
            continue
        if f"{key}.torch" in arrays:
            import torch

            value = torch.from_numpy(value)
        out[key] = value
    return out

