"""dipr_eval and dipr_demo on simulated data written in the shared pairs.json format."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from dipr_ros.sim import lidar_pair
from dipr_ros.tools import demo
from dipr_ros.tools import eval as dipr_eval
from dipr_ros.tools.datasets import read_pairs, read_samples


@pytest.fixture(scope="module")
def pairs_json(tmp_path_factory):
    """Two simulated LiDAR pairs laid out like ../shared/data/<set>/ (pairs.json + clouds/*.npy)."""
    root = tmp_path_factory.mktemp("simset")
    (root / "clouds").mkdir()
    pairs = []
    for i, seed in enumerate((3, 4)):
        p = lidar_pair(seed=seed, baseline=5.0, max_yaw_deg=30.0)
        np.save(root / "clouds" / f"s{i}.npy", p["source"])
        np.save(root / "clouds" / f"t{i}.npy", p["target"])
        pairs.append(
            {
                "id": f"pair{i}",
                "target": f"clouds/t{i}.npy",
                "source": f"clouds/s{i}.npy",
                "T_target_source": p["T_target_source"].tolist(),
                "benchmark": "KITTI",
                "overlap": None,
                "notes": "",
            }
        )
    (root / "pairs.json").write_text(
        json.dumps({"name": "simset", "kind": "lidar", "units": "m", "pairs": pairs})
    )
    return root / "pairs.json"


@pytest.mark.slow
def test_read_pairs(pairs_json):
    samples = read_pairs(pairs_json)
    assert [s.id for s in samples] == ["pair0", "pair1"]
    assert samples[0].source.shape[1] == 3 and samples[0].T_target_source.shape == (4, 4)
    assert read_pairs(pairs_json.parent)[1].id == "pair1"  # a folder works too


@pytest.mark.slow
def test_read_samples_sim_spec_and_errors():
    s = read_samples("sim:lidar:1:2")
    assert len(s) == 1 and s[0].benchmark == "KITTI" and s[0].dataset == "sim_lidar_s2"
    with pytest.raises(ValueError, match="sim:lidar:N"):
        read_samples("sim:lidar:x")
    with pytest.raises(ValueError, match="cannot read pairs file"):
        read_pairs("/nonexistent/pairs.json")


def test_dipr_eval_json_schema(pairs_json, tmp_path, capsys):
    out = tmp_path / "report.json"
    assert dipr_eval.main([str(pairs_json), "--json", str(out), "--max-iterations", "1"]) == 0
    report = json.loads(out.read_text())
    assert len(report["pairs"]) == 2
    for row in report["pairs"]:
        for key in (
            "dataset",
            "id",
            "benchmark",
            "rre_deg",
            "rte_m",
            "rmse_m",
            "success",
            "time_s",
            "exit_stage",
            "stages",
        ):
            assert key in row
        assert row["success"] and row["rre_deg"] < 5 and row["rte_m"] < 2
        assert row["exit_stage"] in ("global", "local_1")
    summary = report["summary"]["simset"]
    assert summary["n"] == 2 and summary["rr"] == 1.0
    assert set(summary) >= {"n", "rr", "median_rre_deg", "median_rte_m", "median_time_s"}
    printed = capsys.readouterr().out
    assert "pair0" in printed and "100.0%" in printed


@pytest.mark.slow
def test_dipr_eval_no_classifier_runs_every_stage(pairs_json, tmp_path):
    out = tmp_path / "r.json"
    assert (
        dipr_eval.main([str(pairs_json), "--no-classifier", "--max-iterations", "2", "--json", str(out)]) == 0
    )
    rows = json.loads(out.read_text())["pairs"]
    assert all(len(r["stages"]) == 3 and r["exit_stage"] == "local_2" for r in rows)


def test_dipr_eval_bad_arguments(pairs_json, capsys):
    assert dipr_eval.main(["/nonexistent/pairs.json"]) == 2
    assert "error" in capsys.readouterr().err
    assert dipr_eval.main([str(pairs_json), "--set", "lgr.topk=0"]) == 2
    assert "lgr.topk" in capsys.readouterr().err
    assert dipr_eval.main([str(pairs_json), "--set", "nokey"]) == 2


@pytest.mark.slow
def test_demo_reports_errors_and_exit_stages(capsys, tmp_path):
    out = tmp_path / "demo.json"
    assert demo.main(["--scans", "3", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "RR 100.0%" in text and "exit stages" in text and "drift" in text
    report = json.loads(out.read_text())
    assert report["summary"]["pairs"] == 2
    assert report["summary"]["median_rte_m"] < 0.5


@pytest.mark.slow
def test_core_imports_without_rclpy():
    code = (
        "import sys, dipr_ros.core, dipr_ros.sim, dipr_ros.tools.eval; "
        "assert 'rclpy' not in sys.modules, 'rclpy imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.learned
def test_learned_matcher_uses_the_shipped_weights_or_refuses(pairs_json, capsys, monkeypatch, tmp_path):
    import dipr_ros.network.matcher as learned

    if learned.default_weights("kitti") is not None:  # the shipped checkpoint registers the sim pairs
        out = tmp_path / "learned.json"
        assert dipr_eval.main([str(pairs_json), "--matcher", "learned", "--json", str(out)]) == 0
        rows = json.loads(out.read_text())["pairs"]
        assert len(rows) == 2 and all(r["success"] for r in rows)
    monkeypatch.setattr(learned, "SHIPPED_WEIGHTS", {})  # a preset without shipped weights
    capsys.readouterr()
    assert dipr_eval.main([str(pairs_json), "--matcher", "learned"]) == 2
    assert "trained weights" in capsys.readouterr().err
