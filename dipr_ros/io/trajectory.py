"""Trajectory files and trajectory metrics, ROS-free.

* TUM (`stamp tx ty tz qx qy qz qw`, one pose per line) and KITTI (the 3x4 matrix row-major,
  12 numbers per line, stamps in a separate `times` file) writers and readers, as read by `evo`.
* Absolute trajectory error (ATE) after Umeyama / Horn alignment, relative pose error (RPE),
  KITTI odometry drift (translation % and rotation deg / 100 m over path-length segments).
* Ground-truth lookup at given stamps (nearest or interpolated).

Poses are 4x4 float64 `world_T_sensor` matrices; stamps are seconds (float) or integer
nanoseconds (written exactly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ..core.geometry import (
    inverse_transform,
    quaternion_to_rotation,
    relative_rotation_error,
    rotation_to_quaternion,
)
from .output_files import LineFile, OutputError, cannot_write


class TrajectoryFormatError(ValueError):
    """A trajectory file that cannot be parsed (names the file, the line and what was expected)."""


@dataclass
class Trajectory:
    """Stamped poses: stamps (N,) float64 seconds, poses (N, 4, 4) float64."""

    stamps: np.ndarray
    poses: np.ndarray

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) translations."""
        return self.poses[:, :3, 3]


# ---------------------------------------------------------------------------------------------
# formatting


def format_stamp(stamp) -> str:
    """Seconds with 9 decimals; an int is taken as nanoseconds and written exactly."""
    if isinstance(stamp, (int, np.integer)):
        s, ns = divmod(int(stamp), 1_000_000_000)
        return f"{s}.{ns:09d}"
    return f"{float(stamp):.9f}"


def _num(x: float) -> str:
    return repr(float(x))  # shortest repr that parses back to the same float64


def tum_line(stamp, pose: np.ndarray) -> str:
    """One TUM line (no newline): stamp tx ty tz qx qy qz qw."""
    T = np.asarray(pose, dtype=np.float64)
    q = rotation_to_quaternion(T[:3, :3])
    return " ".join([format_stamp(stamp)] + [_num(v) for v in T[:3, 3]] + [_num(v) for v in q])


def kitti_line(pose: np.ndarray) -> str:
    """One KITTI line (no newline): the top 3x4 of the pose, row-major."""
    T = np.asarray(pose, dtype=np.float64)
    return " ".join(_num(v) for v in T[:3, :4].reshape(-1))


class TrajectoryWriter:
    """Appends poses to TUM and/or KITTI files line by line, each line on disk at once.

    The KITTI stamps go to `kitti_times` (one stamp per line, like KITTI's times.txt). Files are
    created (truncated) on construction, never through a symbolic link; a pose that cannot be
    written to every file is removed from all of them again (OutputError naming the file), so
    that the files keep the poses written before. `close` is idempotent.
    """

    def __init__(
        self,
        tum: str | Path | None = None,
        kitti: str | Path | None = None,
        kitti_times: str | Path | None = None,
        fsync: bool = False,
    ):
        self.paths = {
            k: Path(v)
            for k, v in (("tum", tum), ("kitti", kitti), ("kitti_times", kitti_times))
            if v is not None
        }
        self._files: dict[str, LineFile] = {}
        try:
            for k, p in self.paths.items():
                self._files[k] = LineFile(p, encoding="ascii", fsync=fsync)
        except OutputError:
            self.close()
            raise
        self.count = 0
        self.fsync = fsync

    def add(self, stamp, pose: np.ndarray) -> None:
        """Write one pose to every file."""
        lines = {
            "tum": lambda: tum_line(stamp, pose),
            "kitti": lambda: kitti_line(pose),
            "kitti_times": lambda: format_stamp(stamp),
        }
        done = []
        for key, f in self._files.items():
            try:
                f.write_line(lines[key]())
            except OSError as exc:
                for g in done:
                    g.undo_last()
                raise OutputError(
                    cannot_write(f.path, exc, f"the {self.count} pose(s) written before are kept")
                ) from None
            done.append(f)
        self.count += 1

    def close(self) -> None:
        for f in self._files.values():
            f.close()

    def __enter__(self) -> "TrajectoryWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_tum(path: str | Path, stamps: Sequence, poses: Sequence[np.ndarray]) -> Path:
    """Write a TUM file."""
    with TrajectoryWriter(tum=path) as w:
        for s, T in zip(stamps, poses):
            w.add(s, T)
    return Path(path)


def write_kitti(
    path: str | Path,
    poses: Sequence[np.ndarray],
    stamps: Sequence | None = None,
    times_path: str | Path | None = None,
) -> Path:
    """Write a KITTI poses file (and, with `times_path`, the stamps file)."""
    stamps = list(stamps) if stamps is not None else [0.0] * len(poses)
    with TrajectoryWriter(kitti=path, kitti_times=times_path) as w:
        for s, T in zip(stamps, poses):
            w.add(s, T)
    return Path(path)


# ---------------------------------------------------------------------------------------------
# parsing


def _rows(path: Path, ncols: int, what: str) -> list[tuple[int, list[float]]]:
    try:
        text = path.read_text(encoding="ascii", errors="strict")
    except FileNotFoundError:
        raise TrajectoryFormatError(f"{path}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TrajectoryFormatError(f"{path}: cannot read {what} file: {exc}") from None
    out = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != ncols:
            raise TrajectoryFormatError(f"{path}:{lineno}: {len(parts)} values, expected {ncols} ({what})")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise TrajectoryFormatError(f"{path}:{lineno}: not a number in {line!r} ({what})") from None
        if not all(math.isfinite(v) for v in vals):
            raise TrajectoryFormatError(f"{path}:{lineno}: non-finite value ({what})")
        out.append((lineno, vals))
    return out


def read_tum(path: str | Path) -> Trajectory:
    """Parse a TUM file (comments '#' and blank lines allowed)."""
    path = Path(path)
    rows = _rows(path, 8, "TUM: stamp tx ty tz qx qy qz qw")
    stamps = np.array([r[0] for _, r in rows], dtype=np.float64)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    for i, (lineno, r) in enumerate(rows):
        q = np.array(r[4:8])
        if np.linalg.norm(q) < 1e-9:
            raise TrajectoryFormatError(f"{path}:{lineno}: zero quaternion")
        poses[i, :3, :3] = quaternion_to_rotation(q)
        poses[i, :3, 3] = r[1:4]
    return Trajectory(stamps, poses)


def read_kitti(path: str | Path, times_path: str | Path | None = None) -> Trajectory:
    """Parse a KITTI poses file; stamps from `times_path` (one per line) or 0, 1, 2, ..."""
    path = Path(path)
    rows = _rows(path, 12, "KITTI: 12 numbers, the 3x4 pose row-major")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    for i, (_, r) in enumerate(rows):
        poses[i, :3, :4] = np.array(r).reshape(3, 4)
    if times_path is not None:
        times = [r[0] for _, r in _rows(Path(times_path), 1, "KITTI times: one stamp per line")]
        if len(times) != len(poses):
            raise TrajectoryFormatError(f"{times_path}: {len(times)} stamps for {len(poses)} poses in {path}")
        stamps = np.array(times, dtype=np.float64)
    else:
        stamps = np.arange(len(poses), dtype=np.float64)
    return Trajectory(stamps, poses)


# ---------------------------------------------------------------------------------------------
# ground truth at given stamps


def _slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    q0, q1 = q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
        return q / np.linalg.norm(q)
    th = math.acos(min(d, 1.0))
    return (math.sin((1 - a) * th) * q0 + math.sin(a * th) * q1) / math.sin(th)


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, a: float) -> np.ndarray:
    """Pose a of the way from T0 to T1 (linear translation, slerp rotation)."""
    T = np.eye(4)
    q = _slerp(rotation_to_quaternion(T0[:3, :3]), rotation_to_quaternion(T1[:3, :3]), a)
    T[:3, :3] = quaternion_to_rotation(q)
    T[:3, 3] = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
    return T


def pose_at(
    stamps: np.ndarray, poses: np.ndarray, t: float, max_dt: float = 0.01, max_gap: float = 0.5
) -> np.ndarray | None:
    """The pose at time t: the nearest sample within `max_dt`, else interpolated between the two
    samples around t when they are at most `max_gap` apart; None otherwise.

    stamps must be sorted ascending."""
    stamps = np.asarray(stamps, dtype=np.float64)
    if len(stamps) == 0:
        return None
    i = int(np.searchsorted(stamps, t))
    near = [j for j in (i - 1, i) if 0 <= j < len(stamps)]
    j = min(near, key=lambda k: abs(stamps[k] - t))
    if abs(stamps[j] - t) <= max_dt:
        return np.asarray(poses[j], dtype=np.float64)
    if 0 < i < len(stamps) and stamps[i] - stamps[i - 1] <= max_gap:
        a = (t - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
        return interpolate_pose(np.asarray(poses[i - 1]), np.asarray(poses[i]), a)
    return None


# ---------------------------------------------------------------------------------------------
# metrics


def umeyama_alignment(source: np.ndarray, target: np.ndarray, with_scale: bool = False):
    """(R, t, s) minimising sum ||s R source_i + t - target_i||^2 (Umeyama 1991; Horn's solution
    when with_scale is False, s = 1). source, target: (N, 3), N >= 3 for a unique rotation."""
    x = np.asarray(source, dtype=np.float64)
    y = np.asarray(target, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"umeyama_alignment: expected two (N, 3) arrays, got {x.shape} and {y.shape}")
    if len(x) == 0:
        raise ValueError("umeyama_alignment: no points")
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    cov = yc.T @ xc / len(x)  # (3, 3)
    U, d, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = 1.0
    if with_scale:
        var_x = (xc**2).sum() / len(x)
        s = float(np.trace(np.diag(d) @ S) / var_x) if var_x > 0 else 1.0
    t = my - s * R @ mx
    return R, t, s


def _stats(err: np.ndarray) -> dict:
    err = np.asarray(err, dtype=np.float64)
    if len(err) == 0:
        return {"n": 0, "rmse": None, "mean": None, "median": None, "max": None}
    return {
        "n": int(len(err)),
        "rmse": float(np.sqrt(np.mean(err**2))),
        "mean": float(np.mean(err)),
        "median": float(np.median(err)),
        "max": float(np.max(err)),
    }


ALIGNMENTS = ("se3", "sim3", "origin", "none")


def align_trajectory(est: np.ndarray, gt: np.ndarray, align: str = "se3"):
    """(S, s, used): the 4x4 transform S (scale s included) applied to the estimated positions
    for the ATE, and the alignment actually used.

    'se3': Horn / Umeyama on positions without scale; 'sim3': with scale; 'origin': the first
    estimated pose onto the first ground-truth pose; 'none': identity. With fewer than 3 poses a
    rotation fit is not determined, and 'se3' / 'sim3' fall back to 'origin'."""
    est, gt = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if align not in ALIGNMENTS:
        raise ValueError(f"align: {align!r} is not one of {list(ALIGNMENTS)}")
    if align in ("se3", "sim3") and len(est) < 3:
        align = "origin"
    if align == "none" or len(est) == 0:
        return np.eye(4), 1.0, align
    if align == "origin":
        return gt[0] @ inverse_transform(est[0]), 1.0, align
    R, t, s = umeyama_alignment(est[:, :3, 3], gt[:, :3, 3], with_scale=(align == "sim3"))
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = s * R, t
    return S, s, align


def ate(est: np.ndarray, gt: np.ndarray, align: str = "se3") -> dict:
    """Absolute trajectory error of matched pose lists (N, 4, 4): position residuals after
    alignment (m) as n / rmse / mean / median / max, plus the alignment used."""
    est, gt = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if est.shape != gt.shape:
        raise ValueError(f"ate: {len(est)} estimated poses for {len(gt)} ground-truth poses")
    S, s, used = align_trajectory(est, gt, align)
    p = est[:, :3, 3] @ S[:3, :3].T + S[:3, 3] if len(est) else np.zeros((0, 3))
    err = np.linalg.norm(p - gt[:, :3, 3], axis=1) if len(est) else np.zeros(0)
    out = _stats(err)
    out.update({"align": used, "scale": float(s), "alignment": S.tolist()})
    return out


def rpe(est: np.ndarray, gt: np.ndarray, delta: int = 1) -> dict:
    """Relative pose error over pose pairs (i, i + delta): E = inv(gt_i^-1 gt_j) est_i^-1 est_j.

    Returns translation (m) and rotation (deg) statistics of E."""
    est, gt = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if est.shape != gt.shape:
        raise ValueError(f"rpe: {len(est)} estimated poses for {len(gt)} ground-truth poses")
    if delta < 1:
        raise ValueError(f"rpe: delta must be >= 1, got {delta}")
    trans, rot = [], []
    for i in range(len(est) - delta):
        j = i + delta
        d_est = inverse_transform(est[i]) @ est[j]
        d_gt = inverse_transform(gt[i]) @ gt[j]
        E = inverse_transform(d_gt) @ d_est
        trans.append(float(np.linalg.norm(E[:3, 3])))
        rot.append(relative_rotation_error(E, np.eye(4)))
    return {
        "delta": int(delta),
        "translation_m": _stats(np.array(trans)),
        "rotation_deg": _stats(np.array(rot)),
    }


KITTI_SEGMENT_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


def path_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length (m) at each pose of (N, 4, 4) poses; 0 at the first."""
    poses = np.asarray(poses, dtype=np.float64)
    if len(poses) == 0:
        return np.zeros(0)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def kitti_drift(
    est: np.ndarray, gt: np.ndarray, lengths: Sequence[float] = KITTI_SEGMENT_LENGTHS, step: int = 10
) -> dict:
    """KITTI odometry devkit drift of matched pose lists (N, 4, 4).

    For every `step`-th first pose and every segment length L (metres of ground-truth path), the
    segment ends at the first pose more than L further along the path;
    E = inv(est_first^-1 est_last) (gt_first^-1 gt_last), and the segment's errors are
    ||t(E)|| / L and angle(E) / L. Returns the means as translation_pct (%) and
    rotation_deg_per_100m, the number of segments, and the same per length that had segments
    (None everywhere when no segment fits in the path)."""
    est, gt = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if est.shape != gt.shape:
        raise ValueError(f"kitti_drift: {len(est)} estimated poses for {len(gt)} ground-truth poses")
    if step < 1:
        raise ValueError(f"kitti_drift: step must be >= 1, got {step}")
    dist = path_distances(gt)
    per: dict = {}
    for first in range(0, len(gt), step):
        for length in lengths:
            last = int(np.searchsorted(dist, dist[first] + length, side="right"))
            if last >= len(gt):
                continue
            d_est = inverse_transform(est[first]) @ est[last]
            d_gt = inverse_transform(gt[first]) @ gt[last]
            E = inverse_transform(d_est) @ d_gt
            per.setdefault(float(length), []).append(
                (float(np.linalg.norm(E[:3, 3])) / length, relative_rotation_error(E, np.eye(4)) / length)
            )
    errs = [e for v in per.values() for e in v]

    def summary(rows):
        if not rows:
            return {"segments": 0, "translation_pct": None, "rotation_deg_per_100m": None}
        a = np.asarray(rows)
        return {
            "segments": int(len(a)),
            "translation_pct": float(100.0 * a[:, 0].mean()),
            "rotation_deg_per_100m": float(100.0 * a[:, 1].mean()),
        }

    out = summary(errs)
    out["per_length"] = {str(k): summary(v) for k, v in per.items()}
    out["lengths_m"] = [float(x) for x in lengths]
    return out


def relative_to_first(poses: Iterable[np.ndarray]) -> np.ndarray:
    """Poses expressed in the frame of the first one (the first becomes identity)."""
    poses = np.asarray(list(poses), dtype=np.float64)
    if len(poses) == 0:
        return poses.reshape(0, 4, 4)
    inv0 = inverse_transform(poses[0])
    return np.einsum("ij,njk->nik", inv0, poses)
