"""What every simulated range sensor is to the ray caster: a :class:`Scanner` gives the ray
directions of one frame in its own frame with their firing times (:class:`Rays`), plus a
measurement model (range window, range noise, dropout, intensity noise); :func:`scan` casts
them into a scene.

The spinning multi-beam LiDARs (:class:`.lidar.LidarModel`) and the non-repetitive rosette
scanner (:class:`.rosette.RosetteScanner`) both implement it. A scan is cast either from one
pose (a motion-compensated, "de-skewed" frame) or along a motion (``pose`` a function of the
time since the frame's start): then each ray leaves from the pose at its own firing time (to
within ``chunk_s``) and the points stay in the sensor frame of that instant, as a real sensor
reports them (the skew that :func:`dipr_ros.core.deskew.deskew` removes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Protocol, Union, runtime_checkable

import numpy as np

from .raycast import Hits, raycast, surface_properties
from .scene import Scene

PoseOrMotion = Union[np.ndarray, Callable[[float], np.ndarray]]
CHUNK_S = 0.005  # (s) a moving sensor is cast from one pose per this much firing time


@dataclass(frozen=True)
class Rays:
    """The rays of one frame in firing order, in the sensor frame (x forward, y left, z up)."""

    dirs: np.ndarray  # (R, 3) float64 unit vectors
    time: np.ndarray  # (R,) float64 seconds since the frame's start, non-decreasing
    ring: np.ndarray  # (R,) uint16 beam / emitter line of each ray (0 = lowest beam)

    def __len__(self) -> int:
        return len(self.time)


@runtime_checkable
class Scanner(Protocol):
    """A range sensor :func:`scan` can simulate."""

    name: str
    min_range: float  # (m) returns nearer than this are dropped
    max_range: float  # (m) and further than this
    range_noise: float  # (m) Gaussian sigma along the beam
    dropout: float  # probability that a valid return is missing
    intensity_noise: float  # Gaussian sigma of the intensity in [0, 1]
    rate_hz: float  # frames per second

    @property
    def frame_s(self) -> float:
        """The firing time of one frame (s)."""

    def directions_and_times(self, start: float = 0.0, duration: Optional[float] = None) -> Rays:
        """The rays fired during ``[start, start + duration)`` of the sensor's own clock (one frame
        when ``duration`` is None), times relative to ``start``."""

    def at_rate(self, rate_hz: float) -> "Scanner":
        """The same sensor framing at ``rate_hz``."""


def scan(
    scene: Scene,
    pose: PoseOrMotion,
    scanner: Scanner,
    rng: Optional[np.random.Generator] = None,
    start: float = 0.0,
    duration: Optional[float] = None,
    chunk_s: float = CHUNK_S,
) -> dict:
    """Simulate one frame of ``scanner`` in ``scene``.

    ``pose`` is a 4x4 ``world_T_sensor`` (the whole frame from it) or a function of the time since
    the frame's start returning one (a moving sensor, cast per ``chunk_s`` of firing time).
    ``start`` is the sensor clock at the frame's start (the rosette's pattern goes on across
    frames; a spinning LiDAR repeats every sweep).

    Returns a dict with ``points (N, 3)`` float32 in the sensor frame (at each point's firing
    time for a moving sensor), ``intensity (N,)`` float32 in [0, 1], ``ring (N,)`` uint16 and
    ``time (N,)`` float32 seconds since the frame's start. Returns are kept when their noisy
    range lies in ``[min_range, max_range]`` and they survive the random dropout. ``rng`` drives
    all noise (default seed 0).
    """
    if not isinstance(scanner, Scanner):
        raise TypeError(
            f"scanner: expected a Scanner (LidarModel, RosetteScanner), got {type(scanner).__name__}"
        )
    rng = np.random.default_rng(0) if rng is None else rng
    rays = scanner.directions_and_times(start, duration)
    margin = 5.0 * scanner.range_noise
    t_hit, dirs_w, origins, sub_hits = _cast(scene, pose, rays, scanner.max_range + margin, chunk_s)

    n = len(rays)
    noise = rng.standard_normal(n) * scanner.range_noise  # (R,)
    keep_draw = rng.random(n) >= scanner.dropout  # (R,)
    inten_noise = rng.standard_normal(n) * scanner.intensity_noise  # (R,)

    r = t_hit + noise
    valid = np.isfinite(t_hit) & keep_draw & (r >= scanner.min_range) & (r <= scanner.max_range)
    idx = np.nonzero(valid)[0]
    hits = Hits(t_hit[idx], sub_hits.kind[idx], sub_hits.index[idx])
    p_world = origins[idx] + t_hit[idx, None] * dirs_w[idx]  # (N, 3)
    normals, refl = surface_properties(scene, p_world, hits)
    cos_inc = np.abs(np.sum(normals * dirs_w[idx], axis=1))
    intensity = np.clip(refl * (0.25 + 0.75 * cos_inc) + inten_noise[idx], 0.0, 1.0)
    points = r[idx, None] * rays.dirs[idx]
    return dict(
        points=points.astype(np.float32),
        intensity=intensity.astype(np.float32),
        ring=rays.ring[idx].astype(np.uint16),
        time=rays.time[idx].astype(np.float32),
    )


def _cast(scene: Scene, pose: PoseOrMotion, rays: Rays, t_max: float, chunk_s: float):
    """Hit distance (R,), world directions (R, 3), ray origins (R, 3) and the Hits of every ray."""
    if not callable(pose):
        T = _check_pose(pose)
        dirs_w = rays.dirs @ T[:3, :3].T  # (R, 3)
        hits = raycast(scene, T[:3, 3], dirs_w, t_max=t_max)
        return hits.t, dirs_w, np.broadcast_to(T[:3, 3], dirs_w.shape), hits
    if chunk_s <= 0:
        raise ValueError(f"chunk_s must be > 0 (s of firing time per cast pose), got {chunk_s}")
    n = len(rays)
    t_hit = np.full(n, np.inf)
    kind = np.full(n, -1, dtype=np.int8)
    index = np.full(n, -1, dtype=np.int32)
    dirs_w = np.empty((n, 3))
    origins = np.empty((n, 3))
    chunk = np.floor(rays.time / chunk_s).astype(np.int64)  # (R,) non-decreasing
    starts = np.flatnonzero(np.diff(chunk, prepend=-1))
    for a, b in zip(starts, np.append(starts[1:], n)):
        T = _check_pose(pose(float(0.5 * (rays.time[a] + rays.time[b - 1]))))
        d = rays.dirs[a:b] @ T[:3, :3].T  # (m, 3)
        hits = raycast(scene, T[:3, 3], d, t_max=t_max)
        t_hit[a:b], kind[a:b], index[a:b] = hits.t, hits.kind, hits.index
        dirs_w[a:b], origins[a:b] = d, T[:3, 3]
    return t_hit, dirs_w, origins, Hits(t_hit, kind, index)


def _check_pose(pose) -> np.ndarray:
    T = np.asarray(pose, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"pose: expected a 4x4 world_T_sensor, got shape {T.shape}")
    return T
