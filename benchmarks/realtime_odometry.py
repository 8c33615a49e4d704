"""Odometry runs of bench_realtime: every method over every sequence, quiet and beside the CPU
hog, in a fresh worker process each; per-frame times, accuracy against the reference poses, the
jump frames, and the ratios to the quiet run and to KISS-ICP."""

from __future__ import annotations

import time
from collections import Counter

import numpy as np

from dipr_ros.core.evaluation import evaluate
from dipr_ros.core.geometry import inverse_transform
from dipr_ros.io.reporting import rss_mib
from dipr_ros.io.trajectory import relative_to_first

from harness import conditions, run_job
from methods import anchor_params, library_versions, odometry_stepper, set_threads, threads_in_use
from odometry import odometry_metrics
from realtime_variants import ANCHOR_THREADS, ANCHORS, DIPR_PRESET, DIPR_VARIANTS, ROUNDS_MAX_FRAMES
from scoring import percentile, ratio
from sequences import decode_stamped, load_messages

# =============================================================================================
# the plan


def method_table(variants: list[str], anchors: list[str], warmup_frames: int) -> dict:
    """name -> (label, role, job fields, threads, env) of every method of the run."""
    out = {}
    for v in variants:
        d = DIPR_VARIANTS[v]
        out[v] = {
            "label": d["label"],
            "role": "dipr",
            "threads": d["threads"],
            "env": d.get("env") or {},
            "job": {
                "method": "dipr_fpfh",
                "variant": v,
                "preset": DIPR_PRESET,
                "overrides": d["overrides"],
                "odometry": d["odometry"],
                "warmup_frames": warmup_frames,
            },
        }
    from dipr_ros.core.config import load_config

    params = anchor_params("lidar", load_config(DIPR_PRESET).icp.max_correspondence_distance)
    for a in anchors:
        out[a] = {
            "label": ANCHORS[a]["label"],
            "role": ANCHORS[a]["module"],
            "threads": ANCHOR_THREADS,
            "env": {},
            "job": {
                "method": a,
                "warmup_frames": warmup_frames,
                "params": {k: params[k] for k in ("voxel", "icp_distance", "gicp_iterations")},
            },
        }
    return out


def run_odometry(
    runner, sequences: list[dict], methods: dict, pythons: dict, hog: bool, rounds: int = 1
) -> dict:
    """{sequence: {method: {condition: scored run}}}: each method quiet then with the hog, one
    after the other on the same messages; a sequence of at most ROUNDS_MAX_FRAMES frames `rounds`
    times over, every method once per round, its times pooled."""
    out: dict = {}
    for seq in sequences:
        n = rounds if seq["frames"] <= ROUNDS_MAX_FRAMES else 1
        runs: dict = {name: {} for name in methods}
        for r in range(n):
            for name, m in methods.items():
                for cond in conditions(hog and seq["hog"]):
                    job = dict(m["job"], task="sequence", npz=seq["npz"])
                    label = f"{seq['name']}: {m['label']} ({seq['frames']} frames)"
                    res = run_job(
                        runner,
                        job,
                        label + (f", round {r + 1} of {n}" if n > 1 else ""),
                        pythons[m["role"]],
                        m["threads"],
                        cond == "hog",
                        m["env"],
                    )
                    runs[name].setdefault(cond, []).append(res)
        out[seq["name"]] = {
            name: {cond: score_run(pooled(results), seq) for cond, results in by_cond.items()}
            for name, by_cond in runs.items()
        }
    add_ratios(out)
    return out


def pooled(results: list[dict]) -> dict:
    """One run of several rounds: the first round's poses and outcomes (deterministic), the
    frame times of every round (each round's initialising first frame left out but the first's)."""
    first = results[0]
    if len(results) == 1 or any("error" in r for r in results):
        return next((r for r in results if "error" in r), first)
    out = dict(first)
    for key in ("frame_s", "step_s", "decode_s"):
        out[key] = first[key] + [t for r in results[1:] for t in r[key][1:]]
    out["loadavg_after"] = results[-1]["loadavg_after"]
    out["peak_rss_mib"] = max(r["peak_rss_mib"] for r in results)
    out["round_frame_medians_s"] = [percentile(r["frame_s"][1:], 50) for r in results]
    return out


# =============================================================================================
# scoring


def score_run(res: dict, seq: dict) -> dict:
    """What the report keeps of one method's run over a sequence."""
    if "error" in res:
        return {"error": res["error"], "hog": res.get("hog")}
    return {
        "timing": timing(res),
        "accuracy": accuracy(res, seq),
        "frames": frame_rows(res),
        "peak_rss_mib": res["peak_rss_mib"],
        "threads_in_use": res["threads_in_use"],
        "versions": res["versions"],
        "hog": res["hog"],
    }


def timing(res: dict) -> dict:
    """Per-frame time statistics (the first frame only initialises and is left out)."""
    frames, steps = res["frame_s"][1:], res["step_s"][1:]
    return {
        "frames": len(frames),
        "frame_median_s": percentile(frames, 50),
        "frame_p90_s": percentile(frames, 90),
        "frame_max_s": max(frames, default=None),
        "step_median_s": percentile(steps, 50),
        "decode_median_s": percentile(res["decode_s"], 50),
        "loadavg_before": res["loadavg_before"],
        "loadavg_after": res["loadavg_after"],
        "rounds": len(res.get("round_frame_medians_s", [None])),
        "round_frame_medians_s": res.get("round_frame_medians_s"),
    }


def accuracy(res: dict, seq: dict) -> dict:
    """Drift, ATE, RPE, the gap steps (odometry.odometry_metrics) and the steps registered,
    over the frames that are not jumps; the jumps' own outcomes."""
    est = on_so3(res["poses"])
    jump_slots = {j["slot"] for j in seq["jumps"]}
    keep = [f for f, s in enumerate(seq["slots"]) if s not in jump_slots]
    reg = [res["registered"][f] for f in keep]
    scored = {
        "poses": est[keep].tolist(),
        "times_s": [res["frame_s"][f] for f in keep],
        "registered": reg,
        "peak_rss_mib": res["peak_rss_mib"],
        "baseline_rss_mib": res["baseline_rss_mib"],
        "versions": res["versions"],
    }
    drive = {"poses": seq["slot_poses"], "kept": [seq["slots"][f] for f in keep], "gaps": seq["gaps"]}
    out = odometry_metrics(scored, drive)
    gt = relative_to_first(seq["slot_poses"][drive["kept"]])
    out.update(step_metrics(est[keep], gt, reg))
    out["jumps"] = jump_outcomes(est, seq, res["registered"])
    out["exit_stages"] = dict(Counter(i.get("exit_stage") for i in res["info"] if i.get("exit_stage")))
    return out


def on_so3(poses) -> np.ndarray:
    """Poses with their rotation blocks projected onto the nearest rotation. DIPR's come from
    float32 arithmetic, orthonormal to ~1e-7 only: every method is scored on proper rotations."""
    from scipy.spatial.transform import Rotation

    out = np.array(poses, dtype=np.float64)
    out[:, :3, :3] = Rotation.from_matrix(out[:, :3, :3]).as_matrix()
    return out


def step_metrics(est: np.ndarray, gt: np.ndarray, registered: list[bool]) -> dict:
    """Frame-to-frame errors (RPE over consecutive frames: median, p90) and the steps that were
    registered within the KITTI rule (RRE < 5 deg, RTE < 2 m)."""
    rows = [
        evaluate(
            inverse_transform(est[a - 1]) @ est[a],
            inverse_transform(gt[a - 1]) @ gt[a],
            "KITTI",
            registered=registered[a],
        )
        for a in range(1, len(est))
    ]
    t, r = [x["rte_m"] for x in rows], [x["rre_deg"] for x in rows]
    return {
        "steps": len(rows),
        "steps_ok": sum(x["success"] for x in rows),
        "failed_steps": [a for a, x in enumerate(rows, 1) if not x["success"]],
        "rpe_t_median_m": percentile(t, 50),
        "rpe_t_p90_m": percentile(t, 90),
        "rpe_r_median_deg": percentile(r, 50),
        "rpe_r_p90_deg": percentile(r, 90),
    }


def jump_outcomes(est: np.ndarray, seq: dict, registered: list[bool]) -> list[dict]:
    """Per jump frame: rejected, or accepted and right / wrong by the KITTI rule on the step."""
    out = []
    for j in seq["jumps"]:
        f = seq["slots"].index(j["slot"])
        ref = seq["frame_poses"]
        m = evaluate(inverse_transform(est[f - 1]) @ est[f], inverse_transform(ref[f - 1]) @ ref[f], "KITTI")
        outcome = (
            "rejected" if not registered[f] else "accepted, right" if m["success"] else "accepted, wrong"
        )
        out.append(
            {
                "slot": j["slot"],
                "source": j["source"],
                "outcome": outcome,
                "rte_m": m["rte_m"],
                "rre_deg": m["rre_deg"],
            }
        )
    return out


def frame_rows(res: dict) -> list[dict]:
    """Per-frame record for the JSON: times, registered, exit stage."""
    return [
        {
            "frame_s": f,
            "decode_s": d,
            "step_s": s,
            "registered": r,
            "exit_stage": i.get("exit_stage"),
            "recovery": i.get("recovery"),
        }
        for f, d, s, r, i in zip(
            res["frame_s"], res["decode_s"], res["step_s"], res["registered"], res["info"]
        )
    ]


def add_ratios(odometry: dict) -> None:
    """Per sequence and method: hog / quiet (median, p90) and x KISS-ICP in the same condition."""
    for methods in odometry.values():
        kiss = methods.get("kiss_icp", {})
        for runs in methods.values():
            t = {c: r.get("timing", {}) for c, r in runs.items() if c in ("quiet", "hog")}
            runs["ratios"] = {
                "hog_over_quiet_median": ratio(
                    t.get("hog", {}).get("frame_median_s"), t.get("quiet", {}).get("frame_median_s")
                ),
                "hog_over_quiet_p90": ratio(
                    t.get("hog", {}).get("frame_p90_s"), t.get("quiet", {}).get("frame_p90_s")
                ),
                **{
                    f"over_kiss_icp_{c}": ratio(
                        t.get(c, {}).get("frame_median_s"),
                        kiss.get(c, {}).get("timing", {}).get("frame_median_s"),
                    )
                    for c in ("quiet", "hog")
                },
            }


# =============================================================================================
# worker side


def worker_sequence(job: dict) -> dict:
    """One method over one sequence: a warm-up on its first frames, then the timed pass."""
    set_threads(job)
    messages = load_messages(job["npz"])
    run_frames(odometry_stepper(job), messages[: job["warmup_frames"]])
    step = odometry_stepper(job)
    base = rss_mib()
    out = run_frames(step, messages)
    out.update(
        baseline_rss_mib=base, versions=library_versions(job["method"]), threads_in_use=threads_in_use()
    )
    return out


def run_frames(step, messages: list[np.ndarray]) -> dict:
    """Every message decoded and registered in order: poses, registered flags, per-frame info and
    times (decode, step, and the frame = both)."""
    out: dict = {k: [] for k in ("poses", "registered", "info", "decode_s", "step_s", "frame_s")}
    for cdr in messages:
        t0 = time.perf_counter()
        points, stamp = decode_stamped(cdr)
        t1 = time.perf_counter()
        pose, ok, info = step(points, stamp)
        t2 = time.perf_counter()
        out["poses"].append(np.asarray(pose, np.float64).tolist())
        out["registered"].append(bool(ok))
        out["info"].append(info)
        out["decode_s"].append(t1 - t0)
        out["step_s"].append(t2 - t1)
        out["frame_s"].append(t2 - t0)
    return out
