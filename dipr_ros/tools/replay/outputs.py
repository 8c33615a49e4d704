"""The output folder of a replay and the writers in it: poses (TUM, KITTI), the output bag
(/pose, /odometry, /diagnostics), pairs.jsonl, ground truth, summary.json."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from ...core.errors import DiprError
from ...io import trajectory as traj
from ...io.bag_messages import diagnostic_array, odometry, pose_stamped
from ...io.bag_writer import BagWriter
from ...io.ros_types import DIAGNOSTIC_ARRAY, ODOMETRY, POSE_STAMPED

BAG_DIR = "bag"
OUTPUT_FILES = ("poses_tum.txt", "poses_kitti.txt", "poses_times.txt", "gt_tum.txt",
                "gt_kitti.txt", "pairs.jsonl", "summary.json", "trajectory.png")


def json_default(o):
    """JSON of the numpy scalars and arrays in summaries and rows."""
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def write_json_atomic(path: Path, data) -> None:
    """`data` as indented JSON, replacing `path` in one step."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=json_default))
    os.replace(tmp, path)


def prepare_out(out: Path, overwrite: bool) -> None:
    """Create `out`; DiprError when it holds replay outputs already (removed with `overwrite`)."""
    if out.exists() and not out.is_dir():
        raise DiprError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    existing = [n for n in OUTPUT_FILES + (BAG_DIR,) if (out / n).exists()]
    if existing:
        if not overwrite:
            raise DiprError(f"--out {out} already holds replay outputs ({', '.join(existing)}); "
                            f"pass --overwrite to replace them or choose another folder")
        for n in existing:
            p = out / n
            shutil.rmtree(p) if p.is_dir() else p.unlink()


class ReplayOutputs:
    """The files of one replay in `opts.out`, written as the replay goes."""

    def __init__(self, opts):
        self.o = opts
        self.out = opts.out
        prepare_out(self.out, opts.overwrite)
        self.traj_writer = traj.TrajectoryWriter(self.out / "poses_tum.txt",
                                                 self.out / "poses_kitti.txt",
                                                 self.out / "poses_times.txt")
        self.bag_writer = BagWriter(self.out / BAG_DIR, opts.storage)
        self.bag_writer.add_topic(opts.pose_topic, POSE_STAMPED)
        if opts.mode == "consecutive":  # as the node: odometry in consecutive mode only
            self.bag_writer.add_topic(opts.odom_topic, ODOMETRY)
        self.bag_writer.add_topic(opts.diagnostics_topic, DIAGNOSTIC_ARRAY)
        self.rows_file = open(self.out / "pairs.jsonl", "w", encoding="utf-8")

    def path(self, name: str) -> Path:
        """Where output `name` goes."""
        return self.out / name

    def write_pose(self, bag_t: int, stamp: int, frame: str, child: str, T: np.ndarray,
                   twist=None) -> None:
        """A pose as published: TUM / KITTI lines, /pose and (consecutive mode) /odometry."""
        self.traj_writer.add(int(stamp), T)
        self.bag_writer.write(self.o.pose_topic, bag_t, pose_stamped(stamp, frame, T))
        if self.o.mode == "consecutive":
            lin, ang = twist if twist is not None else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            self.bag_writer.write(self.o.odom_topic, bag_t,
                                  odometry(stamp, frame, child, T, lin, ang))

    def write_diagnostics(self, bag_t: int, stamp: int, statuses: list) -> None:
        """A DiagnosticArray of (level, name, message, hardware_id, values) on /diagnostics."""
        self.bag_writer.write(self.o.diagnostics_topic, bag_t, diagnostic_array(stamp, statuses))

    def write_row(self, row: dict) -> None:
        """One line of pairs.jsonl."""
        self.rows_file.write(json.dumps(row, default=json_default) + "\n")
        self.rows_file.flush()

    def flush(self) -> None:
        """Commit what the output bag holds so far."""
        self.bag_writer.flush()

    def write_summary(self, summary: dict) -> None:
        """summary.json, replaced in one step."""
        write_json_atomic(self.out / "summary.json", summary)

    def close(self) -> list[str]:
        """Close the trajectory files, the bag and pairs.jsonl; the problems of doing so."""
        problems = []
        for closer in (self.traj_writer.close, self.bag_writer.close, self.rows_file.close):
            try:
                closer()
            except Exception as exc:  # noqa: BLE001 - keep finalising the other outputs
                problems.append(f"closing an output failed: {exc}")
        return problems

    def rewrite_rows(self, rows: list[dict]) -> None:
        """pairs.jsonl again, replaced in one step (the rows now carry their metrics)."""
        tmp = self.out / "pairs.jsonl.tmp"
        tmp.write_text("".join(json.dumps(r, default=json_default) + "\n" for r in rows))
        os.replace(tmp, self.out / "pairs.jsonl")

    def write_gt(self, stamps: list, poses) -> None:
        """gt_tum.txt and gt_kitti.txt."""
        traj.write_tum(self.out / "gt_tum.txt", stamps, poses)
        traj.write_kitti(self.out / "gt_kitti.txt", poses)

    def has_gt(self) -> bool:
        """Whether gt_tum.txt was written."""
        return (self.out / "gt_tum.txt").exists()
