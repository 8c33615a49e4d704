"""benchmarks/bench_compare.py: a smoke run without the anchors."""

from __future__ import annotations

import datetime
import json

import pytest

import bench_compare

pytestmark = pytest.mark.slow  # runs the benchmark script


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """One tiny run: 2 simulated LiDAR pairs, a 12-scan drive with one 3-scan gap, the classifier
    ablation, no anchors, no real data, a missing checkpoint."""
    out = tmp_path_factory.mktemp("bench")
    rc = bench_compare.main(
        [
            "--quick",
            "--no-anchors",
            "--sim-lidar",
            "2",
            "--sim-rgbd",
            "0",
            "--odometry-scans",
            "12",
            "--gaps",
            "3",
            "--data",
            str(out / "no_data"),
            "--weights",
            str(out / "missing.pt"),
            "--ablations",
            "classifier",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    report = json.loads((out / f"{datetime.date.today()}.json").read_text())
    return out, report


@pytest.mark.slow
def test_smoke_pairs(smoke):
    _, report = smoke
    dipr = report["pairs"]["sim_lidar"]["dipr_fpfh"]
    s = dipr["summary"]
    assert s["n"] == 2 and s["rr"] == 1.0 and s["errors"] == 0
    assert 0 < s["time_median_s"] <= s["time_p90_s"] < 120
    assert s["time_ratio_vs_dipr_fpfh"] == 1.0  # its own median over itself: x / x is exactly 1
    assert 0 <= s["rre_median_deg"] < 5 and 0 <= s["rte_median_m"] < 2
    assert dipr["peak_rss_mib"] >= dipr["baseline_rss_mib"] > 0
    assert [r["success"] for r in dipr["pairs"]] == [True, True]
    assert all(r["time_s"] > 0 and r["info"]["exit_stage"] != "failed" for r in dipr["pairs"])
    assert report["methods"] == ["dipr_fpfh"]
    # the 1-12 m / 90 deg pairs are not solved by doing nothing
    assert report["identity"]["sim_lidar"]["rr"] < 1.0


def test_smoke_notes_list_what_was_skipped(smoke):
    _, report = smoke
    notes = "\n".join(report["notes"])
    for m in ("small_gicp", "kiss_icp", "o3d_ransac", "o3d_ransac_icp"):
        assert m in notes
    assert "--no-anchors" in notes
    assert "real data skipped" in notes
    assert "missing.pt" in notes  # the unreadable checkpoint: dipr_learned skipped
    assert "dipr_learned" not in report["pairs"]["sim_lidar"]


def test_smoke_odometry(smoke):
    _, report = smoke
    odo = report["odometry"]["dipr_fpfh"]
    assert report["drive"]["gaps"] == [[6, 7, 8]] and len(report["drive"]["kept"]) == 9
    assert odo["frames"] == 9 and len(odo["gaps"]) == 1
    gap = odo["gaps"][0]
    assert gap["dropped"] == 3 and gap["gt_step_m"] == pytest.approx(4.0, abs=0.1)
    assert gap["ok"] and odo["gap_steps_ok"] == 1
    assert 0 <= odo["translation_drift_pct"] < 20 and odo["ate_m"]["rmse"] < 1.0
    assert odo["frame_time_median_s"] > 0


def test_smoke_ablations_and_markdown(smoke):
    out, report = smoke
    table = report["ablations"]["sim_lidar"]["variants"]
    assert set(table) == {"default", "classifier_off"}
    assert table["default"]["rr"] == 1.0 and table["default"]["time_ratio_vs_default"] == 1.0
    assert table["classifier_off"]["n"] == 2
    assert table["classifier_off"]["mean_stages_run"] >= table["default"]["mean_stages_run"]
    md = (out / "RESULTS.md").read_text()
    assert "| DIPR (fpfh) | 100 % |" in md
    assert "## Skipped / notes" in md and "## Odometry" in md and "## Ablations" in md
    assert "3 dropped from #6" in md
