"""Acceptance across sensors: are the checks' measures invariant to density, field of view and beam
count? Leave-one-sensor-out: thresholds fitted without sensor X, scored on X.

Usage: .venv/bin/python benchmarks/bench_acceptance_sensors.py [--sensors NAME ...] [--frames 12]
       [--steps 1 3 6] [--quick] [--json OUT] [--results-md PATH] [--rows-from JSON]

Pairs per simulated sensor (dipr_ros.sim.sensor_sequence, every sensor of SENSOR_NAMES, in the
street, campus and indoor scenes at 10 Hz): frames (k, k + step) of one sequence, right when the
result passes the KITTI rule (RRE < 5 deg, RTE < 2 m) and wrong otherwise, plus pairs of frames of
two different scenes (always wrong); pair-mode pairs 5-30 m apart (bench_far_pairs.py's sets of
the simulated HDL-64 / OS1-64 streets and the real raw22 drive, with their negatives). Real ones:
the raw22 HDL-64 bag and its variants
(dipr_ros.sim.real_variants: VLP-16-like rings, the 70 deg wedge, keyframe clouds) and the Livox
keyframe bag, with their reference poses. Every pair is registered with the kitti preset, the
lengths scaled from the target's point spacing as consecutive mode does (dipr_ros.core.data_scale),
and every acceptance threshold at zero, so that all measures are recorded.

Measure sets compared: the preset's checks (`sc_ratio` = SC / min(correspondences, the
classifier's cap), the largest consistent set as a fraction of the most it could be, whatever the
clouds' point counts; overlap; constraint) and the same with `sc_fraction` = SC / fine points in
place of the SC ratio (the check it replaced). For each sensor X and set: the preset's thresholds
on X, and thresholds fitted (zero false accepts, most right results,
bench_acceptance.fit_thresholds) on every sensor but X, scored on X. Writes
benchmarks/results/acceptance_sensors_<date>.json and the RESULTS.md section.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
from pathlib import Path

import numpy as np
from bench_acceptance import RECORDED, ZERO, fit_thresholds, score

from dipr_ros.core import data_scale
from dipr_ros.core.config import load_config
from dipr_ros.core.errors import InputError
from dipr_ros.core.evaluation import evaluate
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.io.reporting import write_json

from results_md import md_table, replace_section

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
HEADING = "## Acceptance across sensors (bench_acceptance_sensors.py)"
SCENES = ("street", "campus", "indoor")
REAL = {  # group -> (bag, lasers in its scan order or None, variants)
    "real_hdl64": ("rosbag_kitti_raw22", 64, ("full", "vlp16_like", "front_wedge_70", "keyframe")),
    "real_livox_keyframe": ("rosbag_livox_hku2", None, ("full",)),
}
MEASURE_SETS = {  # the checks of the kitti preset, with the SC fraction or the SC ratio
    "today": ("sc_fraction", "overlap", "constraint"),
    "invariant": ("sc_ratio", "overlap", "constraint"),
}
QUICK = {"sensors": ["vlp16", "os1_64_keyframe"], "frames": 5, "steps": [1, 3]}
FAR_SENSORS = ("hdl64", "os1_64")  # the simulated sensors of the far-pair sets (bench_far_pairs.py)


# -- the pairs ------------------------------------------------------------------------------------
def sim_sequences(sensor: str, frames: int, seed: int) -> dict:
    """scene -> SensorSequence of `sensor` (10 Hz, deskewed)."""
    from dipr_ros.sim.sequences import sensor_sequence

    return {
        sc: sensor_sequence(sensor, sc, 10.0, num_scans=frames, seed=seed, deskewed=True) for sc in SCENES
    }


def real_sequences(data: Path, frames: int) -> dict:
    """group -> {variant: SensorSequence} of the real bags present."""
    from dipr_ros.sim.real_variants import real_sequence

    out = {}
    for group, (bag, lasers, variants) in REAL.items():
        if (data / bag).is_dir():
            out[group] = {
                v: real_sequence(data / bag, v, num_rings=lasers, max_scans=frames) for v in variants
            }
    return out


def scaled_pipeline(target: np.ndarray) -> DiprPipeline:
    """The kitti preset, all thresholds zero, lengths scaled from the target's point spacing."""
    base = DiprPipeline("kitti", ZERO)
    cfg = base.cfg
    f = data_scale.length_scale(target, cfg.pyramid.voxel_size, cfg.pyramid.spacing_voxels)
    return base if f == 1.0 else DiprPipeline(data_scale.scaled(cfg, f))


def run_pair(pipe: DiprPipeline, source, target, T, sensor: str, group: str) -> dict:
    """The measures of one registration (T None: unrelated clouds, wrong whatever comes back)."""
    row = {"sensor": sensor, "group": group}
    try:
        res = pipe.register(source, target)
    except InputError as exc:
        return {**row, "refused": str(exc)}
    right = False
    if T is not None and res.success:
        right = bool(evaluate(res.transform, T, "KITTI")["success"])
    row.update(right=right, today=res.success, has_gt=T is not None, exit_stage=res.exit_stage)
    acc = res.acceptance
    if acc is not None:
        row.update(
            sc_fraction=acc.sc_fraction,
            sc_ratio=acc.sc_ratio,
            inlier_ratio=acc.inlier_ratio,
            overlap=acc.overlap,
            constraint=acc.constraint,
            sc_score=acc.sc_score,
            fine_points=[res.num_points.get("source_fine"), res.num_points.get("target_fine")],
        )
    return row


def sequence_rows(seq, steps, sensor: str, group: str) -> list[dict]:
    """Pairs (k, k + step) of one sequence (target k)."""
    pts = seq.points
    pipe = scaled_pipeline(pts[0])
    rows = []
    for s in steps:
        for k in range(len(pts) - s):
            rows.append(run_pair(pipe, pts[k + s], pts[k], seq.T_target_source(k, k + s), sensor, group))
    return rows


def cross_rows(seqs: dict, sensor: str) -> list[dict]:
    """Frames of one scene against frames of another: always wrong."""
    rows = []
    names = list(seqs)
    for a, b in zip(names, names[1:] + names[:1]):
        pa, pb = seqs[a].points, seqs[b].points
        pipe = scaled_pipeline(pb[0])
        for k in range(0, min(len(pa), len(pb)), 3):
            rows.append(run_pair(pipe, pa[k], pb[k], None, sensor, f"unrelated: {a} vs {b}"))
    return rows


def far_rows(sensors, seed: int, data: Path, per_bucket: int = 4) -> list[dict]:
    """Pair-mode pairs 5-30 m apart (bench_far_pairs' sets: simulated streets, revisits the other
    way, the real raw22 drive up to 16 m) for the sensors that have them, and the negatives: the
    real drive against KITTI 00 (those of two simulated streets need two seeds)."""
    from bench_far_pairs import real_sets, sim_sets

    def rows_of(pairs, sensor: str, group: str) -> list[dict]:
        return [
            run_pair(scaled_pipeline(p.target), p.source, p.target, p.T_target_source, sensor, group)
            for p in pairs
        ]

    rows = []
    for sensor in [s for s in FAR_SENSORS if s in sensors]:
        sets, negatives = sim_sets([sensor], [seed], per_bucket, 8.0)
        for name, buckets in sets.items():
            for b, pairs in buckets.items():
                rows += rows_of(pairs, sensor, f"{name}, {b:g} m")
        rows += rows_of(negatives, sensor, "unrelated: far, other street")  # no transform: wrong
    sets, negatives = real_sets(data, per_bucket, [])
    for b, pairs in sets.get("raw22", {}).items():
        rows += rows_of(pairs, "real_hdl64", f"real raw22, {b:g} m")
    rows += rows_of(negatives, "real_hdl64", "unrelated: raw22 vs KITTI 00")
    print(f"far pairs: {len(rows)} rows", flush=True)
    return rows


def collect(sensors, frames: int, steps, seed: int, data: Path) -> list[dict]:
    rows = far_rows(sensors, seed, data)
    for sensor in sensors:
        seqs = sim_sequences(sensor, frames, seed)
        for scene, seq in seqs.items():
            rows += sequence_rows(seq, steps, sensor, f"{scene}, steps {'/'.join(map(str, steps))}")
        rows += cross_rows(seqs, sensor)
        print(f"{sensor}: {len(rows)} rows so far", flush=True)
    for group, variants in real_sequences(data, frames).items():
        for v, seq in variants.items():
            rows += sequence_rows(seq, steps, group, f"real {v}")
        print(f"{group}: {len(rows)} rows so far", flush=True)
    return rows


# -- scoring --------------------------------------------------------------------------------------
def usable(rows: list[dict]) -> list[dict]:
    return [r for r in rows if "refused" not in r and "sc_fraction" in r]


def leave_one_out(rows: list[dict], features: tuple) -> dict:
    """sensor -> thresholds fitted on the other sensors and their score on this one."""
    out = {}
    ok = usable(rows)
    for sensor in sorted({r["sensor"] for r in ok}):
        train = [r for r in ok if r["sensor"] != sensor]
        test = [r for r in ok if r["sensor"] == sensor]
        th = fit_thresholds(train, features)
        out[sensor] = {"thresholds": th, "score": score(test, th)}
    return out


def report_rows(rows: list[dict]) -> dict:
    cfg = load_config("kitti").acceptance
    preset = {f: getattr(cfg, f"min_{f}") for f in RECORDED}
    ok = usable(rows)
    per_sensor = {}
    for sensor in sorted({r["sensor"] for r in ok}):
        mine = [r for r in ok if r["sensor"] == sensor]
        right = [r for r in mine if r["right"]]
        per_sensor[sensor] = {
            "pairs": len(mine),
            "right": len(right),
            "preset": score(mine, preset),
            "sc_fraction_right_min": min((r["sc_fraction"] for r in right), default=None),
            "sc_ratio_right_min": min((r["sc_ratio"] for r in right), default=None),
            "fine_points_median": float(np.median([min(r["fine_points"]) for r in mine])),
        }
    loso = {name: leave_one_out(rows, feats) for name, feats in MEASURE_SETS.items()}
    pooled = {name: fit_thresholds(ok, feats) for name, feats in MEASURE_SETS.items()}
    return {
        "preset_thresholds": preset,
        "per_sensor": per_sensor,
        "leave_one_out": loso,
        "fitted_on_all": pooled,
    }


def section(report: dict) -> str:
    r = report["result"]
    th = lambda d: ", ".join(f"{k} >= {v:.3g}" for k, v in d.items() if v) or "none"
    body = []
    for sensor, s in r["per_sensor"].items():
        cells = [f"`{sensor}`", f"{s['fine_points_median']:.0f}", f"{s['right']}/{s['pairs']}"]
        p = s["preset"]
        cells += [f"{p['false_accepts']}", f"{p['accepted_right']}/{p['right']} ({p['recall']:.0%})"]
        for name in MEASURE_SETS:
            q = r["leave_one_out"][name][sensor]["score"]
            cells += [f"{q['false_accepts']}", f"{q['accepted_right']}/{q['right']} ({q['recall']:.0%})"]
        cells += [f"{s['sc_fraction_right_min']:.3f}" if s["sc_fraction_right_min"] is not None else "-"]
        cells += [f"{s['sc_ratio_right_min']:.3f}" if s["sc_ratio_right_min"] is not None else "-"]
        body.append(cells)
    cols = [
        "held-out sensor",
        "fine points",
        "right / pairs",
        "preset: false accepts",
        "preset: right accepted",
        "LOSO sc_fraction set: false accepts",
        "LOSO sc_fraction set: right accepted",
        "LOSO invariant set: false accepts",
        "LOSO invariant set: right accepted",
        "min sc_fraction of right",
        "min sc_ratio of right",
    ]
    lines = [
        HEADING,
        "",
        f"Generated {report['date']} ({report['command']}); rows in `results/{report['json_name']}`. "
        "Pairs of each simulated sensor (street, campus, indoor; frames apart: "
        f"{', '.join(map(str, report['steps']))}) and of the real bags, and pair-mode pairs 5-30 m apart "
        "(bench_far_pairs' sets: hdl64, os1_64, real_hdl64, with their negatives), "
        "registered with the kitti preset "
        "(lengths scaled from the data), all thresholds off; right = KITTI rule; unrelated scenes are wrong. "
        f"Preset thresholds: {th(r['preset_thresholds'])}. LOSO: thresholds fitted on every other sensor "
        "(zero false accepts, most right results), scored on the held-out one; sc_fraction set = "
        "sc_fraction (SC / fine points), overlap, constraint; invariant set (the preset's checks) = "
        "sc_ratio (SC / min(correspondences, the classifier's cap)), overlap, constraint.",
        "",
        *md_table(cols, body),
        f"Fitted on all sensors: sc_fraction set {th(r['fitted_on_all']['today'])}; invariant set "
        f"{th(r['fitted_on_all']['invariant'])}.",
    ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    from dipr_ros.sim.sensors import SENSOR_NAMES

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sensors", nargs="+", default=list(SENSOR_NAMES), metavar="NAME")
    ap.add_argument("--frames", type=int, default=12, help="frames per sequence (default 12)")
    ap.add_argument("--steps", nargs="+", type=int, default=[1, 3, 6], help="frames between a pair's scans")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help=f"a smoke run: {QUICK}")
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--results-md", type=Path, default=ROOT / "benchmarks" / "RESULTS.md")
    ap.add_argument("--rows-from", type=Path, help="score the rows of an earlier run's JSON")
    args = ap.parse_args(argv)
    unknown = sorted(set(args.sensors) - set(SENSOR_NAMES))
    if unknown:
        ap.error(f"unknown sensor {unknown[0]!r}; choose from {', '.join(SENSOR_NAMES)}")
    if args.quick:
        args.sensors, args.frames, args.steps = QUICK["sensors"], QUICK["frames"], QUICK["steps"]
    date = datetime.date.today().isoformat()
    json_path = args.json or ROOT / "benchmarks" / "results" / f"acceptance_sensors_{date}.json"
    if args.rows_from:
        rows = json.loads(args.rows_from.read_text())["rows"]
    else:
        rows = collect(args.sensors, args.frames, args.steps, args.seed, args.data)
    report = {
        "date": date,
        "machine": platform.platform(),
        "command": " ".join(
            ["benchmarks/bench_acceptance_sensors.py", *(sys.argv[1:] if argv is None else argv)]
        ),
        "json_name": json_path.name,
        "steps": args.steps,
        "rows": rows,
        "result": report_rows(rows),
    }
    text = section(report)
    print(text)
    write_json(json_path, report)
    old = args.results_md.read_text() if args.results_md.is_file() else ""
    args.results_md.write_text(replace_section(old, HEADING, text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
