"""Small output helpers of the command-line tools, the training loop and the benchmarks: JSON
files, the process's memory, a progress bar."""

from __future__ import annotations

import json
import math
import resource
import sys
import time
from pathlib import Path


def write_json(path: str | Path, data, announce: bool = True) -> Path:
    """Write `data` as indented JSON (creating parent folders, replacing the file in one step,
    never through a link; OutputError naming it when that fails) and say where."""
    # imported here: benchmark workers import this module and must not load torch with it
    from .output_files import OutputFolder, write_atomic

    path = Path(path)
    OutputFolder(path.parent).create()
    write_atomic(path, json.dumps(data, indent=1))
    if announce:
        print(f"wrote {path}")
    return path


def rss_mib(peak: bool = False) -> float:
    """Resident set size of this process (MiB) from /proc/self/status: VmRSS now, or with `peak`
    VmHWM, the peak so far. Not ru_maxrss: on Linux that survives fork + exec (the kernel keeps
    the larger of the old and the new address space's peak), so a worker started by a 270 MiB
    parent reports at least 270 MiB. Where /proc is missing: 0, or ru_maxrss for the peak."""
    key = "VmHWM:" if peak else "VmRSS:"
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0 if peak else 0.0


class Progress:
    """A one-line progress bar with rate and ETA on a stream (redrawn at most 10 times a second)."""

    def __init__(
        self, total: int, stream=None, enabled: bool | None = None, width: int = 28, unit: str = "scans"
    ):
        self.stream = stream or sys.stderr
        self.enabled = (
            (self.stream.isatty() if hasattr(self.stream, "isatty") else False)
            if enabled is None
            else enabled
        )
        self.total, self.width, self.unit = max(int(total), 0), width, unit
        self.t0 = time.perf_counter()
        self._last = 0.0
        self.count = 0

    def line(self, count: int, note: str = "") -> str:
        elapsed = time.perf_counter() - self.t0
        rate = count / elapsed if elapsed > 0 else 0.0
        if self.total:
            frac = min(count / self.total, 1.0)
            bar = "#" * int(round(frac * self.width))
            eta = (self.total - count) / rate if rate > 0 and count < self.total else 0.0
            head = f"[{bar:<{self.width}s}] {count}/{self.total} {self.unit}"
        else:
            eta, head = float("nan"), f"{count} {self.unit}"
        eta_s = (
            "--:--"
            if not math.isfinite(eta)
            else time.strftime("%M:%S", time.gmtime(eta))
            if eta < 3600
            else time.strftime("%H:%M:%S", time.gmtime(eta))
        )
        return f"{head}  {rate:5.2f}/s  ETA {eta_s}" + (f"  {note}" if note else "")

    def update(self, count: int, note: str = "", force: bool = False) -> None:
        self.count = count
        now = time.perf_counter()
        if not self.enabled or (not force and now - self._last < 0.1):
            return
        self._last = now
        self.stream.write("\r" + self.line(count, note) + "\033[K")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.update(self.count, force=True)
            self.stream.write("\n")
            self.stream.flush()
