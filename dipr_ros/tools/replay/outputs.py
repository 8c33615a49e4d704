"""The output folder of a replay and the writers in it: poses (TUM, KITTI), the output bag
(/pose, /odometry, /diagnostics; in consecutive mode the clouds and /tf too), pairs.jsonl,
ground truth, summary.json, the plot.

Every file is created inside --out under its own name, never through a symbolic link (a link
where an output goes is refused); a write that fails raises OutputError naming the file, and
what was written before stays readable."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from ...core.errors import DiprError
from ...io import trajectory as traj
from ...io.bag_messages import diagnostic_array, odometry, pointcloud, pose_stamped, tf_message
from ...io.bag_reader import BagReader
from ...io.bag_writer import BagWriter
from ...io.output_files import LineFile, OutputError, OutputFolder, cannot_write, write_atomic
from ...io.ros_types import CLOUD_TYPE, DIAGNOSTIC_ARRAY, ODOMETRY, POSE_STAMPED, TF_MESSAGE
from .options import TF_TOPIC

BAG_DIR = "bag"
POSE_FILES = ("poses_tum.txt", "poses_kitti.txt", "poses_times.txt")
GT_FILES = ("gt_tum.txt", "gt_kitti.txt")
OUTPUT_FILES = POSE_FILES + GT_FILES + ("pairs.jsonl", "summary.json", "trajectory.png")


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
    """`data` as indented JSON, replacing `path` in one step (OutputError when it cannot)."""
    write_atomic(path, json.dumps(data, indent=1, default=json_default))


def prepare_out(folder: OutputFolder, overwrite: bool) -> None:
    """Create the folder; DiprError when an output name there is a symbolic link, or when it
    holds replay outputs already (removed with `overwrite`)."""
    out = folder.root
    if out.exists() and not out.is_dir():
        raise DiprError(f"--out {out}: exists and is not a folder")
    folder.create()
    folder.refuse_links(OUTPUT_FILES + (BAG_DIR,))
    existing = [n for n in OUTPUT_FILES + (BAG_DIR,) if (out / n).exists()]
    if existing:
        if not overwrite:
            raise DiprError(
                f"--out {out} already holds replay outputs ({', '.join(existing)}); "
                f"pass --overwrite to replace them or choose another folder"
            )
        for n in existing:
            p = out / n
            shutil.rmtree(p) if p.is_dir() else p.unlink()


class ReplayOutputs:
    """The files of one replay in `opts.out`, written as the replay goes."""

    def __init__(self, opts):
        self.o = opts
        self.folder = OutputFolder(opts.out)
        prepare_out(self.folder, opts.overwrite)
        self.traj_writer = traj.TrajectoryWriter(*(self.folder.path(n) for n in POSE_FILES))
        try:
            self.bag_writer = self._open_bag(opts)
            self.rows_file = LineFile(self.folder.path("pairs.jsonl"))
        except BaseException:
            self.traj_writer.close()
            raise
        self.gt_written = False
        self.bag_failed = False  # a write to the bag failed: it is checked when closed
        self.clouds = opts.mode == "consecutive" and opts.publish_clouds

    def _open_bag(self, opts) -> BagWriter:
        """The output bag with register_node's topics (odometry in consecutive mode only)."""
        writer = BagWriter(self.folder.path(BAG_DIR), opts.storage)
        writer.add_topic(opts.pose_topic, POSE_STAMPED)
        if opts.mode == "consecutive":
            writer.add_topic(opts.odom_topic, ODOMETRY)
        writer.add_topic(opts.diagnostics_topic, DIAGNOSTIC_ARRAY)
        if opts.mode == "consecutive" and opts.publish_clouds:
            writer.add_topic(TF_TOPIC, TF_MESSAGE)
            writer.add_topic(opts.scan_topic, CLOUD_TYPE)
            writer.add_topic(opts.map_topic, CLOUD_TYPE)
        return writer

    def write_pose(self, bag_t: int, stamp: int, frame: str, child: str, T: np.ndarray, twist=None) -> None:
        """A pose as published: /pose and (consecutive mode) /odometry, then the TUM / KITTI
        lines (which hold the poses that were written whole)."""
        self._bag_write(self.o.pose_topic, bag_t, pose_stamped(stamp, frame, T))
        if self.o.mode == "consecutive":
            lin, ang = twist if twist is not None else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            self._bag_write(self.o.odom_topic, bag_t, odometry(stamp, frame, child, T, lin, ang))
            if self.clouds:
                self._bag_write(TF_TOPIC, bag_t, tf_message(stamp, frame, child, T))
        self.traj_writer.add(int(stamp), T)

    def write_clouds(self, bag_t: int, stamp: int, frame: str, child: str, clouds) -> None:
        """The clouds due of a scan (dipr_ros.app.clouds.Clouds): the registered scan in its
        sensor frame `child`, the local map in the odom frame `frame`."""
        if not self.clouds:
            return
        if clouds.scan is not None:
            self._bag_write(self.o.scan_topic, bag_t, pointcloud(stamp, child, clouds.scan))
        if clouds.local_map is not None:
            self._bag_write(self.o.map_topic, bag_t, pointcloud(stamp, frame, clouds.local_map))

    def write_diagnostics(self, bag_t: int, stamp: int, statuses: list) -> None:
        """A DiagnosticArray of (level, name, message, hardware_id, values) on /diagnostics."""
        self._bag_write(self.o.diagnostics_topic, bag_t, diagnostic_array(stamp, statuses))

    def write_row(self, row: dict) -> None:
        """One line of pairs.jsonl."""
        try:
            self.rows_file.write_line(json.dumps(row, default=json_default))
        except OSError as exc:
            raise OutputError(
                cannot_write(self.rows_file.path, exc, f"the {self.rows_file.lines} row(s) before are kept")
            ) from None

    def flush(self) -> None:
        """Commit what the output bag holds so far."""
        self._bag_do(self.bag_writer.flush)

    def write_summary(self, summary: dict) -> None:
        """summary.json, replaced in one step."""
        write_json_atomic(self.folder.path("summary.json"), summary)

    def write_final_summary(self, summary: dict) -> None:
        """summary.json at the end: in full or, when that does not fit (a full disk), without
        its pair rows (pairs.jsonl holds them); OutputError when neither can be written."""
        try:
            self.write_summary(summary)
        except OutputError as exc:
            note = f"summary.json holds no pair rows (see pairs.jsonl): {exc}"
            self.write_summary({**summary, "pairs": [], "problems": summary["problems"] + [note]})

    def write_png(self, name: str, data: bytes) -> None:
        """A whole binary file (the plot)."""
        self.folder.write_atomic(name, data)

    def close(self) -> list[OutputError]:
        """Close the trajectory files, the bag and pairs.jsonl; the errors of doing so. A bag
        that could not be written or closed is kept only when it reads back intact."""
        errors = []
        for closer in (self.traj_writer.close, self._close_bag, self.rows_file.close):
            try:
                closer()
            except OutputError as exc:  # keep finalising the other outputs
                errors.append(exc)
        if self.bag_failed:
            note = self._keep_bag_if_readable()
            if note:
                errors.append(OutputError(note))
        return errors

    def rewrite_rows(self, rows: list[dict]) -> None:
        """pairs.jsonl again, replaced in one step (the rows now carry their metrics)."""
        self.folder.write_atomic(
            "pairs.jsonl", "".join(json.dumps(r, default=json_default) + "\n" for r in rows)
        )

    def write_gt(self, stamps: list, poses) -> None:
        """gt_tum.txt and gt_kitti.txt."""
        tum, kitti = (self.folder.path(n) for n in GT_FILES)
        traj.write_tum(tum, stamps, poses)
        traj.write_kitti(kitti, poses)
        self.gt_written = True

    # -- the bag ------------------------------------------------------------------------------
    def _bag_write(self, topic: str, bag_t: int, msg) -> None:
        self._bag_do(self.bag_writer.write, topic, bag_t, msg)

    def _bag_do(self, fn, *args) -> None:
        try:
            fn(*args)
        except OutputError:
            self.bag_failed = True
            raise

    def _close_bag(self) -> None:
        self._bag_do(self.bag_writer.close)

    def _keep_bag_if_readable(self) -> str:
        """Remove the bag unless it reads back undamaged with every message its metadata
        counts; '' or what was done."""
        path = self.bag_writer.path
        try:
            with BagReader(path) as reader:
                read = sum(1 for _ in reader.messages())
                if not reader.damaged and read == reader.message_count:
                    return ""
        except DiprError:
            pass
        try:
            shutil.rmtree(path)
        except OSError as exc:
            return (
                f"{path}: the unfinished bag did not read back complete and could not be "
                f"removed ({exc.strerror or exc})"
            )
        return f"{path}: the unfinished bag did not read back complete and has been removed"
