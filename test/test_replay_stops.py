"""dipr_replay when a run stops early or loses track: Ctrl-C in the process and by SIGINT keep the
outputs so far; re-anchors after failed steps are reported."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from replay_fixtures import CLOUD, FAST, GT, _run, _summary, replay_bags, replay_drive  # noqa: F401 (fixtures)

from dipr_ros.io import bag as bagio
from dipr_ros.io import trajectory as traj
from dipr_ros.tools import replay

from data_paths import REPO

# ---------------------------------------------------------------------------------------------
# Ctrl-C


def test_interrupt_keeps_outputs(bags, tmp_path):
    def hook(index, row):
        if index == 1:
            raise KeyboardInterrupt

    opts = replay.ReplayOptions(
        bag=bags["sqlite3"].path,
        topic=CLOUD,
        out=tmp_path / "o",
        gt_topic=GT,
        progress=False,
        overrides={"pipeline.max_local_iterations": 0},
    )
    s = replay.replay(opts, hooks={"after_scan": hook})
    assert s["status"] == "interrupted" and _summary(tmp_path / "o")["status"] == "interrupted"
    assert s["counts"]["poses"] == 2 and s["counts"]["pairs"] == 1
    assert len(traj.read_tum(tmp_path / "o" / "poses_tum.txt")) == 2
    assert len((tmp_path / "o" / "pairs.jsonl").read_text().splitlines()) == 1
    with bagio.BagReader(tmp_path / "o" / "bag") as r:
        assert r.topics["/pose"].count == 2 and r.topics["/diagnostics"].count == 2
    # the GT of scan 1, recorded just after it, is read after the interruption
    assert s["metrics"]["pairs_with_gt"] == 1 and s["metrics"]["ate_m"]["n"] == 2
    assert s["plot"] == "trajectory.png" and (tmp_path / "o" / "trajectory.png").is_file()


@pytest.mark.slow
def test_sigint_subprocess_keeps_outputs(bags, tmp_path):
    out = tmp_path / "o"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dipr_ros.tools.replay",
            str(bags["mcap"].path),
            "--topic",
            CLOUD,
            "--out",
            str(out),
            "--no-progress",
            "--max-iterations",
            "0",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        rows = out / "pairs.jsonl"
        while time.monotonic() < deadline and proc.poll() is None:
            if rows.exists() and rows.read_text().count("\n") >= 1:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "replay ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stdout + stderr
    s = _summary(out)
    assert s["status"] == "interrupted" and "interrupted" in stdout
    n = s["counts"]["poses"]
    assert 2 <= n < 5
    assert len(traj.read_tum(out / "poses_tum.txt")) == n
    with bagio.BagReader(out / "bag") as r:
        assert not r.damaged and r.topics["/pose"].count == n


def test_replay_reports_tracking_lost(bags, tmp_path, capsys):
    """Every registration rejected, no map to search: with max_failures 2 scans 2 and 4 re-anchor
    (tracking lost twice); the summary, the rows, the problems and the table say so, and the
    trajectory keeps its poses across the gaps (0, 2 and 4)."""
    strict = ["--set", "acceptance.min_sc_fraction=1.0", "--set", "odometry.local_map.enabled=false"]
    strict += ["--set", "odometry.max_failures=2"]
    out = tmp_path / "o"
    rc, stdout, _ = _run([bags["sqlite3"].path, "--topic", CLOUD, "--out", out] + FAST + strict, capsys)
    assert rc == 0
    s = _summary(out)
    t = s["tracking"]
    assert t["tracking_lost"] == 2 and t["steps_failed"] == 4
    assert t["recovered"] == {"no_prior": 0, "previous_scan": 0, "local_map": 0}
    assert [(g["last_tracked_index"], g["reanchor_index"], g["scans_without_pose"]) for g in t["gaps"]] == [
        (0, 2, 1),
        (2, 4, 1),
    ]
    rows = [json.loads(line) for line in (out / "pairs.jsonl").read_text().splitlines()]
    assert [r.get("recovery", "") for r in rows] == ["", "reanchor", "", "reanchor"]
    assert [r["target_index"] for r in rows] == [0, 0, 2, 2]
    assert sum("tracking lost" in p for p in s["problems"]) == 2
    assert s["counts"]["poses"] == 3 and len(traj.read_tum(out / "poses_tum.txt")) == 3
    assert "2 tracking lost (re-anchored): gaps 0..2, 2..4" in stdout and "REANCHOR" in stdout
