"""What consecutive mode shows of a run besides its poses (ROS-free): the registered scan and the
local map, each throttled by the scans' stamps (register_node publishes them, dipr_replay writes
them to its bag), and the map of every registered scan kept for `~/save_map`
(dipr_ros.core.point_map, written by dipr_ros.io.map_file).

The odometry registers sensor scans, so its poses and its local map are in the frame of the first
scan's sensor; with the extrinsic E = base_T_sensor the published odom frame is the base frame at
the first scan (dipr_ros.ros.frames), where a point p of the odometry's frame is E p.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import DiprError
from ..core.geometry import apply_transform
from ..core.point_map import PointMap
from ..io.map_file import write_map

# register_node's cloud topics (relative: in the node's namespace), dipr_replay's bag too
SCAN_TOPIC = "registered_scan"
MAP_TOPIC = "local_map"


@dataclass
class Clouds:
    """The clouds of one scan that are due (None: off, throttled or nothing to show)."""

    scan: np.ndarray | None = None  # (N, 3) the scan as registered (deskewed), sensor frame
    local_map: np.ndarray | None = None  # (M, 3) the local map, published odom frame


class Throttle:
    """At most one message per `period` seconds of stamps (0: every one); a stamp that goes back
    (a replayed or reset stream) is always due."""

    def __init__(self, period: float):
        self.period = float(period)
        self.last_ns: int | None = None

    def due(self, stamp_ns: int) -> bool:
        last = self.last_ns
        if last is None or stamp_ns < last or stamp_ns - last >= self.period * 1e9:
            self.last_ns = int(stamp_ns)
            return True
        return False


class RunClouds:
    """The clouds of a consecutive-mode run: `update` after every scan, `save_map` on request
    (from another thread: the kept map is guarded by a lock)."""

    def __init__(
        self,
        publish: bool,
        scan_period: float,
        map_period: float,
        keep_map: bool,
        map_voxel: float,
        map_max_points: int,
    ):
        self.map_voxel, self.map_max_points = float(map_voxel), int(map_max_points)
        self._lock = threading.Lock()
        self.map: PointMap | None = None
        self.configure(publish, scan_period, map_period, keep_map)

    def configure(self, publish: bool, scan_period: float, map_period: float, keep_map: bool) -> None:
        """New settings; the throttles start again, the kept map stays unless keep_map is off."""
        self.publish = bool(publish)
        self.scan_throttle, self.map_throttle = Throttle(scan_period), Throttle(map_period)
        with self._lock:
            if not keep_map:
                self.map = None
            elif self.map is None:
                self.map = PointMap(self.map_voxel, self.map_max_points)

    def update(self, outcome, E: np.ndarray | None = None) -> Clouds:
        """The clouds of a consecutive front-end outcome that are due, after putting its scan in
        the kept map (a new trajectory, scan 0, starts a new map: its frame is another)."""
        if outcome.transform is None or outcome.points is None:
            return Clouds()
        E = np.eye(4) if E is None else np.asarray(E, np.float64)
        first = str(outcome.diagnosis.values.get("scan_index")) == "0"
        with self._lock:
            if self.map is not None:
                if first:
                    self.map = PointMap(self.map_voxel, self.map_max_points)
                self.map.insert(outcome.points, E @ outcome.transform)  # odom_T_sensor, published
        if not self.publish:
            return Clouds()
        stamp = outcome.job.stamp_ns
        out = Clouds(scan=outcome.points if self.scan_throttle.due(stamp) else None)
        local = outcome.local_map
        if local is not None and len(local) and self.map_throttle.due(stamp):
            out.local_map = apply_transform(local, E)
        return out

    def save_map(self, path: str) -> tuple[bool, str]:
        """Write the kept map to `path` (.ply or .pcd): (True, what was written) or (False, why
        not); never raises for a bad path or a failed write."""
        with self._lock:
            if self.map is None:
                return False, "keep_map is false: no map is kept (set it true: a map starts at the next scan)"
            if not len(self.map):
                return False, "no registered scan yet: the map is empty"
            points, scans, voxel = self.map.points(), self.map.scans, self.map.voxel_size
        try:
            written = write_map(Path(path).expanduser(), points)
        except (DiprError, OSError, ValueError) as exc:
            return False, f"map not saved: {exc}"
        return True, (
            f"{len(points)} points of {scans} scans (voxel {voxel:g} m) written to {written.resolve()}"
        )
