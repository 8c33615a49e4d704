"""Calibration of the acceptance checks: precision / recall of `success` per preset on right and
wrong registrations, with today's checks and with the thresholds in the preset files.

Usage: .venv/bin/python benchmarks/bench_acceptance.py [--quick] [--presets kitti 3dmatch]
       [--json benchmarks/results/acceptance_<date>.json] [--results-md benchmarks/RESULTS.md]
       [--rows-from JSON] [--open3d [--open3d-every N] | --open3d-from JSON]

Per preset, pairs are registered with every acceptance threshold at zero (so all measures are
recorded) and labelled: right when the transform passes the benchmark's rule against ground truth,
wrong otherwise; pairs of unrelated clouds (other streets / rooms, random clouds, real scans of
other places) are always wrong. The report gives false accepts and recall of `success` for
(a) today's checks, (b) the preset's thresholds, and the thresholds fitted on this data (zero false
accepts, most right results kept, then the largest margin). The indoor presets also register the
real fragments of ../shared/data/rgbd_real_fragments: reported by scene and overlap bucket, with
thresholds held out by scene (fitted without a scene, scored on it) and, with --open3d, Open3D
FPFH + RANSAC on the same pairs.
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import platform
from pathlib import Path

import numpy as np
from acceptance_sets import Case, fragment_cases, lidar_cases, rgbd_cases

from dipr_ros.core.config import load_config
from dipr_ros.core.errors import InputError
from dipr_ros.core.evaluation import evaluate
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.io.reporting import write_json

from harness import add_run_args, uptime
from results_md import replace_section

ROOT = Path(__file__).resolve().parents[1]
FEATURES = ("sc_ratio", "overlap", "constraint")  # the measures every preset checks (thresholds fitted)
RECORDED = ("sc_fraction", "sc_ratio", "inlier_ratio", "overlap", "constraint")
ZERO = {f"acceptance.min_{f}": 0.0 for f in RECORDED}
O3D_ITERATIONS = 4_000_000


# -- running and labelling ------------------------------------------------------------------------
def run_case(pipe: DiprPipeline, case: Case) -> dict | None:
    """The measures and today's success of one registration (None when the input is refused)."""
    try:
        res = pipe.register(case.source, case.target)
    except InputError as exc:
        return {"name": case.name, "group": case.group, "refused": str(exc)}
    right = res.success and _right(case, res.transform)  # returned (today's checks) and right
    acc = res.acceptance
    row = {
        "name": case.name,
        "group": case.group,
        "has_gt": case.T is not None,
        "right": right,
        "today": res.success,
        "stop_reason": res.stop_reason,
        "exit_stage": res.exit_stage,
        "failure_reason": res.failure_reason,
        "time_s": res.timings["total"],
        "scenes": list(case.scenes),
        "overlap_gt": case.overlap,
    }
    if acc is not None:
        row.update({k: getattr(acc, k) for k in RECORDED + ("sc_score", "inliers", "residual")})
        row["fine_points"] = [res.num_points.get("source_fine"), res.num_points.get("target_fine")]
    return row


def preset_cases(preset: str, quick: bool) -> list[Case]:
    """The calibration pairs of a preset (a few of each kind with `quick`)."""
    if preset == "kitti":
        return lidar_cases(n_sim=12 if quick else 120, n_cross=8 if quick else 160)
    overlap = (0.3, 0.7) if preset == "3dmatch" else (0.1, 0.3)
    n = (6, 3, 6, 8) if quick else (60, 30, 170, None)
    return rgbd_cases(*n[:3], overlap=overlap, fragments=n[3])


def run_cases(preset: str, cases: list) -> list:
    """Rows of every case registered with the preset and every acceptance threshold at zero."""
    pipe = DiprPipeline(preset, ZERO)
    rows = []
    for k, case in enumerate(cases):
        rows.append(run_case(pipe, case))
        print(f"\r{preset}: {k + 1}/{len(cases)}", end="", flush=True)
    print()
    return rows


def accepted(row: dict, th: dict) -> bool:
    return row.get("today", False) and all(row.get(f, 0.0) >= v for f, v in th.items())


def score(rows: list, th: dict) -> dict:
    """False accepts among wrong results and recall among right ones under thresholds `th`."""
    wrong = [r for r in rows if "refused" not in r and not r["right"]]
    right = [r for r in rows if "refused" not in r and r["right"]]
    fa = sum(accepted(r, th) for r in wrong)
    kept = sum(accepted(r, th) for r in right)
    return {
        "wrong": len(wrong),
        "false_accepts": fa,
        "right": len(right),
        "accepted_right": kept,
        "recall": kept / len(right) if right else float("nan"),
        "precision": kept / (kept + fa) if kept + fa else float("nan"),
    }


def fit_thresholds(rows: list, features: tuple = FEATURES) -> dict:
    """Thresholds on `features` with zero false accepts and the most right results kept; among
    equals the ones furthest below the right results (candidates: low quantiles of each measure
    over the right results)."""
    right = np.array([[r[f] for f in features] for r in rows if "refused" not in r and r["right"]]).reshape(
        -1, len(features)
    )
    wrong = np.array(
        [[r[f] for f in features] for r in rows if "refused" not in r and not r["right"] and r.get("today")]
    ).reshape(-1, len(features))
    if not len(right):
        return {f: 0.0 for f in features}
    qs = np.r_[np.linspace(0.0, 0.05, 11), np.linspace(0.1, 0.9, 9)]
    grids = [np.r_[0.0, np.quantile(right[:, i], qs) * 0.9] for i in range(len(features))]
    best, best_key = np.zeros(len(features)), None
    for th in itertools.product(*grids):
        th = np.asarray(th)
        if len(wrong) and (wrong >= th).all(1).any():
            continue
        kept = int((right >= th).all(1).sum())
        margin = float(np.min(np.median(right, 0) / np.maximum(th, 1e-9)))  # how far below typical
        if best_key is None or (kept, margin) > best_key:
            best, best_key = th, (kept, margin)
    return dict(zip(features, (float(x) for x in best)))


def counts(rows: list, th: dict) -> dict:
    """Right results accepted, wrong results (pairs with a transform) and negatives (no
    transform exists) accepted under thresholds `th`."""
    ok = [r for r in rows if "refused" not in r]
    right = [r for r in ok if r["right"]]
    wrong = [r for r in ok if r.get("has_gt", True) and not r["right"] and r.get("today")]
    neg = [r for r in ok if not r.get("has_gt", True)]
    return {
        "right": len(right),
        "accepted_right": sum(accepted(r, th) for r in right),
        "wrong": len(wrong),
        "wrong_accepted": sum(accepted(r, th) for r in wrong),
        "negatives": len(neg),
        "negatives_accepted": sum(accepted(r, th) for r in neg),
    }


def held_out(rows: list, features: tuple) -> list[dict]:
    """Thresholds fitted without each real scene (on the simulated pairs and the other scenes) and
    scored on the rows that show it; then fitted on the simulated pairs alone, scored on all the
    real ones. A pair across two scenes belongs to the fold of each."""
    scenes = sorted({s for r in rows for s in r.get("scenes", [])})
    folds = [
        (
            f"all but {x}",
            lambda r, x=x: x not in r.get("scenes", []),
            x,
            lambda r, x=x: x in r.get("scenes", []),
        )
        for x in scenes
    ]
    folds.append(("simulation", lambda r: not r.get("scenes"), "all real", lambda r: bool(r.get("scenes"))))
    out = []
    for fit_name, in_fit, test_name, in_test in folds:
        fit = [r for r in rows if in_fit(r)]
        test = [r for r in rows if in_test(r)]
        th = fit_thresholds(fit, features)
        out.append(
            {
                "fitted_on": fit_name,
                "scored_on": test_name,
                "thresholds": th,
                "fit": counts(fit, th),
                "test": counts(test, th),
            }
        )
    return out


def open3d_rows(cases: list, notes: list, timeout: float, chunk: int = 16) -> dict:
    """name -> {right, time_s} of Open3D FPFH + RANSAC (4M iterations, 0.999; the 3dmatch voxel)
    on `cases`, run in workers of the interpreter that imports open3d, `chunk` pairs a worker (each
    within `timeout`); {} (with a note) without one."""
    import tempfile

    from harness import JobRunner, find_interpreters
    from methods import anchor_params
    from pair_sets import write_pairs_npz

    python = find_interpreters({"o3d_ransac": ["open3d"]}, notes)["o3d_ransac"]
    if python is None or not cases:
        return {}
    params = dict(anchor_params("rgbd", load_config("3dmatch").icp.max_correspondence_distance))
    params["ransac_iterations"] = O3D_ITERATIONS
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        runner = JobRunner(Path(tmp), 1, timeout, Path(__file__))
        for k in range(0, len(cases), chunk):
            part = cases[k : k + chunk]
            npz = str(write_pairs_npz(Path(tmp) / f"pairs_{k}.npz", part))
            job = {"task": "pairs", "method": "o3d_ransac", "npz": npz, "params": params, "seed": 0}
            res = runner(
                job, f"Open3D FPFH + RANSAC, pairs {k + 1}-{k + len(part)} of {len(cases)}", python=python
            )
            if "error" in res:
                notes.append(f"Open3D, pairs {k + 1}-{k + len(part)}: {res['error']}")
                continue
            for case, row in zip(part, res["rows"]):
                out[case.name] = {"right": _right(case, np.asarray(row["T"])), "time_s": row["time_s"]}
    return out


def _right(case: Case, T: np.ndarray) -> bool:
    """Whether T passes the benchmark's rule (never for a pair without a transform)."""
    if case.T is None:
        return False
    src, tgt = case.source.astype(np.float64), case.target.astype(np.float64)
    return bool(evaluate(T, case.T, case.benchmark, src, tgt)["success"])


def every_nth_of_each_group(cases: list, n: int) -> list:
    """Every n-th case of each group (the first included): a subset that keeps every group."""
    seen: dict = {}
    out = []
    for c in cases:
        k = seen.get(c.group, 0)
        seen[c.group] = k + 1
        if k % n == 0:
            out.append(c)
    return out


# -- report -------------------------------------------------------------------------------------
def table(preset: str, rows: list, configured: dict, fitted: dict) -> str:
    lines = [
        f"### preset {preset}",
        "",
        "| checks | wrong results | false accepts | right results | accepted | recall | precision |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, th in (
        ("today (inliers, collinearity, rigidity)", {}),
        ("preset thresholds " + _fmt(configured), configured),
        ("fitted on this data (zero false accepts) " + _fmt(fitted), fitted),
    ):
        s = score(rows, th)
        lines.append(
            f"| {name} | {s['wrong']} | {s['false_accepts']} | {s['right']} | "
            f"{s['accepted_right']} | {s['recall']:.1%} | {s['precision']:.1%} |"
        )
    groups = sorted({r["group"] for r in rows})
    lines += [
        "",
        "| set | pairs | refused (InputError) | right | accepted (preset thresholds) | "
        "SC ratio med (right / wrong) | overlap med (right / wrong) |",
        "|---|---|---|---|---|---|---|",
    ]
    for g in groups:
        rs = [r for r in rows if r["group"] == g]
        ok = [r for r in rs if "refused" not in r]
        med = lambda key, sel: (
            f"{np.median([r[key] for r in sel]):.3g}" if sel and all(key in r for r in sel) else "-"
        )
        right = [r for r in ok if r["right"]]
        wrong = [r for r in ok if not r["right"]]
        lines.append(
            f"| {g} | {len(rs)} | {len(rs) - len(ok)} | {len(right)} | "
            f"{sum(accepted(r, configured) for r in ok)} | {med('sc_ratio', right)} / "
            f"{med('sc_ratio', [r for r in wrong if 'sc_ratio' in r])} | "
            f"{med('overlap', right)} / "
            f"{med('overlap', [r for r in wrong if 'overlap' in r])} |"
        )
    return "\n".join(lines)


def held_out_table(folds: list) -> str:
    lines = [
        "Held out by scene (fitted with zero false accepts on the first column's rows, scored on the "
        "second's; right accepted / right, wrong results accepted / wrong, negatives accepted / negatives):",
        "",
        "| fitted on | scored on | thresholds | fit: right | fit: wrong | fit: negatives | "
        "test: right | test: wrong | test: negatives |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for f in folds:
        cells = [
            f"{c['accepted_right']}/{c['right']} | {c['wrong_accepted']}/{c['wrong']} | "
            f"{c['negatives_accepted']}/{c['negatives']}"
            for c in (f["fit"], f["test"])
        ]
        th = _fmt(f["thresholds"]) or "-"
        lines.append(f"| {f['fitted_on']} | {f['scored_on']} | {th} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def bucket_table(rows: list, th: dict, o3d: dict) -> str:
    """The real fragments by scene and overlap bucket: RR (right and accepted) with the preset's
    thresholds, right results rejected, wrong results / negatives accepted; Open3D beside."""
    real = [r for r in rows if r["group"].startswith(("real fragments", "unrelated: real fragments"))]
    if not real:
        return ""
    lines = [
        "Real fragments (rgbd_real_fragments), the preset's thresholds; Open3D FPFH + RANSAC "
        f"({O3D_ITERATIONS:,} iterations) on the pairs it ran (all, or every n-th of each set), DIPR's RR on "
        "the same pairs beside it:",
        "",
        "| set | pairs | right (checks off) | RR (right, accepted) | right rejected | wrong accepted | "
        "Open3D RR (pairs) | DIPR RR on them | DIPR s / pair (median) | Open3D s / pair |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for g in sorted({r["group"] for r in real}):
        rs = [r for r in real if r["group"] == g]
        c = counts(rs, th)
        both = [r for r in rs if r["name"] in o3d]
        o3d_rr = dipr_rr = "-"
        if both and not c["negatives"]:
            o3d_rr = f"{sum(o3d[r['name']]['right'] for r in both) / len(both):.0%} ({len(both)})"
            dipr_rr = f"{counts(both, th)['accepted_right'] / len(both):.0%}"
        o3d_t = f"{np.median([o3d[r['name']]['time_s'] for r in both]):.2f}" if both else "-"
        acc = c["negatives_accepted"] if c["negatives"] else c["wrong_accepted"]
        rr = f"{c['accepted_right'] / len(rs):.0%}" if not c["negatives"] else "-"
        lines.append(
            f"| {g} | {len(rs)} | {c['right']} | {rr} | {c['right'] - c['accepted_right']} | {acc} | "
            f"{o3d_rr} | {dipr_rr} | {np.median([r['time_s'] for r in rs if 'time_s' in r]):.2f} | {o3d_t} |"
        )
    return "\n".join(lines)


def _fmt(th: dict) -> str:
    return "(" + ", ".join(f"{k} >= {v:.3g}" for k, v in th.items() if v) + ")" if any(th.values()) else ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=["kitti", "3dmatch", "3dlomatch"])
    ap.add_argument("--quick", action="store_true", help="few pairs (a smoke test)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--results-md", type=Path, default=None, help="update this RESULTS.md section")
    ap.add_argument(
        "--rows-from",
        type=Path,
        default=None,
        help="score the rows of an earlier run's JSON instead of registering again",
    )
    ap.add_argument(
        "--open3d",
        action="store_true",
        help="also run Open3D FPFH + RANSAC on the real fragments (the interpreter that imports open3d)",
    )
    ap.add_argument(
        "--open3d-every",
        type=int,
        default=1,
        metavar="N",
        help="Open3D on every N-th fragment pair of each group (4M iterations take 3-60 s a pair)",
    )
    ap.add_argument("--open3d-from", type=Path, help="the Open3D rows of an earlier run's JSON")
    add_run_args(ap, "acceptance_<date>.json")
    args = ap.parse_args(argv)
    if args.worker:
        from harness import worker_main
        from methods import pairs_worker

        return worker_main(*args.worker, {"pairs": pairs_worker})
    report = {
        "date": datetime.date.today().isoformat(),
        "machine": platform.platform(),
        "uptime": uptime(),
        "presets": {},
        "notes": [],
    }
    sections = []
    earlier = json.loads(args.rows_from.read_text()) if args.rows_from else {}
    report["notes"] += earlier.get("notes", [])
    o3d = earlier.get("open3d", {})
    if args.open3d_from:
        o3d = json.loads(args.open3d_from.read_text())["open3d"]
    if args.open3d and not o3d:
        cases = every_nth_of_each_group(fragment_cases(), args.open3d_every)
        o3d = open3d_rows(cases, report["notes"], args.job_timeout)
    report["open3d"] = o3d
    for preset in args.presets:
        rows = (
            earlier["presets"][preset]["rows"]
            if preset in earlier.get("presets", {})
            else run_cases(preset, preset_cases(preset, args.quick))
        )
        features = FEATURES
        cfg = load_config(preset).acceptance
        configured = {f: getattr(cfg, f"min_{f}") for f in features}
        fitted = fit_thresholds(rows, features)
        folds = held_out(rows, features) if any(r.get("scenes") for r in rows) else []
        parts = [table(preset, rows, configured, fitted), held_out_table(folds) if folds else ""]
        parts.append(bucket_table(rows, configured, o3d))
        sections.append("\n\n".join(p for p in parts if p))
        print(sections[-1], "\n")
        report["presets"][preset] = {
            "configured": configured,
            "fitted": fitted,
            "held_out": folds,
            "rows": rows,
            "today": score(rows, {}),
            "with_configured": score(rows, configured),
            "with_fitted": score(rows, fitted),
        }
    report["uptime_end"] = uptime()
    # when the rows were registered (an earlier run's, when they come from one), with the load
    report["registered"] = earlier.get("registered") or [report["uptime"], report["uptime_end"]]
    out = args.json or (args.out or ROOT / "benchmarks" / "results") / f"acceptance_{report['date']}.json"
    write_json(out, report)
    if args.results_md:
        notes = "".join(f"\n\nNote: {n}" for n in report["notes"])
        _update_results(args.results_md, "\n\n".join(sections) + notes, report["date"], report["registered"])
    return 0


def _update_results(path: Path, body: str, date: str, registered: list | None = None) -> None:
    head = "## Acceptance of results (bench_acceptance.py)"
    text = path.read_text() if path.is_file() else ""
    when = f" Rows registered from `{registered[0]}` to `{registered[1]}`." if registered else ""
    section = f"{head}\n\nGenerated {date}; rows in results/acceptance_{date}.json.{when}\n\n{body}\n"
    path.write_text(replace_section(text, head, section))


if __name__ == "__main__":
    raise SystemExit(main())
