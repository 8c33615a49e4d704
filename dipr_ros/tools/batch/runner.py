"""The batch driver, engine-free: inputs expanded and planned, complete outputs skipped
(--resume), the other tasks kept in flight on an `Engine` as many at a time as it has slots, the
largest input first,
pair sets merged as their last chunk finishes, progress on stderr and the merged report at the
end, whatever stops the run (Ctrl-C included).

What the driver holds per task is its plan entry and, once finished, its record (a few hundred
bytes); the data a task reads and writes goes between the worker and the file system, never
through the driver.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ... import __version__
from ...core.errors import DiprError
from ...io.output_files import OutputFolder
from . import markers
from .engine import Engine
from .inputs import PAIRS, expand
from .plan import Settings, plan
from .progress import BatchProgress
from .report import REPORT_JSON, build_report, input_entry, write_report
from .sets import done_set, merge_set
from .task import run_task

try:
    import fcntl
except ImportError:
    fcntl = None

LOCK = ".lock"


@dataclass
class BatchOptions:
    """What a batch runs (the command line)."""

    names: list  # paths, globs, list files, sim: specs
    out: Path
    settings: Settings
    chunk_size: int = 10
    resume: bool = False
    overwrite: bool = False
    progress: bool = True
    base: Path | None = None  # relative names are relative to this folder (default the cwd)


@contextlib.contextmanager
def _locked(out: Path):
    """Hold the output folder for this run (a second dipr_batch on the same --out is refused)."""
    OutputFolder(out).create()
    if fcntl is None:
        yield
        return
    fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise DiprError(f"--out {out}: another dipr_batch is writing there") from None
        yield
    finally:
        os.close(fd)


def _check_out(out: Path, plans: list, opts: BatchOptions) -> None:
    """DiprError when --out holds a batch already and neither --resume nor --overwrite says what to
    do with it."""
    if opts.resume or opts.overwrite:
        return
    taken = [p.name for p in plans if (out / p.name).exists()]
    if (out / REPORT_JSON).exists() or taken:
        what = (
            f"outputs of {', '.join(taken[:3])}{' ...' if len(taken) > 3 else ''}" if taken else REPORT_JSON
        )
        raise DiprError(
            f"--out {out} holds a batch already ({what}); pass --resume to keep what is complete "
            f"and run the rest, --overwrite to run everything again, or choose another folder"
        )


def run_batch(
    opts: BatchOptions,
    engine_factory: Callable[[], Engine],
    fn: Callable = run_task,
    say: Callable[[str], None] | None = None,
) -> dict:
    """Run the batch; the report (also in --out/report.json and report.md). `fn` runs one task on
    a worker (run_task; a test may wrap it)."""
    say = say or (lambda text: print(f"dipr_batch: {text}", file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    out = Path(opts.out).resolve()
    expansion = expand(opts.names, opts.base)
    for note in expansion.notes:
        say(note)
    if not expansion.inputs:
        raise DiprError("no inputs: the names given stand for no bag and no pair set")
    plans = plan(expansion.inputs, opts.settings, out, opts.chunk_size)
    with _locked(out):
        _check_out(out, plans, opts)
        markers.remove_quietly(out / markers.TMP)  # what attempts of an earlier run left
        if opts.overwrite:
            for p in plans:
                markers.remove_quietly(out / p.name)
        run = _Run(opts, plans, out, fn, say)
        try:
            run.resume()
            if run.todo:
                engine = engine_factory()
                run.info.update(engine.info())
                for w in getattr(engine, "warnings", []):
                    say(w)
                try:
                    run.loop(engine)
                finally:
                    engine.close()
            run.status = "complete"
        except KeyboardInterrupt:
            run.status = "interrupted"
            raise
        except BaseException as exc:  # the engine did not start, an output could not be written, ...
            run.status = f"failed: {exc}"
            raise
        finally:
            report = run.report(time.perf_counter() - t0)
            write_report(out, report)
            if run.status == "complete":
                markers.remove_quietly(out / markers.TMP)
    return report


class _Run:
    """The state of one run: the plans, the records of finished tasks, what is still to do."""

    def __init__(self, opts: BatchOptions, plans: list, out: Path, fn: Callable, say: Callable):
        self.opts, self.plans, self.out, self.fn, self.say = opts, plans, out, fn, say
        self.records: dict = {}  # task id -> record
        self.resumed: set = set()  # task ids complete from an earlier run
        self.set_records: dict = {}  # pair set name -> merged record
        self.todo: list = []
        self.status = "running"
        self.info = {
            "version": __version__,
            "out": str(out),
            "settings": {
                "chunk_size": opts.chunk_size,
                "threads": opts.settings.threads,
                "resume": opts.resume,
            },
            "engine": None,
        }
        self.progress = BatchProgress({p.name: len(p.tasks) for p in plans}, enabled=opts.progress)

    def resume(self) -> None:
        """Records of the outputs complete from an earlier run (with --resume); the rest to do."""
        for p in self.plans:
            if p.error:
                self.progress.skip(p.name, failed=True)
                self.say(f"{p.name}: failed: {p.error}")
                continue
            whole = done_set(p) if self.opts.resume and p.input.kind == PAIRS else None
            for t in p.tasks:
                rec = markers.read_done(Path(t.final), t.fingerprint) if self.opts.resume else None
                if rec is not None:
                    self.records[t.id] = rec
                    self.resumed.add(t.id)
                else:
                    self.todo.append(t)
            if whole is not None and all(t.id in self.records for t in p.tasks):
                self.set_records[p.name] = whole
            elif p.input.kind == PAIRS and all(t.id in self.records for t in p.tasks):
                self.set_records[p.name] = merge_set(p, self.records)  # chunks done, never merged
            if all(t.id in self.records for t in p.tasks):
                self.progress.skip(p.name)
        if self.resumed:
            self.say(
                f"--resume: {len(self.resumed)} task(s) complete from an earlier run, {len(self.todo)} to run"
            )
        for t in self.todo:
            self.progress.add_weight(t.weight)

    def loop(self, engine: Engine) -> None:
        """Keep the engine's slots busy until every task has finished, the largest first (the batch
        cannot end before its longest bag: started last, it would end alone)."""
        queue = sorted(self.todo, key=lambda t: -t.weight)
        flying: dict = {}  # handle -> task
        by_name = {p.name: p for p in self.plans}
        while queue or flying:
            slots = engine.slots()
            while queue and len(flying) < slots:
                t = queue.pop(0)
                flying[engine.submit(self.fn, t)] = t
                self.progress.started(t.name)
            for handle, record, exc in engine.wait(list(flying), timeout=self.progress.interval):
                t = flying.pop(handle)
                if record is None:
                    record = self._lost(t, exc)
                self._finished(t, record, by_name[t.name])
            self.progress.tick()

    def _lost(self, t, exc: BaseException) -> dict:
        """The record of a task the engine gave up on (its worker died every time it ran)."""
        tries = len(list((self.out / markers.TMP / markers.ATTEMPTS).glob(f"{markers.safe_name(t.id)}.*")))
        return {
            "task": t.id,
            "name": t.name,
            "kind": t.kind,
            "input": t.input,
            "status": "failed",
            "error": f"the task ended without a result after {tries} attempt(s): {type(exc).__name__}: {exc}",
            "attempt": tries,
            "wall_s": 0.0,
        }

    def _finished(self, t, record: dict, p) -> None:
        self.records[t.id] = record
        failed = record["status"] == "failed"
        note = f"{t.id}: {record['status']}" + (
            f": {record['error']}"
            if failed
            else f" ({record.get('wall_s', 0.0):.1f} s, try {record.get('attempt', 1)})"
        )
        if failed:
            self.say(f"{t.id}: failed: {record['error']}")
        self.progress.finished(t.name, t.weight, failed, note)
        if p.input.kind == PAIRS and all(x.id in self.records for x in p.tasks):
            self.set_records[p.name] = merge_set(p, self.records)

    def report(self, wall_s: float) -> dict:
        entries = []
        for p in self.plans:
            recs = [self.records.get(t.id) for t in p.tasks]
            done = [r for r in recs if r is not None]
            record = self.set_records.get(p.name) if p.input.kind == PAIRS else (done[0] if done else None)
            if record is None and done and any(r["status"] == "failed" for r in done):
                record = next(r for r in done if r["status"] == "failed")
            resumed = bool(p.tasks) and all(t.id in self.resumed for t in p.tasks)
            tries = sum(r.get("attempt", 1) for r in done)
            wall = sum(r.get("wall_s", 0.0) for r in done if r.get("task") not in self.resumed)
            entry = input_entry(p, record, tries, resumed, wall if not resumed else record.get("wall_s", 0.0))
            if record is None and p.tasks and self.status != "complete":
                entry["status"] = "interrupted" if self.status == "interrupted" else "not run"
            entries.append(entry)
        info = dict(self.info, status=self.status)
        return build_report(entries, wall_s, info)
