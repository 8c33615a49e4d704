"""What a registration did, as a status level, a message and key/value pairs (for /diagnostics,
bag outputs and logs)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # importing this module does not import torch
    from .pipeline import Result

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}
MIN_INLIERS_WARN = 30  # default: WARN below this many inliers in the kept stage
LATE_STAGE_WARN = 2  # default: WARN when more stages than this ran


@dataclass
class Diagnosis:
    """One status: level, message and ordered string values."""

    level: int
    message: str
    values: dict = field(default_factory=dict)


def diagnose(
    result: Result | None,
    *,
    error: str | None = None,
    min_inliers_warn: int = MIN_INLIERS_WARN,
    late_stage_warn: int = LATE_STAGE_WARN,
    extra: dict | None = None,
) -> Diagnosis:
    """Diagnosis of a registration result, or of an error that prevented it.

    ERROR: bad input (`error`) or a failed registration. WARN: the classifier exited late
    (stages_run > late_stage_warn) or few inliers (< min_inliers_warn). OK otherwise.
    """
    values: dict = {}
    if result is None:
        values.update({"exit_stage": "failed", "stages_run": "0"})
        values.update({k: str(v) for k, v in (extra or {}).items()})
        return Diagnosis(ERROR, f"bad input: {error}" if error else "no result", values)
    kept = next((s for s in result.stages if s.accepted), None)
    values["exit_stage"] = result.exit_stage
    values["stages_run"] = str(result.stages_run)
    values["stop_reason"] = result.stop_reason
    values["prior"] = result.prior or "none"
    for s in result.stages:
        values[f"{s.name}.sc_score"] = f"{s.score:.1f}"
        values[f"{s.name}.node_correspondences"] = str(s.num_node_correspondences)
        values[f"{s.name}.correspondences"] = str(s.num_correspondences)
        values[f"{s.name}.inliers"] = str(s.num_inliers)
        values[f"{s.name}.time_s"] = f"{s.time_s:.4f}"
    values["inliers"] = str(kept.num_inliers if kept else 0)
    for k, v in result.timings.items():
        values[f"time.{k}_s"] = f"{v:.4f}"
    for k, v in result.num_points.items():
        values[f"points.{k}"] = str(v)
    if result.acceptance is not None:
        values.update(result.acceptance.values())
    values.update({k: str(v) for k, v in (extra or {}).items()})
    if not result.success:
        return Diagnosis(ERROR, f"registration failed: {result.failure_reason}", values)
    reasons = list(result.warnings)
    if result.stages_run > late_stage_warn:
        reasons.append(f"exited late ({result.exit_stage}, {result.stages_run} stages run)")
    if kept is not None and kept.num_inliers < min_inliers_warn:
        reasons.append(f"few inliers ({kept.num_inliers} < {min_inliers_warn})")
    if reasons:
        return Diagnosis(WARN, "; ".join(reasons), values)
    return Diagnosis(OK, f"registered, exit stage {result.exit_stage}", values)
