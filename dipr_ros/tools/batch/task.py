"""One task in a worker process: the same code as dipr_replay (a bag) or dipr_eval (a chunk of a
pair set), called in-process, its outputs written into a working folder of the attempt and
published when complete (markers).

`run_task` returns the task's record, small whatever the input's size (what the merged report
needs: status, counts, metrics, time, the error), never an exception for a bad input: a corrupt bag
or a missing cloud file fails this task alone, its error in the record. Only the death of the
worker process ends a task without a record; the engine then runs it again.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import time
from pathlib import Path

import torch

from ...core.errors import DiprError
from ...io.output_files import write_atomic
from ..eval import evaluate_samples
from ..replay.engine import Replay
from ..replay.outputs import json_default
from . import cpus, markers
from .inputs import BAG
from .plan import Task

ROWS_FILE = "rows.json"  # a chunk's dipr_eval rows


def run_task(task: Task, hooks: dict | None = None) -> dict:
    """Run `task` here and publish its outputs; its record. `hooks` go to the replay (a bag)."""
    root = Path(task.out_root)
    attempt = markers.next_attempt(root, task.id)
    t0 = time.perf_counter()
    record = {"task": task.id, "name": task.name, "kind": task.kind, "input": task.input, "attempt": attempt}
    record["started"] = time.time()  # the timeline of a batch (clocks of several machines may differ)
    work = markers.work_folder(root, task.id, attempt)
    s = task.settings
    with cpus.claim(s.threads, s.pin) as pinned:
        record.update(host=socket.gethostname(), pid=os.getpid(), cpus=pinned)
        try:
            record.update(_run_bag(task, work, hooks) if task.kind == BAG else _run_chunk(task, work))
        except (DiprError, OSError, ValueError) as exc:
            record.update(status="failed", error=str(exc))
        except Exception as exc:  # an input the code did not foresee still fails alone
            record.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    record["wall_s"] = time.perf_counter() - t0
    record["torch_threads"] = torch.get_num_threads()
    if record["status"] in markers.DONE_STATUSES:
        try:
            record["published"] = markers.publish(work, Path(task.final), task.fingerprint, record)
            return record
        except OSError as exc:
            record.update(status="failed", error=f"{task.final}: outputs could not be published ({exc})")
    markers.remove_quietly(work)  # a failed task leaves nothing half-written behind
    return record


def _run_bag(task: Task, work: Path, hooks: dict | None) -> dict:
    """dipr_replay of the bag into `work`; the record's figures from its summary."""
    opts = dataclasses.replace(task.settings.replay, bag=Path(task.input), out=work, progress=False)
    summary = Replay(opts, hooks, out=lambda *a, **k: None).run()
    if summary["status"] == "interrupted":  # Ctrl-C (--engine inline: the replay saw it first)
        raise KeyboardInterrupt
    if summary["status"] not in markers.DONE_STATUSES:
        raise DiprError(f"replay {summary['status']}: " + "; ".join(summary["problems"][-1:]))
    return bag_figures(summary)


def bag_figures(summary: dict) -> dict:
    """What the report shows of a replay summary."""
    c, m = summary["counts"], summary.get("metrics") or {}
    ate, rpe = m.get("ate_m") or {}, m.get("rpe") or {}
    problems = summary["problems"]
    return {
        "status": summary["status"],
        "error": "",
        "scans": c["clouds"],
        "pairs": c["pairs"],
        "registered": c["registered"],
        "failures": c["failed"] + c["cloud_errors"],
        "rr": m.get("rr"),
        "gt_pairs": m.get("pairs_with_gt", 0),
        "rre_median_deg": (m.get("rre_deg") or {}).get("median"),
        "rte_median_m": (m.get("rte_m") or {}).get("median"),
        "ate_rmse_m": ate.get("rmse"),
        "rpe_trans_rmse_m": (rpe.get("translation_m") or {}).get("rmse"),
        "rpe_rot_rmse_deg": (rpe.get("rotation_deg") or {}).get("rmse"),
        "registration_s": sum(r.get("time_s", 0.0) for r in summary["pairs"]),
        "replay_wall_s": summary["rate"]["wall_s"],
        "problems": len(problems),
        "first_problem": problems[0] if problems else "",
    }


def _samples(task: Task):
    start, stop = task.pairs
    if task.input.startswith("sim:"):
        from ...sim.samples import simulated_pairs

        _, kind, _n, *seed = task.input.split(":")
        return simulated_pairs(kind, stop, int(seed[0]) if seed else 0, start=start)
    from ...io.pairs import read_pairs

    return read_pairs(task.input, range(start, stop))


def _run_chunk(task: Task, work: Path) -> dict:
    """dipr_eval of the chunk's pairs; its rows in `work`/rows.json."""
    s = task.settings
    report = evaluate_samples(_samples(task), s.preset, s.overrides, s.repeat)
    rows = report["pairs"]
    write_atomic(work / ROWS_FILE, json.dumps(rows, default=json_default))
    return chunk_figures(rows)


def chunk_figures(rows: list[dict]) -> dict:
    """What the report shows of dipr_eval rows (a chunk, or a whole set)."""
    errors = [r for r in rows if r.get("error")]
    return {
        "status": "complete",
        "error": "",
        "pairs": len(rows),
        "registered": sum(bool(r["success"]) for r in rows),
        "failures": sum(not r["success"] for r in rows),
        "pair_errors": len(errors),
        "first_problem": f"{errors[0]['id']}: {errors[0]['error']}" if errors else "",
        "registration_s": sum(r["time_s"] or 0.0 for r in rows),
    }
