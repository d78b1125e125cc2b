"""Where a shipped result came from: the command, the commit, the time it took."""
from __future__ import annotations

import datetime
import functools
import platform
import shlex
import subprocess
import sys
from pathlib import Path

from racelab.paths import REPO_DIR, repo_relative


@functools.cache
def git_commit() -> str:
    """The checked-out commit when first asked in this process (a training command asks as it starts: a
    run records the code it imported, not a commit checked out while it trained)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_DIR, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    # Only the code decides a result (data/ files are what the commands write).
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "racelab"], cwd=REPO_DIR,
                           capture_output=True, text=True, timeout=10).stdout.strip()
    return out.stdout.strip() + ("+uncommitted changes" if dirty else "") if out.returncode == 0 else "unknown"


# `python -m racelab` runs racelab/__main__.py; the console script is called `racelab`.
_MAIN_MODULE = Path(__file__).resolve().parent.parent / "__main__.py"


def command_line(call: str | None = None) -> str:
    """The `python -m racelab ...` command that is running; from anywhere else (a notebook, a
    script), `call`, the Python call that made the result, since sys.argv then says nothing useful."""
    if Path(sys.argv[0]).resolve() == _MAIN_MODULE or Path(sys.argv[0]).name == "racelab" or call is None:
        # a path inside the repository recorded relative to it, and each argument quoted for the shell (a JSON
        # --env-kwargs), so the command runs as printed from a clone
        return "python -m racelab " + shlex.join(repo_relative(a) if Path(a).is_absolute() else a for a in sys.argv[1:])
    return call


def machine() -> str:
    """The CPU and the SIMD NumPy dispatches to: NumPy's vector kernels (sin, exp and the like) can
    differ in the last bit between AVX2 and AVX-512, so bit-for-bit replays hold within one kind of CPU."""
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        cpuinfo = []
    model = next((line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name")),
                 platform.processor() or "cpu")
    import numpy as np
    from numpy._core._multiarray_umath import __cpu_features__
    simd = "AVX512_SKX" if __cpu_features__.get("AVX512_SKX") else "AVX2" if __cpu_features__.get("AVX2") else "baseline"
    return f"{platform.machine()}, {model}, NumPy {np.__version__} with {simd}"


def provenance(wall_s: float, call: str | None = None, **extra) -> dict:
    return {"command": command_line(call), "commit": git_commit(),
            "finished": datetime.datetime.now().isoformat(timespec="seconds"), "wall_s": round(wall_s, 1),
            "python": platform.python_version(), "machine": machine(),
            **extra}
