"""benchmarks/bench_realtime.py: a quick run (DIPR only, no node, no CPU hog) and its report.

The script runs as a subprocess, the way `make bench-realtime` runs it. Nothing here asserts on
timing; the real-data parts are checked only where ../shared/data is present."""

from __future__ import annotations

import datetime
import json
import subprocess
import sys

import pytest

from data_paths import REPO, shared_data_root

pytestmark = pytest.mark.slow  # runs the benchmark script

PREVIOUS = "# Registration benchmark\n\n## Pair registration\n\nkept as it was\n"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """One quick run into a folder whose RESULTS.md already has another section."""
    out = tmp_path_factory.mktemp("realtime")
    (out / "RESULTS.md").write_text(PREVIOUS)
    cmd = [
        sys.executable,
        "benchmarks/bench_realtime.py",
        "--quick",
        "--no-anchors",
        "--no-node",
        "--variants",
        "dipr",
        "--pair-variants",
        "pair_t1",
        "--data",
        str(shared_data_root()),
        "--out",
        str(out),
    ]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads((out / f"realtime_{datetime.date.today()}.json").read_text())
    return out, report, proc.stdout


def test_settings_and_machine(smoke):
    _, report, _ = smoke
    assert report["mode"] == "quick" and "--quick" in report["command"]
    assert "load average" in report["machine"]["uptime_start"]
    assert "load average" in report["machine"]["uptime_end"]
    assert len(report["machine"]["loadavg_start"]) == 3
    s = report["settings"]
    assert list(s["dipr_variant_table"]) == ["dipr"] and s["hog"] is False and s["node"] is False
    assert s["anchors"] == [] and s["gate_tolerance_m_deg"] == [0.5, 2.0]
    assert report["node"] == {}


def test_simulated_sequences(smoke):
    _, report, _ = smoke
    seqs = {s["name"]: s for s in report["sequences"]}
    assert seqs["sim"]["frames"] == 10 and seqs["sim"]["gaps"] == [] and seqs["sim"]["hog"]
    gapped = seqs["sim_gaps"]
    assert gapped["gaps"] == [[5, 6, 7]] and gapped["frames"] == 7
    assert [j["slot"] for j in gapped["jumps"]] == [2] and gapped["gate"] and not gapped["hog"]


def test_dipr_runs(smoke):
    _, report, _ = smoke
    run = report["odometry"]["sim"]["dipr"]
    assert set(run) == {"quiet", "ratios"}  # --quick: no CPU hog
    quiet = run["quiet"]
    assert len(quiet["frames"]) == 10 and quiet["threads_in_use"]["torch"] == 1
    assert all(isinstance(f["frame_s"], float) and isinstance(f["decode_s"], float) for f in quiet["frames"])
    t, a = quiet["timing"], quiet["accuracy"]
    assert t["frames"] == 9 and isinstance(t["frame_median_s"], float)
    assert a["steps"] == 9 and a["steps_ok"] == 9 and a["rpe_t_median_m"] is not None
    assert a["translation_drift_pct"] is not None and a["ate_m"]["rmse"] is not None
    gapped = report["odometry"]["sim_gaps"]["dipr"]["quiet"]["accuracy"]
    assert len(gapped["gaps"]) == 1 and gapped["gaps"][0]["dropped"] == 3
    assert gapped["steps"] == 5  # 7 frames, the jump left out
    assert [j["outcome"] in ("rejected", "accepted, right", "accepted, wrong") for j in gapped["jumps"]] == [
        True
    ]


def test_gate_check(smoke):
    _, report, _ = smoke
    gate = report["gate_check"]["sim_gaps"]["dipr"]
    assert gate["steps"] == 6 and len(gate["rows"]) == 6
    # plain ScanOdometry is the full pipeline itself: it can never disagree with it
    assert gate["violations"] == 0 and gate["missed"] == 0
    assert gate["accepted"] == sum(r["accepted"] for r in gate["rows"])


def test_markdown_section_added_and_rest_kept(smoke):
    out, _, stdout = smoke
    text = (out / "RESULTS.md").read_text()
    assert text.startswith(PREVIOUS.rstrip())
    assert text.count("## Real-time front-end") == 1 and "### Per-frame time" in text
    assert "### Gate check" in text and "| DIPR defaults (1 thread, gated prior, local map) |" in text
    assert "## Real-time front-end" in stdout  # the tables are printed too


def test_real_parts(smoke):
    _, report, _ = smoke
    if not (shared_data_root() / "rosbag_kitti_raw22" / "metadata.yaml").is_file():
        pytest.skip(f"real data not available under {shared_data_root()}")
    raw = report["odometry"]["raw22"]["dipr"]["quiet"]
    assert len(raw["frames"]) == 3 and raw["accuracy"]["steps"] == 2
    pair = report["pair_mode"]["pair_t1"]["quiet"]
    assert pair["summary"]["n"] == 1 and pair["summary"]["rr"] == 1.0
