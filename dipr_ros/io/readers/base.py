"""What every reader gives: `Scan` (one cloud with its stamp), `ReaderError` (one line naming the
file and the field), and the virtual topics under which non-bag inputs reach dipr_replay."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..ros_types import BagError

# the topics a folder of scans and a ground-truth file appear under in dipr_replay
SCAN_TOPIC = "/points"
TARGET_TOPIC = "/target_points"  # pair mode: the second folder
GT_TOPIC = "/ground_truth"
DEFAULT_FRAME = "lidar"


class ReaderError(BagError):
    """A scan, stamp or pose file that cannot be used: one line naming the file and the field."""


@dataclass
class Scan:
    """One cloud: finite or not, as the file holds it (the decoder drops non-finite points)."""

    stamp_ns: int
    points: np.ndarray  # (N, 3) float32
    intensity: np.ndarray | None = None  # (N,) float32
    frame_id: str = DEFAULT_FRAME
    path: Path | None = None


def check_points(path: Path, xyz: np.ndarray, intensity: np.ndarray | None) -> tuple:
    """(xyz (N, 3) float32, intensity (N,) float32 or None) or ReaderError naming the file."""
    xyz = np.ascontiguousarray(xyz, dtype=np.float32)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ReaderError(f"{path.name}: points have shape {xyz.shape}; expected (N, 3) x, y, z")
    if len(xyz) == 0:
        raise ReaderError(f"{path.name}: no points")
    if intensity is not None:
        intensity = np.ascontiguousarray(intensity, dtype=np.float32).reshape(-1)
        if len(intensity) != len(xyz):
            raise ReaderError(
                f"{path.name}: field 'intensity' has {len(intensity)} values for {len(xyz)} points"
            )
    return xyz, intensity
