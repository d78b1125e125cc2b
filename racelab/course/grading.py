"""Grading: compare a student's function with racelab's reference on many inputs.

The chapter tests (tests/chapters/test_chNN.py) draw hidden random inputs from a seed that
changes every run, plus edge cases, so an answer that hard-codes the visible examples fails.
Three outcomes, worded for a student:

- PASSED: every case agrees with the reference (to the stated tolerance);
- FAILED: the first case that disagrees, with its input, the expected and the returned
  value, or the student's own traceback when the code raised;
- UNFINISHED: the function still raises NotImplementedError (the shipped stub).
"""
from __future__ import annotations

import os
import secrets
import traceback

import numpy as np
import pytest

UNFINISHED = "UNFINISHED"


def grading_seed() -> int:
    """A fresh seed per run (override with RACELAB_GRADING_SEED to replay a failure)."""
    return int(os.environ.get("RACELAB_GRADING_SEED") or secrets.randbelow(2**31))


def _close(returned, expected, rtol: float, atol: float) -> bool:
    if isinstance(expected, (tuple, list)):
        return (isinstance(returned, (tuple, list, np.ndarray)) and len(returned) == len(expected)
                and all(_close(r, e, rtol, atol) for r, e in zip(returned, expected)))
    try:
        returned = np.asarray(returned, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    expected = np.asarray(expected, dtype=np.float64)
    return returned.shape == expected.shape and bool(np.allclose(returned, expected, rtol=rtol, atol=atol,
                                                                  equal_nan=True))


def _show(value) -> str:
    text = np.array2string(value, precision=6, threshold=12) if isinstance(value, np.ndarray) else repr(value)
    return text if len(text) < 400 else text[:400] + " ..."


def check_cases(label: str, student, reference, cases, rtol: float = 1e-6, atol: float = 1e-9) -> None:
    """Call `student(*args)` and `reference(*args)` for each args tuple in `cases`; fail on the first mismatch."""
    for args in cases:
        expected = reference(*_copy(args))
        try:
            returned = student(*_copy(args))
        except NotImplementedError:
            pytest.skip(f"{UNFINISHED}: {label} still raises NotImplementedError")
        except Exception:  # noqa: BLE001 - the student's error becomes the failure message
            pytest.fail(f"{label} raised an error for input {', '.join(map(_show, args))}:\n"
                        f"{traceback.format_exc(limit=-3)}", pytrace=False)
        if not _close(returned, expected, rtol, atol):
            pytest.fail(f"{label} is wrong for input {', '.join(map(_show, args))}\n"
                        f"    expected: {_show(expected)}\n    returned: {_show(returned)}", pytrace=False)


def _copy(args):
    """Fresh copies of array (and torch tensor) arguments, so an answer that modifies its input cannot spoil the comparison."""
    return tuple(a.copy() if isinstance(a, np.ndarray) else a.clone() if hasattr(a, "clone") else a for a in args)
