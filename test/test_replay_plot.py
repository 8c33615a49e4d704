"""dipr_ros.tools.replay.plot: trajectory.png is written by a default install (matplotlib is a
dependency) and shows its three panels: decoded here and checked pixel by pixel."""

from __future__ import annotations

import io

import numpy as np
import pytest

from dipr_ros.io import bag as bagio
from dipr_ros.sim import lidar_drive
from dipr_ros.tools import replay
from dipr_ros.tools.replay.plot import PLOT_FILE, _stage_order, plot_trajectory

CLOUD, GT = "/velodyne_points", "/ground_truth/velodyne_pose"


def _decode(png: bytes) -> np.ndarray:
    """(H, W, 3) floats in [0, 1] of a PNG."""
    import matplotlib.image

    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]


def _panels(img: np.ndarray) -> list[np.ndarray]:
    third = img.shape[1] // 3
    return [img[:, k * third : (k + 1) * third] for k in range(3)]


def _count(panel: np.ndarray, colour) -> int:
    """Pixels within 0.15 of an RGB colour."""
    return int((np.abs(panel - np.asarray(colour)).max(-1) < 0.15).sum())


BLUE, RED, TAB_BLUE, TAB_RED = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.12, 0.47, 0.71), (0.84, 0.15, 0.16)


def _drive(n: int):
    """n poses along a curve 1 m apart, the estimate 5 cm off in y from the middle on."""
    t = np.arange(n, dtype=float)
    ref = np.repeat(np.eye(4)[None], n, 0)
    ref[:, 0, 3], ref[:, 1, 3] = t, 0.05 * t**2
    est = ref.copy()
    est[n // 2 :, 1, 3] += 0.05
    poses = [(int(k * 1e8), est[k]) for k in range(n)]
    rows = [
        {"stamp": k * 0.1, "success": k != 3, "exit_stage": "global" if k % 2 else "local_1"}
        for k in range(1, n)
    ]
    return poses, (est, ref, np.eye(4)), rows


def test_three_panels_with_ground_truth_error_and_stages():
    poses, plot_data, rows = _drive(12)
    png, why = plot_trajectory(poses, plot_data, "se3", "test", rows)
    assert why == "" and png is not None
    img = _decode(png)
    assert img.shape == (400, 1200, 3)  # 15 x 5 inches at 80 dpi
    top, err, stages = _panels(img)
    assert _count(top, BLUE) > 100  # the estimate
    assert _count(err, RED) > 100  # the error line
    assert _count(stages, TAB_BLUE) > 20 and _count(stages, TAB_RED) > 5  # registrations, the failure
    assert _count(err, BLUE) == 0 and _count(top, RED) == 0


def test_without_ground_truth_the_panels_say_so():
    poses, _, _ = _drive(6)
    png, why = plot_trajectory(poses, None, "se3", "no gt", [])
    assert why == ""
    top, err, stages = _panels(_decode(png))
    assert _count(top, BLUE) > 50
    assert _count(err, RED) == 0 and _count(stages, TAB_BLUE) == 0


def test_stage_order():
    assert sorted(["local_10", "global", "local_2", "x"], key=_stage_order) == [
        "global",
        "local_2",
        "local_10",
        "x",
    ]


@pytest.mark.slow
def test_a_default_replay_writes_a_decodable_plot(tmp_path):
    drive = lidar_drive(seed=3, num_scans=4, speed_mps=6.0, rate_hz=2.0, azimuth_steps=300)
    bag = bagio.write_drive_bag(tmp_path / "b", drive).path
    opts = replay.ReplayOptions(
        bag=bag,
        topic=CLOUD,
        out=tmp_path / "o",
        gt_topic=GT,
        progress=False,
        overrides={"pipeline.max_local_iterations": 0},
    )
    summary = replay.replay(opts)
    assert summary["plot"] == PLOT_FILE and summary["outputs"]["plot"] == PLOT_FILE
    assert not [p for p in summary["problems"] if "plot" in p]
    top, err, stages = _panels(_decode((tmp_path / "o" / PLOT_FILE).read_bytes()))
    assert _count(top, BLUE) > 50 and _count(err, RED) > 20 and _count(stages, TAB_BLUE) > 10
