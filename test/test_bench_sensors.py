"""benchmarks/bench_sensors.py: KISS-ICP's scene range, the figures of a made-up run (no run), the
table and RESULTS.md section, and the names checked before anything runs."""

from __future__ import annotations

import bench_sensors
import numpy as np

from compare_report import FOREIGN_SECTIONS


def test_scene_range_is_the_99th_percentile_rounded_up():
    pts = np.zeros((100, 3), np.float32)
    pts[:, 0] = np.arange(1, 101)  # ranges 1 .. 100 m: p99 = 99.01
    assert bench_sensors.scene_range(pts) == 100.0
    pts[:, 0] = np.arange(1, 101) * 0.2  # p99 = 19.8
    assert bench_sensors.scene_range(pts) == 20.0
    assert bench_sensors.scene_range(pts, step=1.0) == 20.0


def _run(registered, failed, frame_s=0.05, recovery=None):
    frames = [
        {"registered": r, "frame_s": frame_s, "recovery": (recovery or {}).get(k, "")}
        for k, r in enumerate(registered)
    ]
    steps = len(registered) - 1
    return {
        "accuracy": {
            "steps": steps,
            "steps_ok": steps - len(failed),
            "failed_steps": failed,
            "rpe_t_median_m": 0.02,
            "rpe_r_median_deg": 0.1,
            "ate_m": {"rmse": 0.3},
        },
        "frames": frames,
        "timing": {"frame_median_s": frame_s, "loadavg_before": [1.0, 1.0, 1.0]},
    }


def test_row_counts_refused_false_accepts_and_reanchors():
    # step 2 refused (not registered: a failed step, not a false accept), step 3 registered wrong
    run = _run([True, True, False, True, True], failed=[2, 3], recovery={4: "reanchor"})
    row = bench_sensors.row_of({}, run)
    assert (row["steps"], row["refused"], row["false_accepts"], row["tracking_lost"]) == (4, 1, 1, 1)
    assert row["rr"] == 0.5 and row["ate_m"] == 0.3 and row["frame_ms"] == 50.0
    assert row["rpe_t_cm"] == 2.0


def test_rows_ratios_and_section():
    seq = {"name": "vlp16/street/10hz", "points_median": 25000.0, "kind": "simulated"}
    runs = {
        seq["name"]: {
            "dipr": {"quiet": _run([True] * 5, [], 0.04), "hog": _run([True] * 5, [], 0.05)},
            "kiss_icp": {"quiet": _run([True] * 5, [], 0.08)},
            "kiss_icp_range": {"quiet": {"error": "worker exit 1: boom"}},
        }
    }
    rows = bench_sensors.rows([seq], runs)
    dipr = next(r for r in rows if r["method"] == "dipr")
    assert dipr["time_over_kiss"] == 0.5 and dipr["hog_over_quiet"] == 1.25
    assert dipr["rpe_over_kiss"] == 1.0
    report = {
        "date": "2026-12-21",
        "command": "bench_sensors.py --quick",
        "json": "results/x.json",
        "machine": {"uptime_start": "load 1", "uptime_end": "load 2"},
        "rows": rows,
        "notes": ["a note"],
    }
    text = bench_sensors.section(report)
    assert text.startswith(bench_sensors.HEADING)
    row = (
        "| `vlp16/street/10hz` | 25000 | dipr | 100 % | 0/4 | 0 | 2.0 / 0.10 | 0.300 | 40 | 0.50 | 1.25 | 0 |"
    )
    assert row in text
    assert "error: worker exit 1: boom" in text and "- a note" in text
    assert bench_sensors.HEADING in FOREIGN_SECTIONS  # bench_compare keeps it when it rewrites RESULTS.md


def test_unknown_names_are_refused_before_anything_runs(capsys):
    assert bench_sensors.main(["--sensors", "vlp17"]) == 2
    err = capsys.readouterr().err
    assert "unknown sensor 'vlp17'" in err and "vlp16" in err
    assert bench_sensors.main(["--scenes", "moon"]) == 2
    assert "unknown scene 'moon'" in capsys.readouterr().err
