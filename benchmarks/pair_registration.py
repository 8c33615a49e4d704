"""Pair registration in bench_compare: every method on every pair set, one worker process per
method and set, scored by the project's rules and compared with DIPR (fpfh)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from dipr_ros.io.reporting import rss_mib

from checkpoints import checkpoint_info
from harness import JobRunner
from methods import library_versions, make_adapter, set_threads, timed_call
from pair_sets import load_pairs_npz
from scoring import score_rows, summarize

BASE_METHOD = "dipr_fpfh"
PAIR_METHODS = ("dipr_fpfh", "dipr_learned", "small_gicp", "kiss_icp", "o3d_ransac", "o3d_ransac_icp")
# the module each anchor needs (probed in a subprocess: an import may fail on a missing system lib)
ANCHOR_MODULES = {
    "small_gicp": "small_gicp",
    "kiss_icp": "kiss_icp",
    "o3d_ransac": "open3d",
    "o3d_ransac_icp": "open3d",
}


# =============================================================================================
# parent side


def probe_anchors(runner: JobRunner, wanted: list[str], notes: list[str]) -> set:
    """The anchor methods whose module imports in this interpreter."""
    mods = sorted({ANCHOR_MODULES[m] for m in wanted})
    if not mods:
        return set()
    res = runner({"task": "probe", "method": "probe", "modules": mods}, "probe anchor imports")
    status = res.get("modules", {m: res.get("error", "probe failed") for m in mods})
    ok = set()
    for m in wanted:
        if status.get(ANCHOR_MODULES[m]) == "ok":
            ok.add(m)
        else:
            notes.append(
                f"{m} skipped: {ANCHOR_MODULES[m]} does not import in {sys.executable} "
                f"({status.get(ANCHOR_MODULES[m])}); `make bench` sets up .venv-anchors"
            )
    return ok


def run_pairs(
    runner: JobRunner,
    methods: list[str],
    datasets: list[dict],
    sets: dict,
    checkpoints: list[dict],
    seed: int,
    notes: list[str],
) -> dict:
    """{dataset: {method: {'summary', 'pairs', 'peak_rss_mib', ...}}} for every method / set."""
    results: dict = {}
    for ds in datasets:
        results[ds["name"]] = {}
        for m in methods:
            job = pair_job(m, ds, checkpoints, seed)
            if isinstance(job, str):
                notes.append(f"{m} on {ds['name']} skipped: {job}")
                continue
            res = runner(job, f"{m} on {ds['name']} ({ds['n']} pairs)")
            if "error" in res:
                notes.append(f"{m} on {ds['name']} failed: {res['error']}")
                continue
            rows = score_rows(sets[ds["name"]], res["rows"])
            results[ds["name"]][m] = {
                "summary": summarize(rows),
                "pairs": rows,
                "peak_rss_mib": res["peak_rss_mib"],
                "baseline_rss_mib": res["baseline_rss_mib"],
                "versions": res["versions"],
                "worker_wall_s": res["wall_s"],
                "checkpoint": job.get("checkpoint"),
            }
    add_time_ratios(results)
    return results


def pair_job(method: str, ds: dict, checkpoints: list[dict], seed: int):
    """The worker job of `method` on dataset `ds`, or a reason string why it cannot run there."""
    job = {
        "task": "pairs",
        "method": method,
        "npz": ds["npz"],
        "preset": ds["preset"],
        "params": ds["params"],
        "seed": seed,
    }
    if method == "dipr_learned":
        fit = [c for c in checkpoints if np.isclose(c["voxel"], ds["voxel"])]
        if not fit:
            return f"no checkpoint for voxel {ds['voxel']} m"
        job["overrides"] = checkpoint_info(Path(fit[0]["path"]), ds["preset"])["overrides"]
        job["checkpoint"] = fit[0]["path"]
    return job


def add_time_ratios(results: dict) -> None:
    """time_ratio_vs_dipr_fpfh: each method's median time over DIPR (fpfh)'s on the same set."""
    for methods in results.values():
        base = methods.get(BASE_METHOD, {}).get("summary", {}).get("time_median_s")
        for m in methods.values():
            t = m.get("summary", {}).get("time_median_s")
            m.setdefault("summary", {})["time_ratio_vs_dipr_fpfh"] = (t / base) if t and base else None


def pooled_by_kind(results: dict, datasets: list[dict]) -> dict:
    """Per kind (lidar / rgbd) and method: RR and median time over all pairs of that kind."""
    kinds = {d["name"]: d["kind"] for d in datasets}
    pooled: dict = {}
    for ds, methods in results.items():
        for m, r in methods.items():
            pooled.setdefault(kinds[ds], {}).setdefault(m, []).extend(r.get("pairs", []))
    return {k: {m: summarize(rows) for m, rows in ms.items()} for k, ms in pooled.items()}


# =============================================================================================
# worker side


def worker_pairs(job: dict) -> dict:
    """Register every pair of one dataset with one method (first pair once, untimed, as warm-up)."""
    set_threads(job)
    run = make_adapter(job)
    pairs = load_pairs_npz(job["npz"])
    base = rss_mib()
    if pairs and job.get("warmup", True):
        timed_call(run, pairs[0][1], pairs[0][2])
    rows = [dict(id=pid, **timed_call(run, s, t)) for pid, s, t in pairs]
    return {"rows": rows, "baseline_rss_mib": base, "versions": library_versions(job["method"])}


def worker_probe(job: dict) -> dict:
    """Which anchor modules import here (an import error is reported, not raised)."""
    out = {}
    for mod in job["modules"]:
        try:
            __import__(mod)
            out[mod] = "ok"
        except Exception as exc:  # ImportError, OSError (missing .so), ...
            out[mod] = f"{type(exc).__name__}: {exc}"
    return {"modules": out}
