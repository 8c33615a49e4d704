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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dipr_ros.core.config import load_config
from dipr_ros.core.errors import InputError
from dipr_ros.core.evaluation import evaluate
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.io.pairs import PairSample, read_pairs
from dipr_ros.io.reporting import write_json
from dipr_ros.sim.samples import simulated_pairs

from harness import add_run_args, uptime
from results_md import replace_section

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
FEATURES = ("sc_ratio", "overlap", "constraint")  # the measures every preset checks (thresholds fitted)
RECORDED = ("sc_fraction", "sc_ratio", "inlier_ratio", "overlap", "constraint")
ZERO = {f"acceptance.min_{f}": 0.0 for f in RECORDED}
FRAGMENTS = "rgbd_real_fragments"
OVERLAP_BUCKETS = ((0.3, ">= 30 %"), (0.05, "5-30 %"), (0.0, "< 5 %"))  # (lower bound, name)
O3D_ITERATIONS = 4_000_000


@dataclass
class Case:
    """One registration to run: a pair and, when it has one, its ground truth."""

    name: str
    group: str  # what kind of pair (for the report)
    source: np.ndarray
    target: np.ndarray
    T: np.ndarray | None  # None: unrelated clouds, any success is a false accept
    benchmark: str = "KITTI"
    scenes: tuple = ()  # the real scenes its clouds show (the held-out folds); () simulated
    overlap: float | None = None  # measured overlap of a right pair (its bucket)

    @property
    def id(self) -> str:  # as a PairSample (pair_sets.write_pairs_npz)
        return self.name


# -- the sets -----------------------------------------------------------------------------------
def _real(name: str) -> list[PairSample]:
    path = DATA / name / "pairs.json"
    return read_pairs(path) if path.is_file() else []


def _raw22_pairs(steps=(1, 3, 5)) -> list[Case]:
    """Pairs of the real 10 Hz KITTI-raw sequence with the reference poses (k, k + step)."""
    bag = DATA / "rosbag_kitti_raw22"
    if not bag.is_dir():
        return []
    from dipr_ros.io.bag import BagReader, pose_of
    from dipr_ros.io.pointcloud2 import decode

    scans, poses = [], []
    with BagReader(bag) as r:
        for m in r.messages(["/velodyne_points", "/ground_truth/velodyne_pose"]):
            msg = r.deserialize(m)
            if m.topic == "/velodyne_points":
                scans.append(decode(msg).points)
            else:
                poses.append(pose_of(msg, m.msgtype)[1])
    out = []
    for step in steps:
        for k in range(0, len(scans) - step, step):
            T = np.linalg.inv(poses[k]) @ poses[k + step]
            out.append(
                Case(
                    f"raw22_{k}_{k + step}",
                    f"real KITTI-raw, {step} scan(s) apart",
                    scans[k + step],
                    scans[k],
                    T,
                )
            )
    return out


def _random_cloud(seed: int, extent: float, n: int = 60000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-extent / 2, extent / 2, size=(n, 3)) * [1.0, 1.0, 0.15]


def _cross(samples: list, per_block: int, limit: int, group: str, benchmark: str) -> list[Case]:
    """Source of one pair against the target of a pair from another scene / room."""
    out = []
    for i, j in itertools.permutations(range(len(samples)), 2):
        if i // per_block == j // per_block:
            continue
        if len(out) >= limit:
            break
        out.append(
            Case(
                f"{samples[i].id}~{samples[j].id}",
                group,
                samples[i].source,
                samples[j].target,
                None,
                benchmark,
            )
        )
    return out


def lidar_cases(n_sim: int, n_cross: int) -> list[Case]:
    """Right-candidate and wrong LiDAR pairs for the kitti preset."""
    sim = simulated_pairs("lidar", n_sim, 0)
    real = _real("lidar_kitti00_f0_f1") + _real("lidar_koide_pair")
    cases = [
        Case(s.id, "simulated street, 2-10 m", s.source, s.target, s.T_target_source, s.benchmark)
        for s in sim
    ]
    cases += [Case(s.id, "real dev pair", s.source, s.target, s.T_target_source, s.benchmark) for s in real]
    raw22 = _raw22_pairs()
    cases += raw22
    # wrong: other streets, real scans of other places, random clouds
    cases += _cross(sim, 4, n_cross, "unrelated: other simulated street", "KITTI")
    # one scan per place: a KITTI-raw scan every 4, the dev pairs' scans (each pair is one place)
    places = [[c.target] for c in raw22[: len(raw22) // 3 : 4]] + [[s.target, s.source] for s in real]
    for (a, pa), (b, pb) in itertools.combinations(enumerate(places), 2):
        if a < len(places) - len(real) and b < len(places) - len(real):
            continue  # two scans of the same KITTI-raw drive may overlap
        for i, sa in enumerate(pa):
            for j, sb in enumerate(pb):
                cases.append(
                    Case(f"place{a}.{i}~place{b}.{j}", "unrelated: real scans of other places", sa, sb, None)
                )
    for k, s in enumerate(sim[:20]):
        cases.append(
            Case(f"random~{s.id}", "unrelated: random cloud", _random_cloud(k, 80.0), s.target, None)
        )
    return cases


def rgbd_cases(
    n_sim: int, n_low: int, n_cross: int, overlap=(0.3, 0.7), fragments: int | None = None
) -> list[Case]:
    """Right-candidate and wrong RGB-D pairs for the 3dmatch presets (`fragments`: this many of the
    real fragment pairs, evenly spread; None: all)."""
    sim = simulated_pairs("rgbd", n_sim, 0, overlap=overlap)
    low = simulated_pairs("rgbd", n_low, 1, overlap=(0.05, 0.3))
    real = _real("rgbd_3dmatch_dev")
    cases = [
        Case(
            s.id,
            f"simulated room, {overlap[0]:.0%}-{overlap[1]:.0%} overlap",
            s.source,
            s.target,
            s.T_target_source,
            "3DMatch",
        )
        for s in sim
    ]
    cases += [
        Case(s.id, "simulated room, 5-30 % overlap", s.source, s.target, s.T_target_source, "3DMatch")
        for s in low
    ]
    cases += [  # 3DMatch's fragments of 7-scenes-redkitchen: the kitchen of the real fragments
        Case(s.id, "real dev pair", s.source, s.target, s.T_target_source, "3DMatch", ("redkitchen",))
        for s in real
    ]
    real_fragments = fragment_cases()
    if fragments is not None:
        real_fragments = real_fragments[:: max(1, len(real_fragments) // max(1, fragments))]
    cases += real_fragments
    cases += _cross(sim + low, 3, n_cross, "unrelated: other simulated room", "3DMatch")
    for k, s in enumerate((sim + real)[:20]):
        cases.append(
            Case(
                f"random~{s.id}",
                "unrelated: random cloud",
                _random_cloud(k, 5.0, 40000),
                s.target,
                None,
                "3DMatch",
            )
        )
    return cases


def bucket_of(overlap: float) -> str:
    return next(name for lo, name in OVERLAP_BUCKETS if overlap >= lo)


def _scenes(pair_id: str) -> tuple:
    """The scenes of a fragment pair id ('redkitchen_01_to_tabletop_00': redkitchen, tabletop)."""
    return tuple(sorted({part.rsplit("_", 1)[0] for part in pair_id.split("_to_")}))


def fragment_cases() -> list[Case]:
    """The real indoor fragments (../shared/data/rgbd_real_fragments): the right-candidate pairs of
    each scene, grouped by scene and overlap bucket, and the negatives (other scene, or no
    overlap: any success is a false accept, whatever transform the file gives)."""
    root = DATA / FRAGMENTS
    if not (root / "negatives.json").is_file():
        return []
    cases = []
    for s in read_pairs(root / "pairs.json"):
        scenes = _scenes(s.id)
        group = f"real fragments, {scenes[0]}, {bucket_of(s.overlap)} overlap"
        cases.append(Case(s.id, group, s.source, s.target, s.T_target_source, s.benchmark, scenes, s.overlap))
    clouds: dict = {}  # negatives.json has no transforms (read_pairs wants one): its clouds as they are
    group = "unrelated: real fragments of another scene or without overlap"
    for p in json.loads((root / "negatives.json").read_text())["pairs"]:
        for k in ("source", "target"):
            if p[k] not in clouds:
                clouds[p[k]] = np.load(root / p[k])
        src, tgt = clouds[p["source"]], clouds[p["target"]]
        cases.append(Case(p["id"], group, src, tgt, None, "3DMatch", _scenes(p["id"]), 0.0))
    return cases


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
