"""benchmarks/bench_learned.py smoke run: one simulated LiDAR pair through both matchers and one
pair per network configuration in worker subprocesses, with the shipped checkpoint."""

import importlib.util
import json
from pathlib import Path

import pytest

from dipr_ros.network.matcher import default_weights

pytestmark = pytest.mark.learned

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(default_weights("kitti") is None, reason="no shipped kitti checkpoint")
def test_bench_learned_smoke(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_learned", ROOT / "benchmarks" / "bench_learned.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    w = str(default_weights("kitti"))
    out = tmp_path / "learned.json"
    assert (
        mod.main(
            [
                "--data",
                str(tmp_path / "no_data"),
                "--sim-lidar",
                "1",
                "--sim-rgbd",
                "0",
                "--config-sim",
                "1",
                "--repeat",
                "1",
                "--threads",
                "1",
                "--3dmatch-weights",
                "",
                "--geo-kitti-weights",
                w,
                "--json",
                str(out),
            ]
        )
        == 0
    )
    rep = json.loads(out.read_text())
    sbs = rep["side_by_side"]["sim_lidar_1"]
    assert sbs["fpfh"]["n"] == 1 and sbs["fpfh"]["rr"] == 1.0
    assert sbs["learned"]["n"] == 1 and sbs["learned"]["median_time_s"] > 0
    kitti = rep["configurations"]["KITTI"]
    assert kitti["dipr"]["summary"]["n"] == 1 and kitti["dipr"]["working_mib"] >= 0
    assert kitti["dipr"]["peak_rss_mib"] > kitti["dipr"]["rss_loaded_mib"] > 50
    assert kitti["ratio_time_geo_over_dipr"] > 0
    assert rep["configurations"]["3DMatch"]["dipr"] == {"skipped": "no weights"}
