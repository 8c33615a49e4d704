"""Calibration of the acceptance checks: precision / recall of `success` per preset on right and
wrong registrations, with today's checks and with the thresholds in the preset files.

Usage: .venv/bin/python benchmarks/bench_acceptance.py [--quick] [--presets kitti 3dmatch]
       [--json benchmarks/results/acceptance_<date>.json] [--results-md benchmarks/RESULTS.md]

Per preset, pairs are registered with every acceptance threshold at zero (so all measures are
recorded) and labelled: right when the transform passes the benchmark's rule against ground truth,
wrong otherwise; pairs of unrelated clouds (other streets / rooms, random clouds, real scans of
other places) are always wrong. The report gives false accepts and recall of `success` for
(a) today's checks, (b) the preset's thresholds, and the thresholds fitted on this data (zero false
accepts, most right results kept, then the largest margin).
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

from results_md import replace_section

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
FEATURES = ("sc_fraction", "inlier_ratio", "overlap")
ZERO = {
    "acceptance.min_sc_fraction": 0.0,
    "acceptance.min_inlier_ratio": 0.0,
    "acceptance.min_overlap": 0.0,
    "acceptance.min_constraint": 0.0,
}


@dataclass
class Case:
    """One registration to run: a pair and, when it has one, its ground truth."""

    name: str
    group: str  # what kind of pair (for the report)
    source: np.ndarray
    target: np.ndarray
    T: np.ndarray | None  # None: unrelated clouds, any success is a false accept
    benchmark: str = "KITTI"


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


def rgbd_cases(n_sim: int, n_low: int, n_cross: int, overlap=(0.3, 0.7)) -> list[Case]:
    """Right-candidate and wrong RGB-D pairs for the 3dmatch presets."""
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
    cases += [Case(s.id, "real dev pair", s.source, s.target, s.T_target_source, "3DMatch") for s in real]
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


# -- running and labelling ------------------------------------------------------------------------
def run_case(pipe: DiprPipeline, case: Case) -> dict | None:
    """The measures and today's success of one registration (None when the input is refused)."""
    try:
        res = pipe.register(case.source, case.target)
    except InputError as exc:
        return {"name": case.name, "group": case.group, "refused": str(exc)}
    right = False  # a transform returned (today's checks) that passes the benchmark's rule
    if case.T is not None and res.success:
        m = evaluate(
            res.transform,
            case.T,
            case.benchmark,
            case.source.astype(np.float64),
            case.target.astype(np.float64),
        )
        right = bool(m["success"])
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
    }
    if acc is not None:
        row.update({k: getattr(acc, k) for k in FEATURES + ("sc_score", "inliers", "residual", "constraint")})
        row["fine_points"] = [res.num_points.get("source_fine"), res.num_points.get("target_fine")]
    return row


def preset_cases(preset: str, quick: bool) -> list[Case]:
    """The calibration pairs of a preset (a few of each kind with `quick`)."""
    if preset == "kitti":
        return lidar_cases(n_sim=12 if quick else 120, n_cross=8 if quick else 160)
    overlap = (0.3, 0.7) if preset == "3dmatch" else (0.1, 0.3)
    return rgbd_cases(6 if quick else 60, 3 if quick else 30, 6 if quick else 170, overlap=overlap)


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
        "SC fraction med (right / wrong) | overlap med (right / wrong) |",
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
            f"{sum(accepted(r, configured) for r in ok)} | {med('sc_fraction', right)} / "
            f"{med('sc_fraction', [r for r in wrong if 'sc_fraction' in r])} | "
            f"{med('overlap', right)} / "
            f"{med('overlap', [r for r in wrong if 'overlap' in r])} |"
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
    args = ap.parse_args(argv)
    report = {"date": datetime.date.today().isoformat(), "machine": platform.platform(), "presets": {}}
    sections = []
    earlier = json.loads(args.rows_from.read_text())["presets"] if args.rows_from else {}
    for preset in args.presets:
        rows = (
            earlier[preset]["rows"]
            if preset in earlier
            else run_cases(preset, preset_cases(preset, args.quick))
        )
        cfg = load_config(preset).acceptance
        configured = {f: getattr(cfg, f"min_{f}") for f in FEATURES}
        fitted = fit_thresholds(rows)
        sections.append(table(preset, rows, configured, fitted))
        print(sections[-1], "\n")
        report["presets"][preset] = {
            "configured": configured,
            "fitted": fitted,
            "rows": rows,
            "today": score(rows, {}),
            "with_configured": score(rows, configured),
            "with_fitted": score(rows, fitted),
        }
    out = args.json or ROOT / "benchmarks" / "results" / f"acceptance_{report['date']}.json"
    write_json(out, report)
    if args.results_md:
        _update_results(args.results_md, "\n\n".join(sections), report["date"])
    return 0


def _update_results(path: Path, body: str, date: str) -> None:
    head = "## Acceptance of results (bench_acceptance.py)"
    text = path.read_text() if path.is_file() else ""
    section = f"{head}\n\nGenerated {date}; rows in results/acceptance_{date}.json.\n\n{body}\n"
    path.write_text(replace_section(text, head, section))


if __name__ == "__main__":
    raise SystemExit(main())
