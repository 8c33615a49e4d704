"""A map of registered scans: one point per occupied voxel of the odometry frame, at the barycentre
of every point that fell in it, in bounded memory (the voxel doubles when the map outgrows
`max_points`, so a long run keeps a coarser map rather than growing without end)."""

from __future__ import annotations

import numpy as np

from .errors import ConfigError

_BITS = 21  # per axis: +-2^20 voxels (+-105 km at 0.1 m)
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


class PointMap:
    """Voxel barycentres of the scans inserted with their poses (odom_T_sensor)."""

    def __init__(self, voxel_size: float, max_points: int):
        if not voxel_size > 0:
            raise ConfigError(f"map voxel size {voxel_size!r}: expected > 0 (metres)")
        if int(max_points) < 1:
            raise ConfigError(f"map max points {max_points!r}: expected >= 1")
        self.voxel_size = float(voxel_size)
        self.max_points = int(max_points)
        self.scans = 0
        self._keys = np.zeros(0, np.int64)  # (M,) sorted packed voxel keys
        self._sums = np.zeros((0, 3), np.float64)  # (M, 3) sums of the points in each voxel
        self._counts = np.zeros(0, np.int64)  # (M,)

    def __len__(self) -> int:
        return len(self._keys)

    def insert(self, points: np.ndarray, odom_T_sensor: np.ndarray) -> None:
        """Add a scan: points (N, 3) in the sensor frame at pose odom_T_sensor (4, 4)."""
        T = np.asarray(odom_T_sensor, np.float64)
        world = np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]  # (N, 3)
        self._merge(self._key(world), world, np.ones(len(world), np.int64))
        self.scans += 1
        while len(self._keys) > self.max_points:
            self._coarsen()

    def points(self) -> np.ndarray:
        """(M, 3) float64 barycentres, in voxel-key order (deterministic)."""
        return self._sums / self._counts[:, None]

    def _key(self, world: np.ndarray) -> np.ndarray:
        cell = np.floor(world / self.voxel_size).astype(np.int64) + _OFFSET  # (N, 3)
        if len(cell) and (cell.min() < 0 or cell.max() > _MASK):
            raise ValueError(f"map point beyond +-{_OFFSET * self.voxel_size:.0f} m of the odometry origin")
        return (cell[:, 0] << (2 * _BITS)) | (cell[:, 1] << _BITS) | cell[:, 2]

    def _merge(self, keys: np.ndarray, sums: np.ndarray, counts: np.ndarray) -> None:
        """Add per-point (or per-voxel) sums and counts under their keys."""
        new, inverse = np.unique(keys, return_inverse=True)  # (K,), (N,)
        # (K, 3): bincount adds in input order, as np.add.at does, several times faster
        add_sums = np.stack(
            [np.bincount(inverse, weights=sums[:, i], minlength=len(new)) for i in range(3)], 1
        )
        add_counts = np.bincount(inverse, weights=counts, minlength=len(new)).astype(np.int64)
        at = np.searchsorted(self._keys, new)  # (K,)
        found = np.zeros(len(new), bool)
        if len(self._keys):
            found = (at < len(self._keys)) & (self._keys[np.minimum(at, len(self._keys) - 1)] == new)
            self._sums[at[found]] += add_sums[found]
            self._counts[at[found]] += add_counts[found]
        fresh = ~found
        pos = at[fresh] + np.arange(int(fresh.sum()))  # (F,) the fresh voxels' rows once merged
        self._keys = _interleave(self._keys, pos, new[fresh])
        self._sums = _interleave(self._sums, pos, add_sums[fresh])
        self._counts = _interleave(self._counts, pos, add_counts[fresh])

    def _coarsen(self) -> None:
        """Double the voxel and merge the voxels that now share one (barycentres stay exact)."""
        centres, sums, counts = self.points(), self._sums, self._counts
        self.voxel_size *= 2.0
        self._keys = np.zeros(0, np.int64)
        self._sums, self._counts = np.zeros((0, 3)), np.zeros(0, np.int64)
        self._merge(self._key(centres), sums, counts)


def _interleave(old: np.ndarray, pos: np.ndarray, add: np.ndarray) -> np.ndarray:
    """`old` (M, ...) with the rows `add` (F, ...) at the sorted rows `pos` of the result: what
    np.insert gives, in one scatter (np.insert is several times slower on a large map)."""
    out = np.empty((len(old) + len(add),) + old.shape[1:], old.dtype)
    keep = np.ones(len(out), bool)
    keep[pos] = False
    out[pos] = add
    out[keep] = old
    return out
