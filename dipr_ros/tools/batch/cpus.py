"""Threads and CPUs of a task: the thread environment of a worker process, and the CPUs a task
is pinned to while it runs.

The core is single-threaded by design (`pipeline.threads`, default 1), so a worker runs one task
at a time with one thread, and each running task holds CPUs of its own: `claim(n)` takes n CPUs
of the machine that no other task holds (an exclusive lock file per CPU, in a folder every
process of the machine shares; the kernel drops a dead process's locks, so a killed worker leaks
nothing) and pins the calling thread, and the threads it starts, to them. Where every CPU is taken
(more tasks than CPUs on the machine) or pinning is not possible, the task runs unpinned.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

try:
    import fcntl
except ImportError:  # not on Linux / macOS: no pinning
    fcntl = None

THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")
# where the CPUs' lock files are (one folder per machine; the variable gives a run its own)
LOCK_DIR_VARIABLE = "DIPR_BATCH_CPU_LOCKS"

# the CPUs this process may use, as it started (a pinned thread sees only its own)
_ORIGINAL: list = []


def thread_env(threads: int) -> dict:
    """The environment of a worker process whose tasks use `threads` threads (set before torch
    and numba load: their pools size themselves from it)."""
    return {k: str(max(1, int(threads))) for k in THREAD_VARIABLES}


def worker_env(threads: int) -> dict:
    """The environment a worker process gets: its thread counts and, when set here, the folder of
    the CPUs' lock files (a worker forked from a server process would not see a later change)."""
    env = thread_env(threads)
    if os.environ.get(LOCK_DIR_VARIABLE):
        env[LOCK_DIR_VARIABLE] = os.environ[LOCK_DIR_VARIABLE]
    return env


def machine_cpus() -> list[int]:
    """The CPUs this process may run on (as it started, before any pinning)."""
    if not _ORIGINAL:
        try:
            _ORIGINAL.extend(sorted(os.sched_getaffinity(0)))
        except (AttributeError, OSError):
            _ORIGINAL.extend(range(os.cpu_count() or 1))
    return list(_ORIGINAL)


def lock_dir() -> Path:
    """The folder of the CPUs' lock files: $DIPR_BATCH_CPU_LOCKS, else dipr_batch_cpus in the
    temporary folder (shared by every dipr_batch task of the machine)."""
    return Path(os.environ.get(LOCK_DIR_VARIABLE) or Path(tempfile.gettempdir()) / "dipr_batch_cpus")


def _try_lock(cpu: int):
    """The open descriptor holding CPU `cpu`'s lock, or None when another task holds it."""
    try:
        folder = lock_dir()
        folder.mkdir(mode=0o777, exist_ok=True)
        fd = os.open(folder / f"cpu{cpu}.lock", os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


@contextlib.contextmanager
def claim(n: int, pin: bool = True):
    """Hold `n` free CPUs of this machine and pin the calling thread to them while the block
    runs; yields the CPUs (an empty list when it runs unpinned)."""
    held: list[tuple[int, int]] = []
    pinned = False
    if pin and fcntl is not None and hasattr(os, "sched_setaffinity"):
        for cpu in machine_cpus():
            if len(held) == n:
                break
            fd = _try_lock(cpu)
            if fd is not None:
                held.append((cpu, fd))
        if len(held) == n:
            try:
                os.sched_setaffinity(0, [c for c, _ in held])
                pinned = True
            except OSError:
                pass
    try:
        yield [c for c, _ in held] if pinned else []
    finally:
        if pinned:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, machine_cpus())
        for _, fd in held:
            os.close(fd)  # releases the lock
