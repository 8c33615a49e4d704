"""dipr_eval's folder pair spec: a folder of scans with a KITTI `poses.txt` (pose i at scan i;
with a `calib.txt` beside it, its Tr moves camera poses to the LiDAR frame) gives the consecutive
pairs (scan i + 1 into scan i) with T_target_source = P_i^-1 P_(i+1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import ReaderError
from .clouds import load_cloud
from .poses import read_kitti_poses
from .sources import scan_files

POSES_FILE, CALIB_FILE = "poses.txt", "calib.txt"


def is_pair_folder(path: Path) -> bool:
    return path.is_dir() and not (path / "pairs.json").exists() and (path / POSES_FILE).is_file()


def folder_pairs(folder: str | Path) -> list[tuple]:
    """(id, source (N, 3), target (M, 3), T_target_source) of each consecutive pair of `folder`
    (ReaderError naming the file that fails); dipr_ros.io.pairs makes them PairSamples."""
    folder = Path(folder)
    files = scan_files(folder)
    calib = folder / CALIB_FILE
    poses = read_kitti_poses(folder / POSES_FILE, calib if calib.is_file() else None)
    if len(poses) < len(files):
        raise ReaderError(f"{POSES_FILE}: {len(poses)} poses for {len(files)} scans in {folder}")
    clouds = [load_cloud(f)[0] for f in files]
    return [
        (
            f"{files[i].stem}<-{files[i + 1].stem}",
            clouds[i + 1],
            clouds[i],
            np.linalg.inv(poses[i]) @ poses[i + 1],
        )
        for i in range(len(files) - 1)
    ]
