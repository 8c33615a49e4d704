"""Scores of registered pairs by the project's success rules, and their summaries."""

from __future__ import annotations

import numpy as np

RGBD_RULE = ("3DMatch", "3DLoMatch")  # benchmarks scored by RMSE over the GT overlap


def percentile(values, q: float):
    """q-th percentile of the finite values, None when there are none."""
    v = [float(x) for x in values if x is not None and np.isfinite(x)]
    return float(np.percentile(v, q)) if v else None


def ratio(a, b):
    """a / b, None when either is missing."""
    return a / b if a is not None and b else None


def score_rows(samples, rows: list[dict]) -> list[dict]:
    """Per pair: the project's metrics (evaluate) of the worker's transform plus its time."""
    from dipr_ros.core.evaluation import evaluate

    out = []
    for s, r in zip(samples, rows):
        rgbd = s.benchmark in RGBD_RULE
        m = evaluate(
            np.asarray(r["T"]),
            s.T_target_source,
            s.benchmark,
            s.source.astype(np.float64) if rgbd else None,
            s.target.astype(np.float64) if rgbd else None,
            registered=r["registered"],
        )
        row = {
            "id": r["id"],
            "rre_deg": m["rre_deg"],
            "rte_m": m["rte_m"],
            "rmse_m": m["rmse_m"],
            "success": m["success"],
            "registered": r["registered"],
            "time_s": r["time_s"],
            "info": r.get("info", {}),
        }
        if s.overlap is not None:
            row["overlap"] = float(s.overlap)
        if r.get("error"):
            row["error"] = r["error"]
        out.append(row)
    return out


def summarize(rows: list[dict]) -> dict:
    """RR, median / p90 RRE, RTE (over all pairs), RMSE, time; RR by overlap when known."""
    if not rows:
        return {"n": 0}
    col = lambda k: [r[k] for r in rows]
    out = {
        "n": len(rows),
        "rr": float(np.mean(col("success"))),
        "rre_median_deg": percentile(col("rre_deg"), 50),
        "rre_p90_deg": percentile(col("rre_deg"), 90),
        "rte_median_m": percentile(col("rte_m"), 50),
        "rte_p90_m": percentile(col("rte_m"), 90),
        "rmse_median_m": percentile(col("rmse_m"), 50),
        "time_median_s": percentile(col("time_s"), 50),
        "time_p90_s": percentile(col("time_s"), 90),
        "errors": sum(1 for r in rows if r.get("error")),
    }
    ov = [r for r in rows if r.get("overlap") is not None]
    if ov:
        lo = [r["success"] for r in ov if r["overlap"] < 0.3]
        hi = [r["success"] for r in ov if r["overlap"] >= 0.3]
        out["rr_overlap_below_30"] = float(np.mean(lo)) if lo else None
        out["rr_overlap_30_up"] = float(np.mean(hi)) if hi else None
    stages = [r["info"].get("stages_run") for r in rows if r["info"].get("stages_run") is not None]
    if stages:
        out["mean_stages_run"] = float(np.mean(stages))
    return out


def identity_reference(samples) -> dict:
    """RR of not registering at all (T = identity): how easy the success rule is on a set."""
    rows = [dict(id=s.id, T=np.eye(4).tolist(), registered=True, time_s=0.0) for s in samples]
    return summarize(score_rows(samples, rows))
