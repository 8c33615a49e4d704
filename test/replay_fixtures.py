"""What the dipr_replay tests share (test helper): the simulated drive and its bags (fixtures), the
topics, a fast replay and the summary."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dipr_ros.io import bag as bagio
from dipr_ros.sim import lidar_drive
from dipr_ros.tools import replay

CLOUD, GT = "/velodyne_points", "/ground_truth/velodyne_pose"
FAST = ["--max-iterations", "0"]  # global stage only: the damage tests need results, not accuracy


@pytest.fixture(scope="module", name="drive")
def replay_drive():
    """5 simulated HDL-64 sweeps (500 columns, ~30k points) 3 m apart, at 2 Hz."""
    return lidar_drive(seed=3, num_scans=5, speed_mps=6.0, rate_hz=2.0, azimuth_steps=500)


@pytest.fixture(scope="module", name="bags")
def replay_bags(drive, tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    return {st: bagio.write_drive_bag(root / st, drive, st) for st in ("sqlite3", "mcap")}


def _run(argv, capsys):
    rc = replay.main([str(a) for a in argv] + ["--no-progress", "--no-plot"])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())
