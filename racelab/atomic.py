"""Crash-safe writes: each file is written under a temporary name in its own directory and then
renamed into place (``os.replace`` is atomic on POSIX and Windows), so a reader, or a run killed at
any moment, sees the old file or the new one, never half of one.

A temporary name is ``.NAME.PID-THREAD.tmp``; `remove_temporaries` clears those a killed process
left behind.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}-{threading.get_ident()}.tmp")


@contextmanager
def atomic_write(path, mode: str = "w", **open_kwargs):
    """``with atomic_write(path) as fh: ...`` writes ``fh`` to ``path`` only if the block completes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(path)
    try:
        with open(tmp, mode, **open_kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path, text: str) -> Path:
    with atomic_write(path) as fh:
        fh.write(text)
    return Path(path)


def write_json(path, data) -> Path:
    return write_text(path, json.dumps(data, indent=2))


def append_line(path, line: str) -> int:
    """Append one whole line with a single ``write`` and flush it; returns the file's new size, the
    offset a resumed writer truncates back to (`truncate`) to drop a line a crash cut short."""
    with open(path, "a", encoding="utf-8", newline="") as fh:
        fh.write(line if line.endswith("\n") else line + "\n")
        fh.flush()
        return fh.tell()


def truncate(path, size: int) -> None:
    """Cut ``path`` back to ``size`` bytes (a recorded `append_line` offset)."""
    with open(path, "r+b") as fh:
        fh.truncate(size)


@contextmanager
def run_lock(directory):
    """Hold ``directory``'s lock for the block: a second process that asks for it while the first holds it
    gets a ValueError saying so, instead of writing into the same files. The lock is a file named by the
    directory's absolute path in the system's temporary folder (so nothing is added beside the runs),
    held with ``flock``: the system releases it when its process ends, however it ends, so a killed run
    leaves no stale lock. (Where ``fcntl`` is missing, Windows, there is no lock.)"""
    directory = Path(directory).resolve()
    folder = Path(tempfile.gettempdir()) / "racelab-locks"
    folder.mkdir(exist_ok=True)
    lock = folder / (hashlib.sha256(str(directory).encode()).hexdigest()[:24] + ".lock")
    with open(lock, "a+") as fh:
        try:
            import fcntl
        except ImportError:
            yield
            return
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "unknown"
            raise ValueError(f"{directory} is being written by another process (pid {holder}, which holds the lock "
                             f"{lock}): wait for it to finish, or give another --out") from None
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))  # the holder, named to whoever is refused
        fh.flush()
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def remove_temporaries(directory) -> list[Path]:
    """Delete the temporary files (``.NAME.*.tmp``) that writers killed mid-write left in ``directory``."""
    stale = sorted(Path(directory).glob(".*.tmp")) if Path(directory).is_dir() else []
    for tmp in stale:
        tmp.unlink(missing_ok=True)
    return stale
