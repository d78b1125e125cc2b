"""Running a notebook's exercise functions in a child process the notebook cannot reach past.

The grader never runs a student's code in its own process. `AnswerProcess` starts a child
Python (``python -m racelab.course.sandbox``), sends it the notebook's import and exercise
cells (or asks for racelab's references), then the cases of one exercise at a time; the
child sends back, case by case, what the function returned. So the notebook can neither
patch the reference the grader compares with (that lives in the grader's process) nor end
the grading quietly: a child that exits early, or runs past the time limit, is noticed
because its answer never arrives.

The channel is the child's original stdin/stdout pair; the child points fds 0, 1 and 2 at
/dev/null, so a student's prints go nowhere. The child's messages are decoded with an
unpickler that refuses every global: only numbers, strings, bytes, tuples, lists and dicts
(arrays travel as dtype, shape and bytes), so a notebook cannot make the grader run code.
"""
from __future__ import annotations

import copy
import io
import linecache
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
import types
from dataclasses import dataclass
from multiprocessing.connection import Connection

import numpy as np

from racelab.course.confinement import confine
from racelab.course.exercises import NotebookCells, exercises

LOAD_LIMIT_S = 60.0  # for one cell to run (an import of torch on a busy machine takes a while)


@dataclass(frozen=True)
class Other:
    """A returned value that is not a number, an array or a tuple/list of them (shown by type and repr)."""
    type_name: str
    text: str


@dataclass(frozen=True)
class Stopped:
    """Why a run ended without all its answers: "timeout" (after `seconds`), "exited" (with `code`), or
    "garbled" (the child sent something that is not an answer)."""
    reason: str
    seconds: float = 0.0
    code: int | None = None


def encode(value):
    """`value` as builtins only: arrays (and torch tensors) become ("array", dtype, shape, bytes)."""
    if isinstance(value, (tuple, list)):
        return (type(value).__name__, [encode(v) for v in value])
    for kind in (bool, int, float):  # exactly these types: a subclass could not be unpickled by the grader
        if isinstance(value, kind) and not isinstance(value, np.generic):
            return ("scalar", kind(value))
    if value is None:
        return ("scalar", None)
    if hasattr(value, "detach") and hasattr(value, "numpy"):  # a torch tensor, without importing torch
        try:
            value = value.detach().cpu().numpy()
        except (TypeError, RuntimeError):
            pass
    if isinstance(value, (np.ndarray, np.generic)) and np.asarray(value).dtype.kind in "biuf":
        array = np.array(value, order="C")  # a copy that keeps a 0-d shape
        return ("array", array.dtype.str, array.shape, array.tobytes())
    return ("other", type(value).__name__, _short_repr(value))


def decode(message):
    kind = message[0]
    if kind in ("tuple", "list"):
        items = [decode(m) for m in message[1]]
        return tuple(items) if kind == "tuple" else items
    if kind == "scalar":
        return message[1]
    if kind == "array":
        dtype = np.dtype(message[1])
        if dtype.kind not in "biuf":
            raise ValueError(f"the grading process sent an array of dtype {dtype}")
        return np.frombuffer(message[3], dtype=dtype).reshape(message[2]).copy()
    return Other(str(message[1]), str(message[2]))


def plain(value):
    """What the grader compares: the value as it would arrive from the child."""
    return decode(encode(value))


def _short_repr(value) -> str:
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 - a broken __repr__ is the student's, not ours
        text = "?"
    return text if len(text) <= 80 else text[:77] + "..."


class _BuiltinsOnly(pickle.Unpickler):
    def find_class(self, module, name):
        raise pickle.UnpicklingError(f"the grading process sent a {module}.{name}")


def _receive(connection: Connection):
    message = _BuiltinsOnly(io.BytesIO(connection.recv_bytes())).load()
    if message[0] == "returned":
        return message[0], decode(message[1])
    return message


class _Child:
    """One child process and its two ends of the channel. It runs in a temporary folder of its own, the
    only place it may write (`racelab.course.confinement`), in a session of its own, whose whole process
    group is killed when it closes."""

    def __init__(self):
        self.workdir = tempfile.mkdtemp(prefix="racelab-grading-")
        scratch = {"TMPDIR": self.workdir, "MPLCONFIGDIR": self.workdir, "NUMBA_CACHE_DIR": self.workdir,
                   "HOME": self.workdir}
        self.process = subprocess.Popen([sys.executable, "-m", "racelab.course.sandbox"], cwd=self.workdir,
                                        env={**os.environ, **scratch}, start_new_session=True,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.to_child = Connection(os.dup(self.process.stdin.fileno()), readable=False)
        self.from_child = Connection(os.dup(self.process.stdout.fileno()), writable=False)
        self.process.stdin.close()
        self.process.stdout.close()

    def send(self, message) -> bool:
        try:
            self.to_child.send_bytes(pickle.dumps(message))  # plain pickle: torch's own reducers share memory
            return True
        except (BrokenPipeError, OSError):
            return False

    def receive(self, seconds: float):
        """The next message, or a `Stopped` when none came within `seconds` or the child ended."""
        try:
            if self.from_child.poll(max(seconds, 0.0)):
                return _receive(self.from_child)
        except (EOFError, OSError):
            return Stopped("exited", code=self.close())
        except Exception:  # noqa: BLE001 - whatever the child sent that is not our protocol
            return Stopped("garbled", code=self.close())
        self.close()
        return Stopped("timeout", seconds=seconds)

    def close(self) -> int | None:
        try:
            os.killpg(self.process.pid, signal.SIGKILL)  # the child and whatever it started
        except ProcessLookupError:
            pass
        self.to_child.close()
        self.from_child.close()
        code = self.process.wait()
        shutil.rmtree(self.workdir, ignore_errors=True)
        return code


class AnswerProcess:
    """The answers of one chapter: a notebook's functions (`cells`), or racelab's references (`cells=None`).

    `problem(name)` is why exercise `name` cannot be graded (a cell that does not run, no such
    function), or None; `run(name, cases, time_limit, gradients)` returns the child's outcomes (with
    `gradients`, argument indices: each value and its gradients, `with_gradients`), one per case
    until the first that is not ("returned", value), and a `Stopped` if the child ended or ran out
    of time. A child that died is started again for the next run.
    """

    def __init__(self, chapter: int, cells: NotebookCells | None):
        self.chapter = chapter
        self.cells = cells
        self.names = [e.name for e in exercises(chapter)]
        self.cell_errors: dict[int, str] = {}  # cells that ended or hung the child: left out from then on
        self.problems: dict[str, str] = dict(cells.errors) if cells else {}
        self._child: _Child | None = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        if self._child is not None:
            self._child.close()
            self._child = None

    def problem(self, name: str) -> str | None:
        self._ensure()
        return self.problems.get(name)

    def run(self, name: str, cases: list, time_limit: float, gradients: tuple[int, ...] = ()):
        child = self._ensure()
        if not child.send(("run", name, cases, gradients)) or not isinstance(child.receive(LOAD_LIMIT_S), tuple):
            self._child = None
            return [], Stopped("exited", code=child.close())
        outcomes, deadline = [], time.monotonic() + time_limit
        while len(outcomes) < len(cases):
            message = child.receive(deadline - time.monotonic())
            if isinstance(message, Stopped):
                self._child = None
                return outcomes, Stopped(message.reason, time_limit, message.code)
            outcomes.append(message)
            if message[0] != "returned":
                break
        return outcomes, None

    def _ensure(self) -> _Child:
        while self._child is None:
            self._child = self._load()
        return self._child

    def _load(self) -> _Child | None:
        """Start a child and run the cells; a cell that ends or hangs it is left out and the child started again."""
        cells = None if self.cells is None else [c for c in self.cells.cells if c.index not in self.cell_errors]
        child, running = _Child(), None
        child.send(("load", self.chapter, cells))
        while True:
            message = child.receive(LOAD_LIMIT_S)
            if isinstance(message, Stopped):
                if running is None:
                    raise RuntimeError(f"the grading process ended before it ran any cell ({message})")
                self._leave_out(running, message)
                return None
            if message[0] == "cell":
                running = next(c for c in cells if c.index == message[1])
            else:  # ("loaded", errors, defined)
                errors, defined = message[1], set(message[2])
                for name in self.names:
                    if name in errors:
                        self.problems.setdefault(name, f"the notebook cell that defines it does not run:\n{errors[name]}")
                    elif name not in defined:
                        where = self.cells.notebook if self.cells else "racelab"
                        self.problems.setdefault(name, f"{where} defines no function {name}")
                return child

    def _leave_out(self, cell, stopped: Stopped):
        if stopped.reason == "timeout":
            what = f"was still running after {stopped.seconds:.0f} s"
        else:
            what = f"ended the grading process (exit code {stopped.code}) before it finished"
        message = (f"{cell.filename} {what}.\nThe grader runs the cells that define the exercise functions and "
                   "the imports they use: keep long runs, os._exit and sys.exit out of them.")
        self.cell_errors[cell.index] = message
        for name in cell.defines or self.names:
            self.problems.setdefault(name, message)


# ----------------------------------------------------------------------------------------------
# The child's side
# ----------------------------------------------------------------------------------------------
def _load_functions(chapter: int, cells, send) -> dict:
    names = [e.name for e in exercises(chapter)]
    if cells is None:
        functions = {e.name: e.reference_function() for e in exercises(chapter)}
        send(("loaded", {}, sorted(functions)))
        return functions
    module = types.ModuleType(f"student_chapter_{chapter}")
    errors: dict[str, str] = {}
    for cell in cells:
        send(("cell", cell.index))
        linecache.cache[cell.filename] = (len(cell.source), None, cell.source.splitlines(True), cell.filename)
        try:
            exec(compile(cell.source, cell.filename, "exec"), module.__dict__)
        except BaseException as exc:  # noqa: BLE001 - any error in the student's cell (SystemExit too) is reported
            message = _students_traceback(exc, 2)
            for name in cell.defines or names:
                errors.setdefault(name, message)
    functions = {name: module.__dict__[name] for name in names if callable(module.__dict__.get(name))}
    send(("loaded", errors, sorted(functions)))
    return functions


STUDENT_CELL = re.compile(r"\.ipynb, cell \d+$")


def _students_traceback(exc: BaseException, frames: int) -> str:
    """The traceback without the grader's own frame that called the student's code: every frame of the
    student's cells ("NAME.ipynb, cell N", `racelab.course.exercises.Cell`), and the last `frames` frames
    (torch's or numpy's, where the error was raised), the frames skipped between them marked."""
    summary = traceback.extract_tb(exc.__traceback__.tb_next)
    last = len(summary) - frames
    kept = [k for k, frame in enumerate(summary) if k >= last or STUDENT_CELL.search(frame.filename)]
    lines = ["Traceback (most recent call last):\n"]
    for before, k in zip([-1, *kept], kept):
        if k > before + 1:
            lines.append(f"  ... ({k - before - 1} frame{'s' if k - before - 1 > 1 else ''} of library code)\n")
        lines += traceback.format_list([summary[k]])
    return "".join(lines + traceback.format_exception_only(type(exc), exc))


def _snapshot(value):
    """What an argument holds, to tell whether a call changed it: arrays and tensors by their bytes, a
    torch module by its state, other objects by their attributes."""
    if isinstance(value, (tuple, list)):
        return type(value).__name__, [_snapshot(v) for v in value]
    if isinstance(value, dict):
        return "dict", {k: _snapshot(v) for k, v in value.items()}
    if hasattr(value, "state_dict") and callable(value.state_dict):
        return type(value).__name__, _snapshot(dict(value.state_dict()))
    encoded = encode(value)
    if encoded[0] == "other" and hasattr(value, "__dict__"):
        return type(value).__name__, _snapshot(vars(value))
    return encoded


def with_gradients(function, names: tuple[int, ...]):
    """``function`` graded with its gradients: (its value, then for each argument index in ``names`` the
    gradient of its first output's sum with respect to that argument; zeros where the output does not
    depend on it). What a loss teaches is often in its gradients (a stop-gradient, a balance of two
    terms), which the value alone does not show."""
    def graded(*args):
        import torch
        leaves = [a.detach().clone().requires_grad_(True) if k in names else a for k, a in enumerate(args)]
        value = function(*leaves)
        first = value[0] if isinstance(value, (tuple, list)) else value
        inputs = [leaves[k] for k in names]
        if torch.is_tensor(first) and first.requires_grad:
            found = torch.autograd.grad(first.sum(), inputs, allow_unused=True)
        else:
            found = [None] * len(inputs)
        gradients = tuple(torch.zeros_like(x) if g is None else g for x, g in zip(inputs, found))
        return value, gradients
    return graded


def _calls(code: types.CodeType | None, function, args):
    """``function(*args)`` and whether it ran ``code`` (racelab's own implementation of the exercise) on
    the way, directly or through a wrapper."""
    called = []

    def watch(frame, event, _):
        if event == "call" and frame.f_code is code:
            called.append(True)
    sys.setprofile(watch if code is not None else None)
    try:
        return function(*args), bool(called)
    finally:
        sys.setprofile(None)


def _run_cases(function, cases, send, reference_code: types.CodeType | None = None) -> None:
    """Each case's outcome, sent as it comes; the first case is watched for a call of ``reference_code``
    (an answer that hands the work to racelab's own function is reported as such)."""
    send(("started",))
    for k, args in enumerate(cases):
        given = copy.deepcopy(args)  # a copy per call: an answer that edits its input spoils nothing
        try:
            value, copied = _calls(reference_code if k == 0 else None, function, given)
            if copied:
                send(("copied", None))
                return
        except NotImplementedError as exc:
            send(("unfinished", str(exc)))
            return
        except BaseException as exc:  # noqa: BLE001 - the student's error becomes the failure message
            send(("raised", _students_traceback(exc, 3)))
            return
        changed = [k for k, (before, after) in enumerate(zip(args, given)) if _snapshot(before) != _snapshot(after)]
        if changed:
            send(("changed", changed))
            return
        send(("returned", encode(value)))


def main() -> None:
    from_parent = Connection(os.dup(0), writable=False)
    to_parent = Connection(os.dup(1), readable=False)
    quiet = os.open(os.devnull, os.O_RDWR)
    for fd in (0, 1, 2):
        os.dup2(quiet, fd)

    def send(message):
        to_parent.send_bytes(pickle.dumps(message))

    confine(os.getcwd())  # the temporary folder the parent started it in
    _, chapter, cells = pickle.loads(from_parent.recv_bytes())
    # A student's answer may not call racelab's own function (the references themselves may): their code,
    # taken before the notebook's cells can rebind the names
    references = {} if cells is None else {e.name: getattr(e.reference_function(), "__code__", None)
                                            for e in exercises(chapter)}
    functions = _load_functions(chapter, cells, send)
    while True:
        try:
            _, name, cases, gradients = pickle.loads(from_parent.recv_bytes())
        except EOFError:
            return
        _run_cases(with_gradients(functions[name], gradients) if gradients else functions[name], cases, send,
                   references.get(name))


if __name__ == "__main__":
    main()
