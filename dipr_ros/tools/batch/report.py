"""The merged report of a batch: one entry per input (RR, RPE, ATE, time, failures, tries, its
error), the totals, as JSON (`report.json`) and a Markdown table (`report.md`) in --out."""

from __future__ import annotations

import json
from pathlib import Path

from ...io.output_files import write_atomic
from ..replay.outputs import json_default
from .inputs import BAG

REPORT_JSON, REPORT_MD = "report.json", "report.md"
# what a finished input's entry copies from its (merged) record
FIGURES = (
    "scans",
    "pairs",
    "registered",
    "failures",
    "pair_errors",
    "rr",
    "gt_pairs",
    "rre_median_deg",
    "rte_median_m",
    "ate_rmse_m",
    "rpe_trans_rmse_m",
    "rpe_rot_rmse_deg",
    "registration_s",
    "problems",
    "first_problem",
)


def input_entry(plan, record: dict | None, tries: int, resumed: bool, wall_s: float) -> dict:
    """The report entry of one input (`plan`: its InputPlan) from its record (a bag's task record,
    a pair set's merged one; None while it has not finished)."""
    entry = {
        "name": plan.name,
        "given": plan.input.given,
        "input": plan.input.path,
        "kind": plan.input.kind or "-",
        "status": "failed" if plan.error else "not run",
        "error": plan.error,
        "resumed": resumed,
        "tasks": len(plan.tasks),
        "tries": tries,
        "time_s": wall_s,
        "out": plan.name if record and record.get("status") != "failed" else None,
    }
    if record is not None:
        entry["status"] = record["status"]
        entry["error"] = record.get("error", "") or entry["error"]
        entry.update({k: record[k] for k in FIGURES if k in record})
    return entry


def totals(entries: list[dict], wall_s: float) -> dict:
    """The batch's totals; `parallelism` is the task time of this run over its wall time."""
    count = lambda status: sum(e["status"] == status for e in entries)
    with_rr = [e for e in entries if e.get("rr") is not None and e.get("gt_pairs", e.get("pairs"))]
    weights = [e.get("gt_pairs", e.get("pairs")) for e in with_rr]
    task_s = sum(e["time_s"] for e in entries if not e["resumed"])
    return {
        "inputs": len(entries),
        "complete": count("complete"),
        "partial": count("partial"),
        "empty": count("empty"),
        "failed": count("failed"),
        "not_run": count("not run"),
        "resumed": sum(e["resumed"] for e in entries),
        "scans": sum(e.get("scans", 0) for e in entries),
        "pairs": sum(e.get("pairs", 0) for e in entries),
        "registered": sum(e.get("registered", 0) for e in entries),
        "failures": sum(e.get("failures", 0) for e in entries),
        "rr": sum(e["rr"] * w for e, w in zip(with_rr, weights)) / sum(weights) if with_rr else None,
        "retries": sum(max(0, e["tries"] - e["tasks"]) for e in entries if not e["resumed"]),
        "task_s": task_s,
        "wall_s": wall_s,
        "parallelism": task_s / wall_s if wall_s > 0 else None,
    }


def build_report(entries: list[dict], wall_s: float, info: dict) -> dict:
    """The report: the run's settings / engine (`info`), every input, the totals."""
    return {"tool": "dipr_batch", **info, "inputs": entries, "totals": totals(entries, wall_s)}


def _f(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def markdown(report: dict) -> str:
    """The report as a Markdown table (one row per input, then the totals) and the errors."""
    head = [
        "input",
        "kind",
        "status",
        "scans",
        "pairs",
        "RR",
        "RPE m / deg",
        "ATE m",
        "time s",
        "failures",
        "tries",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in report["inputs"]:
        rpe = (
            f"{_f(e.get('rpe_trans_rmse_m'), '.3f')} / {_f(e.get('rpe_rot_rmse_deg'), '.3f')}"
            if e.get("rpe_trans_rmse_m") is not None
            else "-"
        )
        status = e["status"] + (" (resumed)" if e["resumed"] else "")
        cells = [
            f"`{e['name']}`",
            e["kind"],
            status,
            str(e["scans"]) if e["kind"] == BAG and "scans" in e else "-",
            str(e.get("pairs", "-")),
            "-" if e.get("rr") is None else f"{100 * e['rr']:.1f} %",
            rpe,
            _f(e.get("ate_rmse_m"), ".3f"),
            _f(e["time_s"], ".1f"),
            str(e.get("failures", "-")),
            str(e["tries"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    t = report["totals"]
    states = ", ".join(
        f"{t[k]} {k.replace('_', ' ')}" for k in ("complete", "partial", "empty", "failed", "not_run") if t[k]
    )
    lines.append(
        "| **total** | | "
        + " | ".join(
            [
                states + (f" ({t['resumed']} resumed)" if t["resumed"] else ""),
                str(t["scans"]),
                str(t["pairs"]),
                "-" if t["rr"] is None else f"{100 * t['rr']:.1f} %",
                "",
                "",
                f"{t['task_s']:.1f} in {t['wall_s']:.1f} wall",
                str(t["failures"]),
                f"{t['retries']} retried",
            ]
        )
        + " |"
    )
    errors = [e for e in report["inputs"] if e["error"]]
    if errors:
        lines += [""] + [f"- `{e['name']}` ({e['given']}): {e['error']}" for e in errors]
    problems = [e for e in report["inputs"] if e.get("first_problem") and not e["error"]]
    if problems:
        lines += [""] + [
            f"- `{e['name']}`: {e.get('problems', 1)} problem(s), first: {e['first_problem']}"
            for e in problems
        ]
    return "\n".join(lines) + "\n"


def write_report(out_root: Path, report: dict) -> None:
    """report.json and report.md in the output folder, each replaced in one step."""
    write_atomic(out_root / REPORT_JSON, json.dumps(report, indent=1, default=json_default))
    write_atomic(out_root / REPORT_MD, markdown(report))
