"""The gate check of bench_realtime: every step DIPR's ScanOdometry accepts, checked against the
plain full pipeline on the same pair; one run per group of DIPR variants that it depends on."""

from __future__ import annotations

import json
from collections import Counter

from dipr_ros.core.errors import DiprError
from dipr_ros.core.geometry import relative_rotation_error, relative_translation_error

from harness import run_job
from methods import dipr_odometry, set_threads
from realtime_variants import GATE_TOLERANCE
from sequences import decode_stamped, load_messages

# =============================================================================================
# parent side


def run_gate_checks(runner, sequences: list[dict], methods: dict, python: str) -> dict:
    """{sequence: {DIPR variant: gate check}} on the sequences marked for it; one run per group
    of gate_groups, reported under each of its variants (with `same_as`)."""
    out: dict = {}
    for seq in (s for s in sequences if s["gate"]):
        for names in gate_groups(methods):
            m = methods[names[0]]
            job = dict(m["job"], task="gate", npz=seq["npz"])
            res = run_job(
                runner,
                job,
                f"{seq['name']}: gate check of {m['label']}",
                python,
                m["threads"],
                False,
                m["env"],
            )
            for name in names:
                out.setdefault(seq["name"], {})[name] = dict(res, same_as=names[0])
    return out


def gate_groups(methods: dict) -> list[list[str]]:
    """The DIPR variants grouped by what the gate check depends on (preset, overrides,
    ScanOdometry arguments): variants that differ only in threads or environment share one."""
    groups: dict = {}
    for name, m in methods.items():
        if m["role"] == "dipr":
            key = json.dumps([m["job"][k] for k in ("preset", "overrides", "odometry")], sort_keys=True)
            groups.setdefault(key, []).append(name)
    return list(groups.values())


# =============================================================================================
# worker side


def worker_gate(job: dict) -> dict:
    """The gate check of one DIPR variant on one sequence (the preset's full pipeline as reference)."""
    from dipr_ros.core.pipeline import DiprPipeline

    set_threads(job)
    scans = [decode_stamped(m) for m in load_messages(job["npz"])]
    return gate_check(dipr_odometry(job), DiprPipeline(job["preset"]), scans)


def gate_check(odometry, reference, scans, tolerance=GATE_TOLERANCE, prior=None) -> dict:
    """Steps of `odometry` (a ScanOdometry) checked against the plain full pipeline: for every
    scan, `reference.register(scan, keyframe)` with the keyframe the odometry used. A violation
    is a step the odometry accepted that the reference rejects or places further than
    `tolerance` (m, deg) from its own transform; `missed` counts the opposite (rejected by the
    odometry, accepted by the reference). `prior(i)`, when given, is passed to the odometry's
    step of scan i as `prior=` (a motion prior from outside)."""
    keyframe, steps = None, []
    for i, (points, stamp) in enumerate(scans):
        kwargs = {} if prior is None else {"prior": prior(i)}
        try:
            update = odometry.step(points, stamp=stamp, **kwargs)
        except DiprError as exc:
            steps.append({"index": i, "accepted": False, "error": str(exc)})
            continue
        if update.result is not None:
            steps.append(check_step(i, update, reference.register(points, keyframe), tolerance))
        if update.keyframe:
            keyframe = points
    return summarize_gate(steps, tolerance)


def check_step(index: int, update, ref, tolerance) -> dict:
    """One step of the gate check: the odometry's decision against the reference result."""
    row = {
        "index": index,
        "accepted": bool(update.registered),
        "exit_stage": update.result.exit_stage,
        "reference_success": bool(ref.success),
    }
    if update.registered and ref.success:
        row["dt_m"] = relative_translation_error(update.relative, ref.transform)
        row["dr_deg"] = relative_rotation_error(update.relative, ref.transform)
    far = row.get("dt_m", 0.0) > tolerance[0] or row.get("dr_deg", 0.0) > tolerance[1]
    row["violation"] = bool(update.registered and (not ref.success or far))
    return row


def summarize_gate(steps: list[dict], tolerance) -> dict:
    """Counts of the gate check (the rows kept for the JSON)."""
    accepted = [s for s in steps if s["accepted"]]
    return {
        "steps": len(steps),
        "accepted": len(accepted),
        "violations": sum(s["violation"] for s in steps),
        "accepted_but_reference_rejected": sum(not s["reference_success"] for s in accepted),
        "accepted_but_disagreeing": sum(s["violation"] and s["reference_success"] for s in accepted),
        "missed": sum(not s["accepted"] and s.get("reference_success", False) for s in steps),
        "violation_indices": [s["index"] for s in steps if s["violation"]],
        "max_dt_m": max((s["dt_m"] for s in steps if "dt_m" in s), default=None),
        "max_dr_deg": max((s["dr_deg"] for s in steps if "dr_deg" in s), default=None),
        "exit_stages": dict(Counter(s.get("exit_stage", "error") for s in steps)),
        "tolerance_m_deg": list(tolerance),
        "rows": steps,
    }
