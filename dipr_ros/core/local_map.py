"""Local map refinement for consecutive mode: the last keyframes merged into a voxel map in the
odometry frame (one point and its normal per voxel, bounded in range, age and size), and a robust
point-to-plane ICP of each scan against it, seeded by the DIPR estimate and checked before use."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

from . import threads
from .config import LocalMapConfig
from .geometry import apply_transform, inverse_transform, relative_rotation_error, relative_translation_error
from .motion import se3_exp

_OFFSET = 1 << 20  # voxel coordinates are packed in 21 bits each (+- 2^20 voxels)


def voxel_keys(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """One int64 key per point naming its voxel (exact within +- 2^20 voxels of the origin)."""
    ijk = np.floor(points / voxel_size).astype(np.int64) + _OFFSET  # (N, 3)
    np.clip(ijk, 0, (1 << 21) - 1, out=ijk)
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


@dataclass
class Refinement:
    """What the scan-to-map ICP did."""

    transform: np.ndarray  # (4, 4) odom_T_sensor: refined when accepted, else the initial one
    accepted: bool
    reason: str  # why it was rejected, or ''
    residual: float  # RMS point-to-plane residual of the inliers (m)
    overlap: float  # fraction of source points with a map correspondence within the threshold
    iterations: int
    threshold: float  # correspondence distance used (m)
    correction: tuple  # (m, deg) between the initial and the refined transform
    time_s: float
    converged: bool = False  # the last Gauss-Newton update was below `convergence`
    # (6, 6) Gauss-Newton information of the final pose, unknowns (omega, v) (left perturbation
    # in the odom frame): weighted sum of J^T J over the matches; None without a map
    information: np.ndarray | None = None

    def values(self) -> dict:
        """Diagnostic key / values."""
        return {
            "refine_accepted": str(self.accepted).lower(),
            "refine_reason": self.reason or "-",
            "refine_residual_m": f"{self.residual:.4f}",
            "refine_overlap": f"{self.overlap:.3f}",
            "refine_iterations": str(self.iterations),
            "refine_threshold_m": f"{self.threshold:.3f}",
            "refine_correction_m": f"{self.correction[0]:.4f}",
            "refine_correction_deg": f"{self.correction[1]:.4f}",
            "time.map_refine_s": f"{self.time_s:.4f}",
        }


class LocalMap:
    """Voxel map of recent keyframes in the odometry frame, with a KD-tree for point-to-plane ICP."""

    def __init__(self, cfg: LocalMapConfig):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        """An empty map and the initial correspondence threshold."""
        self.points = np.zeros((0, 3))  # (M, 3) odom frame
        self.normals = np.zeros((0, 3))  # (M, 3)
        self.keys = np.zeros(0, dtype=np.int64)  # (M,) voxel keys, sorted
        self.born = np.zeros(0, dtype=np.int64)  # (M,) keyframe counter at insertion
        self.keyframes = 0
        self._tree: cKDTree | None = None
        self._deviations: list[float] = []  # model deviations seen (adaptive threshold)

    def __len__(self) -> int:
        return len(self.points)

    # -- the map -------------------------------------------------------------------------------
    def missing(self, points: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """(N,) bool: the first of `points` (sensor frame, seen from `pose`) in each voxel the map
        does not hold yet (what `insert` would add)."""
        keys = voxel_keys(apply_transform(points, pose), self.cfg.voxel_size)
        _, first = np.unique(keys, return_index=True)
        out = np.zeros(len(points), dtype=bool)
        out[first[~np.isin(keys[first], self.keys, assume_unique=True)]] = True
        return out

    def insert(self, points: np.ndarray, normals: np.ndarray, pose: np.ndarray) -> None:
        """Add a keyframe: points / normals (N, 3) in the sensor frame seen from `pose` (odom_T_sensor).

        Only voxels not yet in the map are filled; then points beyond max_range of the sensor,
        older than max_keyframes, or beyond max_points (oldest first) are dropped.
        """
        self.keyframes += 1
        pts = apply_transform(points, pose)
        nrm = normals @ pose[:3, :3].T
        keys = voxel_keys(pts, self.cfg.voxel_size)
        keys, first = np.unique(keys, return_index=True)  # one point per new voxel
        new = ~np.isin(keys, self.keys, assume_unique=True)
        keep = first[new]
        self.points = np.concatenate([self.points, pts[keep]])
        self.normals = np.concatenate([self.normals, nrm[keep]])
        self.keys = np.concatenate([self.keys, keys[new]])
        self.born = np.concatenate([self.born, np.full(len(keep), self.keyframes)])
        self._prune(pose[:3, 3])
        self._tree = cKDTree(self.points) if len(self.points) else None

    def _prune(self, sensor: np.ndarray) -> None:
        c = self.cfg
        keep = ((self.keyframes - self.born) < c.max_keyframes) & (
            ((self.points - sensor) ** 2).sum(1) <= c.max_range**2
        )
        if keep.sum() > c.max_points:  # the newest points survive
            order = np.argsort(-self.born[keep], kind="stable")[: c.max_points]
            idx = np.nonzero(keep)[0][np.sort(order)]
            keep = np.zeros(len(keep), dtype=bool)
            keep[idx] = True
        self.points, self.normals = self.points[keep], self.normals[keep]
        self.keys, self.born = self.keys[keep], self.born[keep]

    # -- refinement ----------------------------------------------------------------------------
    def threshold(self) -> float:
        """Correspondence distance: 3 sigma of the model deviations seen, bounded below."""
        c = self.cfg
        if not self._deviations:
            return c.initial_threshold
        sigma = float(np.sqrt(np.mean(np.square(self._deviations))))
        return max(3.0 * sigma, c.min_threshold)

    def _deviation(self, a: np.ndarray, b: np.ndarray) -> float:
        """How far apart two poses put the map's points (KISS-ICP's model error)."""
        delta = inverse_transform(a) @ b
        theta = np.radians(relative_rotation_error(delta, np.eye(4)))
        return float(np.linalg.norm(delta[:3, 3]) + 2.0 * self.cfg.max_range * np.sin(theta / 2.0))

    def refine(self, source: np.ndarray, initial: np.ndarray, record: bool = True) -> Refinement:
        """Point-to-plane ICP (Geman-McClure weights) of `source` (N, 3, sensor frame) from
        `initial` (odom_T_sensor), accepted only when it is consistent and well supported.
        `record`: an accepted correction feeds the adaptive threshold (False when `initial` is not
        a registration's estimate, e.g. the result of `search`: its correction measures nothing)."""
        t0 = time.perf_counter()
        thr = self.threshold()
        if self._tree is None or len(source) < 6:
            return self._empty(initial, thr, t0)
        T, its, converged = self._icp(source, initial, thr, self.cfg.max_iterations)
        return self._checked(source, initial, T, thr, its, t0, converged, record=record)

    def search(self, source: np.ndarray, initial: np.ndarray, threshold: float) -> Refinement:
        """The same ICP from a rough `initial` pose (a prediction, not a registration) with a wide
        fixed correspondence distance `threshold` (m): it may move the pose by up to `threshold`,
        must converge within `search_iterations`, and does not feed the adaptive threshold (its
        corrections measure the prediction, not the registration). A capture step: refine its
        result before using it."""
        t0 = time.perf_counter()
        if self._tree is None or len(source) < 6:
            return self._empty(initial, threshold, t0)
        T, its, converged = self._icp(source, initial, threshold, self.cfg.search_iterations)
        return self._checked(source, initial, T, threshold, its, t0, converged, wide=True)

    @staticmethod
    def _empty(initial, thr, t0) -> Refinement:
        return Refinement(initial, False, "empty map", 0.0, 0.0, 0, thr, (0.0, 0.0), time.perf_counter() - t0)

    def _icp(self, source, initial, thr, iterations: int) -> tuple[np.ndarray, int, bool]:
        """(odom_T_sensor, iterations, converged) of the Gauss-Newton iterations from `initial`."""
        c = self.cfg
        T, its = initial.copy(), 0
        kernel = thr / 3.0
        for its in range(1, iterations + 1):
            moved = apply_transform(source, T)
            _, idx = self._tree.query(moved, k=1, distance_upper_bound=thr, workers=threads.workers())
            H, g, used, _ = _normal_equations(moved, idx, self.points, self.normals, kernel)
            if used < 6:
                break
            try:
                delta = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
            except np.linalg.LinAlgError:
                break
            T = se3_exp(np.r_[delta[3:], delta[:3]]) @ T
            if np.linalg.norm(delta) < c.convergence:
                return T, its, True
        return T, its, False

    def _checked(self, source, initial, T, thr, its, t0, converged, wide=False, record=True) -> Refinement:
        """The refinement with its residual / overlap, accepted or rejected by the configured bounds
        (`wide`: a search, whose correction is bounded by its distance and which must converge)."""
        c = self.cfg
        moved = apply_transform(source, T)
        _, idx = self._tree.query(moved, k=1, distance_upper_bound=thr, workers=threads.workers())
        H, _, used, squares = _normal_equations(moved, idx, self.points, self.normals, thr / 3.0)
        overlap = used / len(moved)
        residual = float(np.sqrt(squares / used)) if used else float("inf")
        corr = (relative_translation_error(T, initial), relative_rotation_error(T, initial))
        reason = ""
        if wide and not converged:
            reason = f"did not converge in {its} iterations"
        elif overlap < c.min_overlap:
            reason = f"overlap {overlap:.2f} < {c.min_overlap:g}"
        elif wide and corr[0] > thr:
            reason = f"moved the prediction by {corr[0]:.2f} m, beyond the search distance {thr:g} m"
        elif not wide and (corr[0] > c.max_correction or corr[1] > c.max_correction_deg):
            reason = (
                f"moved the estimate by {corr[0]:.2f} m / {corr[1]:.2f} deg (limits "
                f"{c.max_correction:g} m / {c.max_correction_deg:g} deg)"
            )
        elif not residual <= thr / 2.0:
            reason = f"residual {residual:.3f} m > {thr / 2.0:.3f} m"
        accepted = not reason
        if accepted and record and not wide:
            self._deviations = (self._deviations + [self._deviation(initial, T)])[-100:]
        return Refinement(
            T if accepted else initial,
            accepted,
            reason,
            residual,
            overlap,
            its,
            thr,
            corr,
            time.perf_counter() - t0,
            converged,
            H,
        )


@numba.njit(cache=True, nogil=True)
def _normal_equations(moved, idx, points, normals, kernel):
    """Gauss-Newton system (H (6, 6), g (6,)) of the point-to-plane residuals r = (p - q).n of
    the points `moved` (N, 3) with a map match idx (N,) (len(points) = none), Geman-McClure
    weights kernel^2 / (kernel + r^2)^2, unknowns (omega, v); the number of matches and the sum of
    their squared residuals."""
    H, g = np.zeros((6, 6)), np.zeros(6)
    J = np.empty(6)
    n, used, squares = len(points), 0, 0.0
    for i in range(len(moved)):
        j = idx[i]
        if j >= n:
            continue
        px, py, pz = moved[i, 0], moved[i, 1], moved[i, 2]
        nx, ny, nz = normals[j, 0], normals[j, 1], normals[j, 2]
        r = (px - points[j, 0]) * nx + (py - points[j, 1]) * ny + (pz - points[j, 2]) * nz
        J[0], J[1], J[2] = py * nz - pz * ny, pz * nx - px * nz, px * ny - py * nx  # p x n
        J[3], J[4], J[5] = nx, ny, nz
        squares += r * r
        w = kernel * kernel / (kernel + r * r) ** 2
        for a in range(6):
            g[a] += w * r * J[a]
            for b in range(a, 6):
                H[a, b] += w * J[a] * J[b]
        used += 1
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    return H, g, used, squares
