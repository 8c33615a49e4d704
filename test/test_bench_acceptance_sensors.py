"""benchmarks/bench_acceptance_sensors.py: leave-one-sensor-out fitting and scoring on made-up rows
(no registration), and the RESULTS.md section."""

from __future__ import annotations

import bench_acceptance_sensors as bas


def _row(sensor, right, sc_fraction, sc_ratio, overlap=0.9, inlier_ratio=0.1):
    return {
        "sensor": sensor,
        "group": "g",
        "right": right,
        "today": True,
        "has_gt": right,
        "sc_fraction": sc_fraction,
        "sc_ratio": sc_ratio,
        "inlier_ratio": inlier_ratio,
        "overlap": overlap,
        "constraint": 0.3,
        "fine_points": [1000, 1200],
    }


def _rows():
    # sensor "dense": right results with large sc_fraction; "sparse": right ones with a small
    # sc_fraction (many fine points), wrong ones in between: only sc_ratio separates both
    rows = [_row("dense", True, 0.30, 0.50) for _ in range(5)]
    rows += [_row("dense", False, 0.04, 0.05, overlap=0.5) for _ in range(3)]
    rows += [_row("sparse", True, 0.02, 0.45) for _ in range(5)]
    rows += [_row("sparse", False, 0.03, 0.04, overlap=0.5) for _ in range(3)]
    rows += [{"sensor": "sparse", "group": "g", "refused": "too few points"}]
    return rows


def test_leave_one_sensor_out():
    rows = _rows()
    today = bas.leave_one_out(rows, ("sc_fraction",))
    # fitted on "dense" alone: sc_fraction >= ~0.27 refuses every right result of "sparse"
    assert today["sparse"]["score"]["accepted_right"] == 0
    assert today["sparse"]["score"]["false_accepts"] == 0
    invariant = bas.leave_one_out(rows, ("sc_ratio",))
    for sensor in ("dense", "sparse"):
        s = invariant[sensor]["score"]
        assert (s["false_accepts"], s["accepted_right"], s["right"]) == (0, 5, 5), sensor


def test_report_and_section():
    rows = _rows()
    result = bas.report_rows(rows)
    assert result["per_sensor"]["sparse"]["right"] == 5 and result["per_sensor"]["sparse"]["pairs"] == 8
    report = {
        "date": "2026-12-21",
        "command": "bench_acceptance_sensors.py --quick",
        "json_name": "x.json",
        "steps": [1, 3],
        "result": result,
    }
    text = bas.section(report)
    assert text.startswith(bas.HEADING) and "`sparse`" in text and "`dense`" in text


def test_bench_compare_keeps_the_section():
    from compare_report import FOREIGN_SECTIONS

    assert bas.HEADING in FOREIGN_SECTIONS
