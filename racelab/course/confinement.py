"""What the grader's child process may do to the machine: little (issue 34, "the grader runs student
code as untrusted").

The child (`racelab.course.sandbox`) calls `confine` before it runs a notebook's cells:

- **Writes** go to its own temporary folder only (and ``/dev``: ``/dev/null``, torch's ``/dev/shm``).
  Linux's Landlock (kernel 5.13 and later, no privileges needed) restricts every write-type access of
  the process and of every process it starts, for good: appending to the installed ``racelab``, deleting
  the grader's files or a grandchild writing a file later all fail with ``PermissionError``. Where the
  kernel has no Landlock, `confine` says so and the limits below still hold.
- **Resources** (`resource.setrlimit`): address space `MEMORY_BYTES`, CPU time `CPU_SECONDS`, files of
  at most `FILE_BYTES`, and (for a user other than root, whom the kernel exempts) `PROCESSES` processes.
- The parent starts the child in a session of its own and kills the whole process group at the end.

Every call goes through `ctypes` to the syscalls themselves (numbers of x86-64 and arm64, which share
them), so nothing is installed for it.
"""
from __future__ import annotations

import ctypes
import os
import platform
import resource
from pathlib import Path

MEMORY_BYTES = 8 * 1024 ** 3  # torch reserves ~2-3 GB of address space on import; an answer needs far less
CPU_SECONDS = 900
FILE_BYTES = 256 * 1024 ** 2
PROCESSES = 64

# Landlock (linux/landlock.h): syscalls, and the filesystem access rights that write, by ABI version.
_CREATE_RULESET, _ADD_RULE, _RESTRICT_SELF = 444, 445, 446
_CREATE_RULESET_VERSION = 1
_RULE_PATH_BENEATH = 1
_PR_SET_NO_NEW_PRIVS = 38
_WRITE_FILE, _REMOVE_DIR, _REMOVE_FILE = 1 << 1, 1 << 4, 1 << 5
_MAKE = sum(1 << bit for bit in range(6, 13))  # char, dir, reg, sock, fifo, block, sym
_REFER, _TRUNCATE = 1 << 13, 1 << 14  # ABI 2, ABI 3


def _write_rights(abi: int) -> int:
    rights = _WRITE_FILE | _REMOVE_DIR | _REMOVE_FILE | _MAKE
    if abi >= 2:
        rights |= _REFER
    if abi >= 3:
        rights |= _TRUNCATE
    return rights


class _RulesetAttr(ctypes.Structure):
    _fields_ = [("handled_access_fs", ctypes.c_uint64)]


class _PathBeneathAttr(ctypes.Structure):
    _pack_ = 1  # the kernel's struct is packed
    _fields_ = [("allowed_access", ctypes.c_uint64), ("parent_fd", ctypes.c_int32)]


def _libc():
    libc = ctypes.CDLL(None, use_errno=True)
    libc.syscall.restype = ctypes.c_long
    return libc


def landlock_abi() -> int:
    """The kernel's Landlock ABI version, 0 where it has none (not Linux, too old, or disabled)."""
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "aarch64"):
        return 0
    version = _libc().syscall(_CREATE_RULESET, None, ctypes.c_size_t(0), ctypes.c_uint32(_CREATE_RULESET_VERSION))
    return max(int(version), 0)


def restrict_writes(writable: list[str | Path]) -> bool:
    """From now on this process and its children may write only beneath the folders ``writable``;
    False (nothing changed) where the kernel has no Landlock."""
    abi = landlock_abi()
    if abi == 0:
        return False
    libc, rights = _libc(), _write_rights(abi)
    attr = _RulesetAttr(rights)
    ruleset = libc.syscall(_CREATE_RULESET, ctypes.byref(attr), ctypes.c_size_t(ctypes.sizeof(attr)),
                           ctypes.c_uint32(0))
    if ruleset < 0:
        raise OSError(ctypes.get_errno(), "landlock_create_ruleset failed")
    try:
        for folder in writable:
            fd = os.open(folder, os.O_PATH | os.O_CLOEXEC)
            try:
                rule = _PathBeneathAttr(rights, fd)
                if libc.syscall(_ADD_RULE, ctypes.c_int(ruleset), ctypes.c_int(_RULE_PATH_BENEATH),
                                ctypes.byref(rule), ctypes.c_uint32(0)) < 0:
                    raise OSError(ctypes.get_errno(), f"landlock_add_rule failed for {folder}")
            finally:
                os.close(fd)
        if libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_NO_NEW_PRIVS) failed")
        if libc.syscall(_RESTRICT_SELF, ctypes.c_int(ruleset), ctypes.c_uint32(0)) < 0:
            raise OSError(ctypes.get_errno(), "landlock_restrict_self failed")
    finally:
        os.close(ruleset)
    return True


def limit_resources() -> None:
    """Address space, CPU time, file size and process count of this process (and its children)."""
    for limit, value in ((resource.RLIMIT_AS, MEMORY_BYTES), (resource.RLIMIT_CPU, CPU_SECONDS),
                         (resource.RLIMIT_FSIZE, FILE_BYTES), (resource.RLIMIT_NPROC, PROCESSES)):
        soft, hard = resource.getrlimit(limit)
        capped = value if hard == resource.RLIM_INFINITY else min(value, hard)
        resource.setrlimit(limit, (capped, capped))


def confine(workdir: str | Path) -> bool:
    """Everything above for the grader's child: limits, then writes beneath ``workdir`` and /dev only.
    Returns whether writes are restricted (False where the kernel has no Landlock)."""
    limit_resources()
    return restrict_writes([workdir, "/dev"])
