"""Ground truth and stamps from text files: KITTI pose files (12 numbers a line, camera poses
moved into the LiDAR frame with a calib.txt's Tr), TUM files (t x y z qx qy qz qw) and KITTI
times.txt (one stamp in seconds a line). Each bad line is a ReaderError naming file, line, field."""

from __future__ import annotations

from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from ...core.geometry import quaternion_to_rotation
from .base import ReaderError

GT_FORMATS = ("auto", "kitti", "tum")
_TUM_FIELDS = "t x y z qx qy qz qw"


def _lines(path: Path):
    """(line number, numbers) of each data line of a text file (blank and '#' lines skipped)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ReaderError(f"{path}: cannot be read ({type(exc).__name__}: {exc})") from None
    for no, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            tokens = line.replace(",", " ").split()
            yield no, [float(v) for v in tokens], tokens[0]
        except ValueError:
            bad = next(v for v in line.replace(",", " ").split() if not _is_number(v))
            raise ReaderError(f"{path.name}: line {no}: {bad!r} is not a number") from None


def _is_number(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def seconds_to_ns(text: str) -> int:
    """Nanoseconds of a decimal string of seconds, exactly ('1317646000.1' is 1317646000100000000)."""
    return int((Decimal(text) * 1_000_000_000).to_integral_value())


def read_times(path: str | Path) -> list[int]:
    """The stamps (ns, exact) of a times.txt: the first number of each line, in seconds."""
    path = Path(path)
    out = [_first_ns(path, no, first) for no, _, first in _lines(path)]
    if not out:
        raise ReaderError(f"{path.name}: no stamps (expected one time in seconds a line)")
    return out


def _first_ns(path: Path, no: int, line: str) -> int:
    try:
        return seconds_to_ns(line)
    except (InvalidOperation, ValueError):
        raise ReaderError(f"{path.name}: line {no}: {line!r} is not a time in seconds") from None


def read_calib(path: str | Path) -> np.ndarray:
    """Tr (4x4, velodyne -> camera 0) of a KITTI calib.txt ('Tr:' or 'Tr_velo_to_cam:', 12 numbers)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ReaderError(f"{path}: cannot be read ({type(exc).__name__}: {exc})") from None
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key.strip() in ("Tr", "Tr_velo_to_cam"):
            try:
                vals = [float(v) for v in rest.split()]
            except ValueError:
                raise ReaderError(
                    f"{path.name}: field '{key.strip()}' holds a value that is not a number"
                ) from None
            if len(vals) != 12:
                raise ReaderError(
                    f"{path.name}: field '{key.strip()}' has {len(vals)} numbers; expected 12 (3x4 row-major)"
                )
            T = np.eye(4)
            T[:3, :4] = np.reshape(vals, (3, 4))
            return T
    raise ReaderError(f"{path.name}: field 'Tr' missing; expected a KITTI calib.txt line 'Tr: <12 numbers>'")


def detect_format(path: str | Path) -> str:
    """'kitti' (12 numbers a line) or 'tum' (8), from the first data line."""
    path = Path(path)
    for no, vals, _ in _lines(path):
        if len(vals) == 12:
            return "kitti"
        if len(vals) == 8:
            return "tum"
        raise ReaderError(
            f"{path.name}: line {no}: {len(vals)} numbers; expected 12 (KITTI 3x4 pose) "
            f"or 8 (TUM {_TUM_FIELDS})"
        )
    raise ReaderError(f"{path.name}: no poses")


def read_kitti_poses(path: str | Path, calib: str | Path | None = None) -> list[np.ndarray]:
    """The 4x4 poses of a KITTI pose file; with `calib` (calib.txt), the camera poses moved to the
    LiDAR frame: Tr^-1 P Tr."""
    path = Path(path)
    poses = []
    for no, vals, _ in _lines(path):
        if len(vals) != 12:
            raise ReaderError(
                f"{path.name}: line {no}: {len(vals)} numbers; expected 12 (KITTI 3x4 row-major)"
            )
        T = np.eye(4)
        T[:3, :4] = np.reshape(vals, (3, 4))
        poses.append(T)
    if not poses:
        raise ReaderError(f"{path.name}: no poses")
    if calib is not None:
        Tr = read_calib(calib)
        Tr_inv = np.linalg.inv(Tr)
        poses = [Tr_inv @ P @ Tr for P in poses]
    return poses


def read_tum(path: str | Path) -> list[tuple[int, np.ndarray]]:
    """(stamp ns, 4x4) of each line of a TUM file."""
    path = Path(path)
    out = []
    for no, vals, first in _lines(path):
        if len(vals) != 8:
            raise ReaderError(f"{path.name}: line {no}: {len(vals)} numbers; expected 8 ({_TUM_FIELDS})")
        q = np.asarray(vals[4:8])
        if not np.isfinite(q).all() or np.linalg.norm(q) < 1e-6:
            raise ReaderError(
                f"{path.name}: line {no}: field 'qx qy qz qw' is not a rotation (zero or non-finite)"
            )
        T = np.eye(4)
        T[:3, :3] = quaternion_to_rotation(q / np.linalg.norm(q))
        T[:3, 3] = vals[1:4]
        out.append((_first_ns(path, no, first), T))
    if not out:
        raise ReaderError(f"{path.name}: no poses")
    return out


def read_ground_truth(
    path: str | Path, fmt: str = "auto", calib: str | Path | None = None, stamps: list[int] | None = None
) -> list[tuple[int, np.ndarray]]:
    """[(stamp ns, 4x4 world_T_sensor)] of a KITTI or TUM file. KITTI poses have no stamps: the
    i-th pose is at stamps[i] (the scans' stamps)."""
    if fmt not in GT_FORMATS:
        raise ReaderError(f"--gt-format {fmt!r}: expected one of {list(GT_FORMATS)}")
    fmt = detect_format(path) if fmt == "auto" else fmt
    if fmt == "tum":
        if calib is not None:
            raise ReaderError("--calib applies to KITTI pose files only (TUM poses are used as they are)")
        return read_tum(path)
    poses = read_kitti_poses(path, calib)
    if stamps is None:
        raise ReaderError(
            f"{Path(path).name}: KITTI poses have no stamps; use them with a folder of scans "
            f"(pose i at scan i) or give a TUM file"
        )
    return list(zip(stamps, poses))
