"""A pair set's chunks merged into its dipr_eval report (`<name>/eval.json`: the rows of every
pair in order and the per-dataset summary, as `dipr_eval --json` writes it), and its record."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...io.output_files import write_atomic
from ..eval import summarize
from ..replay.outputs import json_default
from . import markers
from .plan import EVAL_FILE, InputPlan
from .task import ROWS_FILE, chunk_figures


def merge_set(plan: InputPlan, records: dict) -> dict:
    """The record of a pair set whose chunks have all finished (`records`: task id -> record);
    when every chunk is done, eval.json and the set's done marker are written (the marker last).
    A failed chunk fails the set (its error kept); the chunks that are done stay done."""
    failed = [records[t.id] for t in plan.tasks if records[t.id]["status"] == "failed"]
    wall = sum(records[t.id].get("wall_s", 0.0) for t in plan.tasks)
    if failed:
        first = failed[0]
        error = f"{len(failed)} of {len(plan.tasks)} chunk(s) failed; {first['task']}: {first['error']}"
        return {"status": "failed", "error": error, "wall_s": wall}
    folder = Path(plan.tasks[0].out_root) / plan.name
    rows = []
    for t in plan.tasks:
        rows += json.loads((Path(t.final) / ROWS_FILE).read_text())
    report = {"pairs": rows, "summary": summarize(rows)}
    write_atomic(folder / EVAL_FILE, json.dumps(report, indent=1, default=json_default))
    record = set_figures(rows, report["summary"])
    record["wall_s"] = wall
    markers.write_done(folder, plan.fingerprint, record)
    return record


def set_figures(rows: list[dict], summary: dict) -> dict:
    """The report's figures of a whole set: the chunk figures plus RR and median RRE / RTE over
    its pairs (one dataset: the summary's; several, pooled)."""
    out = chunk_figures(rows)
    est = [r for r in rows if r["rre_deg"] is not None]
    out.update(
        rr=float(np.mean([r["success"] for r in rows])) if rows else None,
        gt_pairs=len(rows),
        rre_median_deg=float(np.median([r["rre_deg"] for r in est])) if est else None,
        rte_median_m=float(np.median([r["rte_m"] for r in est])) if est else None,
        datasets=sorted(summary),
    )
    return out


def done_set(plan: InputPlan) -> dict | None:
    """The record of a pair set complete from an earlier run (its eval.json is there whole)."""
    return (
        markers.read_done(Path(plan.tasks[0].out_root) / plan.name, plan.fingerprint) if plan.tasks else None
    )
