"""Pair mode in bench_realtime: the KITTI 00 pair registered again and again against the same
target, with the target prepared per call or once (PAIR_RUNNERS), quiet and beside the CPU hog."""

from __future__ import annotations

import time
from pathlib import Path

from harness import conditions, run_job
from methods import library_versions, set_threads, threads_in_use, timed_call
from realtime_variants import DIPR_PRESET, KITTI_PAIR, PAIR_VARIANTS
from scoring import score_rows, summarize

# =============================================================================================
# parent side


def run_pair_mode(
    runner, data: Path, variants: list[str], repeat: int, python: str, hog: bool, notes: list[str]
) -> dict:
    """{variant: {condition: summary}} of the KITTI 00 pair against the same target."""
    from dipr_ros.tools.datasets import read_pairs

    path = data / KITTI_PAIR / "pairs.json"
    if not variants:
        return {}
    if not path.is_file():
        notes.append(f"pair mode skipped: {path} not found")
        return {}
    sample = read_pairs(path)[0]
    out: dict = {}
    for name in variants:
        v = PAIR_VARIANTS[name]
        job = {
            "task": "pair",
            "method": "dipr_pair",
            "pairs_json": str(path),
            "preset": DIPR_PRESET,
            "overrides": v["overrides"],
            "runner": v["runner"],
            "repeat": repeat,
        }
        out[name] = {
            c: summarize_pair(
                run_job(runner, job, f"pair mode: {v['label']} x{repeat}", python, v["threads"], c == "hog"),
                sample,
            )
            for c in conditions(hog)
        }
    return out


def summarize_pair(res: dict, sample) -> dict:
    """Pair-mode rows scored (the rules of scoring.score_rows) and summarized."""
    if "error" in res:
        return {"error": res["error"], "hog": res.get("hog")}
    rows = score_rows([sample] * len(res["rows"]), res["rows"])
    return {
        "summary": summarize(rows),
        "rows": rows,
        "setup_s": res["setup_s"],
        "hog": res["hog"],
        "loadavg_before": res["loadavg_before"],
        "loadavg_after": res["loadavg_after"],
        "threads_in_use": res["threads_in_use"],
    }


# =============================================================================================
# worker side


def worker_pair(job: dict) -> dict:
    """One pair registered `repeat` times against the same target (after one untimed warm-up)."""
    from dipr_ros.core.pipeline import DiprPipeline
    from dipr_ros.tools.datasets import read_pairs

    set_threads(job)
    sample = read_pairs(job["pairs_json"])[0]
    pipe = DiprPipeline(job["preset"], job.get("overrides") or None)
    t0 = time.perf_counter()
    register = PAIR_RUNNERS[job["runner"]](pipe, sample.target)
    setup_s = time.perf_counter() - t0

    def run(source, _target):
        r = register(source)
        return r.transform, r.success, {"exit_stage": r.exit_stage}

    timed_call(run, sample.source, sample.target)
    rows = [
        dict(id=f"{sample.id}#{k}", **timed_call(run, sample.source, sample.target))
        for k in range(job["repeat"])
    ]
    return {
        "rows": rows,
        "setup_s": setup_s,
        "versions": library_versions("dipr"),
        "threads_in_use": threads_in_use(),
    }


def register_runner(pipeline, target):
    """Every call registers against the raw target (prepared again each time)."""
    return lambda source: pipeline.register(source, target)


def cached_target_runner(pipeline, target):
    """The target prepared once (pyramid, descriptors, nodes), every source registered into it."""
    prepared = pipeline.prepare(target, "target")
    return lambda source: pipeline.register(source, prepared)


# pair-mode runners: name -> factory(pipeline, target) -> register(source) -> Result. The factory
# runs once per variant, untimed (its time is reported as setup_s).
PAIR_RUNNERS = {"register": register_runner, "cached_target": cached_target_runner}
