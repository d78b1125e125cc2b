"""Grading: compare a student's function with racelab's reference on many inputs.

The chapter tests (tests/chapters/test_chNN.py) draw hidden random inputs from a seed that
changes every run, plus the boundary cases of each exercise's spec, so an answer that
hard-codes the visible examples fails. The student's function runs in a child process
(`racelab.course.sandbox`); the reference runs here, in the grader's own process, so a
notebook that patches racelab changes nothing. Three outcomes, worded for a student:

- PASSED: every case agrees with the reference (to the stated tolerance);
- FAILED: the first case that disagrees, shrunk to a small one that still disagrees, with its
  input, the first value that differs and the tolerance; or the student's own traceback when
  the code raised; or that it ran past the time limit or ended the grading process;
- UNFINISHED: the function still raises NotImplementedError (the shipped stub).
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import inspect
import os
import secrets
import textwrap
from dataclasses import dataclass

import numpy as np
import pytest

from racelab.atomic import atomic_write
from racelab.course.exercises import Exercise
from racelab.course.sandbox import AnswerProcess, Other, Stopped, plain, with_gradients

UNFINISHED = "UNFINISHED"
TIME_LIMIT_S = 10.0  # for all the cases of one exercise
MAX_SHRINKS = 24  # trials to find a smaller failing case


def grading_seed() -> int:
    """A fresh seed per run (override with RACELAB_GRADING_SEED to replay a failure)."""
    return int(os.environ.get("RACELAB_GRADING_SEED") or secrets.randbelow(2**31))


@dataclass
class Answer:
    """One exercise's answer: run by `process` (the notebook's, or racelab's own), compared with the reference here."""
    exercise: Exercise
    process: AnswerProcess

    @property
    def label(self) -> str:
        return f"exercise {self.exercise.number} ({self.exercise.name})"


# ----------------------------------------------------------------------------------------------
# Comparing and showing values
# ----------------------------------------------------------------------------------------------
def difference(returned, expected, rtol: float, atol: float, labels=None) -> str | None:
    """None when `returned` matches `expected`; otherwise one line: the first index that differs, both values there.
    ``labels`` name a tuple's items (a label, or a list of labels for a nested tuple)."""
    if isinstance(expected, (tuple, list)):
        if not isinstance(returned, (tuple, list, np.ndarray)) or len(returned) != len(expected):
            return f"returned {describe(returned)}, expected {len(expected)} values: {describe(expected)}"
        for k, (r, e) in enumerate(zip(returned, expected)):
            label = labels[k] if labels else None
            found = difference(r, e, rtol, atol, label if isinstance(label, list) else None)
            if found:
                if isinstance(label, str):
                    return f"{label}: {found}"
                return found if isinstance(label, list) else f"value {k} of the {len(expected)} returned: {found}"
        return None
    try:
        got = np.asarray(returned, dtype=np.float64)
    except (TypeError, ValueError):
        return f"returned {describe(returned)}, expected {describe(expected)}"
    want = np.asarray(expected, dtype=np.float64)
    if got.shape != want.shape:
        return f"returned {_shape(got)}, expected {_shape(want)}: {describe(returned)} vs {describe(expected)}"
    wrong = ~np.isclose(got, want, rtol=rtol, atol=atol, equal_nan=True)
    if not wrong.any():
        return None
    tolerance = f"(rtol {rtol:g}, atol {atol:g})"
    if want.ndim == 0:
        return f"expected {_number(expected, ())}, returned {_number(returned, ())} {tolerance}"
    index = tuple(int(i) for i in np.argwhere(wrong)[0])
    at = index[0] if len(index) == 1 else index
    return (f"first difference at index {at} ({int(wrong.sum())} of {wrong.size} differ): expected "
            f"{_number(expected, index)}, returned {_number(returned, index)} {tolerance}")


def _shape(array: np.ndarray) -> str:
    return "a single number" if array.ndim == 0 else f"shape {array.shape}"


def _number(value, index) -> str:
    array = np.asarray(value)
    return _element_text(array[index], array.dtype)


def describe(value) -> str:
    """A value in a few words: numbers in full, arrays by shape unless tiny."""
    if isinstance(value, Other):
        return f"a {value.type_name} ({value.text})"
    if isinstance(value, np.ndarray):
        return show(value) if value.size <= 6 else f"an array of shape {value.shape}"
    if isinstance(value, (tuple, list)):
        return show(value) if len(show(value)) <= 80 else f"a {type(value).__name__} of {len(value)} values"
    return show(value)


def show(value, known: dict | None = None) -> str:
    """`value` as Python that rebuilds it (short arrays and tensors in full, long ones by shape only)."""
    known = known or {}
    for name, constant in known.items():
        if value is constant or (type(value) is type(constant) and _equal(value, constant)):
            return name
        if isinstance(value, dict) and isinstance(constant, dict) and value.keys() == constant.keys():
            changed = {k: v for k, v in value.items() if not _equal(v, constant[k])}
            return f"dict({name}, {', '.join(f'{k}={show(v)}' for k, v in changed.items())})"
    if hasattr(value, "detach") and hasattr(value, "dtype"):  # a torch tensor
        items = _items(np.asarray(value.detach().cpu()))
        return f"torch.tensor({items})" if items else f"a tensor of shape {tuple(value.shape)}"
    if isinstance(value, np.ndarray):
        items = _items(value)
        return f"np.array({items})" if items else f"an array of shape {value.shape}"
    if isinstance(value, list) and len(value) > 12:
        return f"a list of {len(value)} values"
    if isinstance(value, (tuple, list)):
        inner = ", ".join(show(v, known) for v in value)
        if isinstance(value, list):
            return f"[{inner}]"
        return f"({inner},)" if len(value) == 1 else f"({inner})"
    if dataclasses.is_dataclass(value) and not isinstance(value, type):  # fields at their defaults left out
        fields = ", ".join(f"{f.name}={show(getattr(value, f.name))}" for f in dataclasses.fields(value)
                           if f.default is dataclasses.MISSING or not _equal(getattr(value, f.name), f.default))
        return f"{type(value).__name__}({fields})"
    if isinstance(value, (float, np.floating)):
        return _float_text(float(value))
    if isinstance(getattr(value, "rebuild", None), str):  # a module the case gave its own rebuilding call
        return value.rebuild
    return _constructor_call(value) or repr(value)


def _constructor_call(value) -> str | None:
    """``Type(a=..., b=...)`` for an object whose constructor's arguments are all attributes of it (a
    `Latent`, say), instead of its default repr's memory address; None for any other object."""
    init = getattr(type(value), "__init__", None)
    if init is object.__init__ or not hasattr(value, "__dict__"):
        return None
    try:
        parameters = [p for p in inspect.signature(init).parameters.values() if p.name != "self"]
    except (TypeError, ValueError):
        return None
    if not parameters or any(p.kind not in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) or p.name not in vars(value)
                             for p in parameters):
        return None
    return f"{type(value).__name__}({', '.join(f'{p.name}={show(vars(value)[p.name])}' for p in parameters)})"


def _float_text(value: float) -> str:
    """Python for the number: `float('inf')` and `float('nan')` rather than the bare inf and nan of repr."""
    return repr(value) if np.isfinite(value) else f"float('{value}')" if value > 0 or np.isnan(value) else "-float('inf')"


def _items(array: np.ndarray) -> str | None:
    """The elements as a (nested) list, exact enough to rebuild `array` (None when it has more than 12)."""
    if array.size > 12:
        return None

    def nest(a):
        return "[" + ", ".join(nest(v) if np.ndim(v) else _element_text(v, array.dtype) for v in a) + "]"
    return nest(array) if array.ndim else _element_text(array[()], array.dtype)


def _element_text(element, dtype: np.dtype) -> str:
    """One array element as the shortest text that reads back to it (float32 without float64 digits)."""
    if dtype.kind != "f":
        return repr(element.item())
    if dtype == np.float32 and np.isfinite(element):
        return str(np.float32(element))
    return _float_text(float(element))


def _equal(a, b) -> bool:
    try:
        return bool(a == b)
    except Exception:  # noqa: BLE001 - arrays and other values without a plain ==
        return False


# ----------------------------------------------------------------------------------------------
# Checking an answer on the cases of one exercise
# ----------------------------------------------------------------------------------------------
def check_cases(answer: Answer, cases, rtol: float = 1e-6, atol: float = 1e-9, normalise=None,
                known: dict | None = None, time_limit: float = TIME_LIMIT_S, gradients: tuple[str, ...] = ()) -> None:
    """Run the answer on every args tuple in `cases` and fail (pytest) on the first that disagrees with the reference.

    `normalise(args, result)`, if given, is applied to both results before comparing (e.g. s modulo
    the lap length); `known` names constants so a failing input prints as `F1TENTH`, not its fields.
    `gradients` names the tensor arguments whose gradients (of the first output's sum) must match the
    reference's too (`racelab.course.sandbox.with_gradients`): a loss is graded on what it trains.
    """
    cases = list(cases)
    names = _parameter_names(answer.exercise)
    wrt = tuple(names.index(n) for n in gradients)
    reference = answer.exercise.reference_function()
    labels = None
    if wrt:  # (value, gradients): a failure names which
        reference = with_gradients(reference, wrt)
        labels = ["the value", [f"the gradient with respect to `{names[k]}`" for k in wrt]]
    expected = [_expected(reference, args, normalise) for args in cases]
    outcomes, stopped = answer.process.run(answer.exercise.name, cases, time_limit, wrt)
    failure = _first_failure(cases, expected, outcomes, rtol, atol, normalise, labels)
    if failure is None and stopped is None:
        return
    if failure is None:
        pytest.fail(_stopped_message(answer, cases[len(outcomes)], stopped, known), pytrace=False)
    index, kind, detail = failure
    if kind == "unfinished":
        pytest.skip(f"{UNFINISHED}: {answer.label} still raises NotImplementedError")
    if kind == "copied":
        pytest.fail(f"{answer.label} calls racelab's own `{answer.exercise.reference}` instead of computing the "
                    "answer: write it in the notebook", pytrace=False)
    shrunk_args, detail = _shrink(answer, cases[index], kind, detail, reference, rtol, atol, normalise, wrt, labels)
    where = f"case {index + 1} of {len(cases)}" + (", shrunk to a smaller input that fails the same way"
                                                   if shrunk_args is not cases[index] else "")
    if kind == "changed":
        what, detail = "changed its input in place", _changed_text(answer.exercise, detail)
    else:
        what = "raised an error" if kind == "raised" else "is wrong"
    pytest.fail(f"{answer.label} {what} on {where}:\n{_call(answer.exercise, shrunk_args, known)}\n"
                f"{textwrap.indent(detail.rstrip(), '    ')}", pytrace=False)


def _parameter_names(exercise: Exercise) -> list[str]:
    return list(inspect.signature(exercise.reference_function()).parameters)


def _changed_text(exercise: Exercise, indices) -> str:
    names = _parameter_names(exercise)
    changed = ", ".join(f"`{names[k]}`" if k < len(names) else f"argument {k + 1}" for k in indices)
    return (f"it changed {changed}: the caller's values are not the function's to change. Compute into a new "
            "value (`x = x + y` rather than `x += y`; `clamp` rather than `clamp_`; `np.clip(a, lo, hi)` "
            "rather than `out=a`).")


def _expected(reference, args, normalise):
    value = plain(reference(*copy.deepcopy(args)))
    return normalise(args, value) if normalise else value


def _first_failure(cases, expected, outcomes, rtol, atol, normalise, labels=None):
    """(index, kind, detail) of the first outcome that is not a correct return, or None."""
    for index, (kind, value) in enumerate(outcomes):
        if kind != "returned":
            return index, kind, value
        if normalise:
            try:
                value = normalise(cases[index], value)
            except Exception:  # noqa: BLE001 - a value of the wrong kind cannot be normalised
                return index, "returned", f"returned {describe(value)}, expected {describe(expected[index])}"
        found = difference(value, expected[index], rtol, atol, labels)
        if found:
            return index, "returned", found
    return None


def _shrink(answer, args, kind, detail, reference, rtol, atol, normalise, wrt=(), labels=None):
    """A smaller input that fails the same way: halve the longest array arguments while the answer still fails."""
    for _ in range(MAX_SHRINKS):
        for smaller in _halves(args):
            try:
                expected = _expected(reference, smaller, normalise)
            except Exception:  # noqa: BLE001 - too small for the reference: not a valid case
                continue
            outcomes, stopped = answer.process.run(answer.exercise.name, [smaller], TIME_LIMIT_S, wrt)
            if stopped is not None:
                return args, detail
            failure = _first_failure([smaller], [expected], outcomes, rtol, atol, normalise, labels)
            if failure is not None and failure[1] == kind:
                args, detail = smaller, failure[2]
                break
        else:
            return args, detail
    return args, detail


def _halves(args) -> list[tuple]:
    """The two halves of the longest array/tensor/list arguments (those of the same length cut together)."""
    lengths = [len(a) for a in args if _is_sequence(a)]
    n = max(lengths, default=0)
    if n < 2:
        return []
    def cut(part):
        return tuple(_slice(a, part) if _is_sequence(a) and len(a) == n else a for a in args)
    return [cut(slice(0, n // 2)), cut(slice(n // 2, n))]


def _is_sequence(value) -> bool:
    return isinstance(value, list) or (np.ndim(value) >= 1 if hasattr(value, "shape") else False)


def _slice(value, part: slice):
    piece = value[part]
    return piece.clone() if hasattr(piece, "clone") else piece.copy() if hasattr(piece, "copy") else piece


def _call(exercise: Exercise, args, known) -> str:
    """The failing call as Python that runs: an array or tensor too large to print is saved by the grader
    and named as ``failing_arrays("KEY")["ARGUMENT"]`` (`racelab.course.notebook.failing_arrays`), the
    key being the exercise's name and a hash of the arrays, so that every failing case keeps its own."""
    names = _parameter_names(exercise)
    large = {n: a for n, a in zip(names, args) if _array_size(a) > MAX_PRINTED}
    key = _save_failing_arrays(exercise.name, large) if large else None
    text = f"{exercise.name}({', '.join(f'{n}={_argument(n, a, key, large, known)}' for n, a in zip(names, args))})"
    call = textwrap.indent(textwrap.fill(text, 110, subsequent_indent="    ", break_long_words=False), "    ")
    if large:
        call += "\n    (after `from racelab.course.notebook import failing_arrays`)"
    return call


MAX_PRINTED = 12  # array elements printed in full; larger ones are saved (`_save_failing_arrays`)


def _array_size(value) -> int:
    if isinstance(value, np.ndarray) or (hasattr(value, "detach") and hasattr(value, "dtype")):
        return int(np.prod(value.shape))
    return 0


def _argument(name: str, value, key: str | None, large: dict, known) -> str:
    return f'failing_arrays("{key}")["{name}"]' if name in large else show(value, known)


def _save_failing_arrays(exercise: str, large: dict) -> str:
    """The case's large arrays (tensors marked as such) where `failing_arrays` reads them; returns their key."""
    from racelab.course.notebook import failing_arrays_file

    arrays = {}
    for name, value in large.items():
        if hasattr(value, "detach"):
            arrays[name], arrays[f"{name}.torch"] = np.asarray(value.detach().cpu()), np.ones(1)
        else:
            arrays[name] = np.asarray(value)
    digest = hashlib.sha256()
    for name in sorted(arrays):
        digest.update(name.encode() + str(arrays[name].dtype).encode() + str(arrays[name].shape).encode())
        digest.update(np.ascontiguousarray(arrays[name]).tobytes())
    key = f"{exercise}-{digest.hexdigest()[:12]}"
    with atomic_write(failing_arrays_file(key), "wb") as fh:  # two graders failing one case write the same bytes
        np.savez(fh, **arrays)
    return key


def _stopped_message(answer: Answer, args, stopped: Stopped, known) -> str:
    call = _call(answer.exercise, args, known)
    if stopped.reason == "timeout":
        return (f"{answer.label} ran longer than {stopped.seconds:g} s, the time limit for all its hidden cases "
                f"(an endless loop, or far too slow?); it was still running on:\n{call}")
    if stopped.reason == "garbled":
        return f"{answer.label} sent the grader something that is not an answer, on:\n{call}"
    return (f"{answer.label} ended the grading process (exit code {stopped.code}) before returning a result, "
            f"on:\n{call}\nRemove the os._exit / sys.exit (or whatever ends Python) from the function.")
