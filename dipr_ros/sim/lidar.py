"""Spinning multi-beam LiDAR simulation by exact ray casting.

A :class:`LidarModel` describes the beam elevations, the number of azimuth
columns per revolution and the noise model. :func:`scan` casts one full sweep
from a sensor pose and returns the points in the SENSOR frame (x forward,
y left, z up), with intensity, ring (0 = lowest beam, as in the Velodyne ROS
driver) and the relative firing time within the sweep. The sweep is simulated
from a single pose (a motion-compensated, "de-skewed" scan).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional, Union

import numpy as np

from .raycast import Hits, raycast, surface_properties
from .scene import Scene


@dataclass(frozen=True)
class LidarModel:
    """Beam layout and measurement model of a spinning LiDAR.

    ``elevation_deg`` lists one elevation per beam (any order; rings are
    numbered from the lowest beam). Column ``j`` fires at azimuth
    ``pi - 2 pi (j + 0.5) / azimuth_steps`` (clockwise seen from above,
    starting behind the sensor) at time ``j / (azimuth_steps * rate_hz)``.
    """

    name: str
    elevation_deg: tuple
    azimuth_steps: int
    min_range: float
    max_range: float
    range_noise: float  # (m) Gaussian sigma along the beam
    dropout: float = 0.07  # probability that a valid return is missing
    rate_hz: float = 10.0
    intensity_noise: float = 0.02

    @property
    def num_beams(self) -> int:
        return len(self.elevation_deg)

    def with_azimuth_steps(self, azimuth_steps: Optional[int]) -> "LidarModel":
        """The same model with a different number of columns (``None`` keeps it)."""
        return self if azimuth_steps is None else replace(self, azimuth_steps=int(azimuth_steps))


def hdl64(azimuth_steps: Optional[int] = None) -> LidarModel:
    """Velodyne HDL-64E-like model: +2.0 to -24.9 deg, denser upper block, 2000 columns."""
    upper = np.linspace(2.0, -8.33, 32)
    lower = np.linspace(-8.87, -24.9, 32)
    elev = tuple(float(e) for e in np.concatenate([upper, lower]))
    model = LidarModel("hdl64", elev, 2000, min_range=2.5, max_range=120.0, range_noise=0.02)
    return model.with_azimuth_steps(azimuth_steps)


def os1_64(azimuth_steps: Optional[int] = None) -> LidarModel:
    """Ouster OS1-64-like model: 64 uniform beams over +-16.6 deg, 1024 columns."""
    elev = tuple(float(e) for e in np.linspace(16.6, -16.6, 64))
    model = LidarModel("os1_64", elev, 1024, min_range=0.8, max_range=120.0, range_noise=0.03)
    return model.with_azimuth_steps(azimuth_steps)


_PRESETS = {"hdl64": hdl64, "os1_64": os1_64, "os1": os1_64}


def get_model(model: Union[str, LidarModel], azimuth_steps: Optional[int] = None) -> LidarModel:
    """Resolve a preset name (``'hdl64'``, ``'os1_64'``) or pass a model through."""
    if isinstance(model, LidarModel):
        return model.with_azimuth_steps(azimuth_steps)
    try:
        return _PRESETS[model](azimuth_steps)
    except KeyError:
        raise ValueError(f"unknown LiDAR model {model!r}; choose from {sorted(_PRESETS)}") from None


def beam_directions(model: LidarModel):
    """Unit ray directions in the sensor frame in firing order (column-major).

    Returns ``dirs (R, 3)``, ``ring (R,)`` uint16 and ``column (R,)`` int64
    with ``R = azimuth_steps * num_beams``.
    """
    elev = np.deg2rad(np.asarray(model.elevation_deg, dtype=np.float64))  # (B,)
    ring_of_beam = np.argsort(np.argsort(elev, kind="stable"), kind="stable").astype(np.uint16)
    cols = np.arange(model.azimuth_steps)
    az = np.pi - 2.0 * np.pi * (cols + 0.5) / model.azimuth_steps  # (C,)
    ce, se = np.cos(elev), np.sin(elev)
    dirs = np.stack(
        [
            np.cos(az)[:, None] * ce[None, :],
            np.sin(az)[:, None] * ce[None, :],
            np.broadcast_to(se[None, :], (len(az), len(elev))),
        ],
        axis=-1,
    )  # (C, B, 3)
    ring = np.broadcast_to(ring_of_beam[None, :], (len(az), len(elev)))
    column = np.broadcast_to(cols[:, None], (len(az), len(elev)))
    return dirs.reshape(-1, 3), ring.reshape(-1).copy(), column.reshape(-1).copy()


def sensor_pose(scene: Scene, x: float, y: float, yaw: float, height: float = 1.73) -> np.ndarray:
    """``world_T_sensor`` for a sensor mounted ``height`` above the ground at ``(x, y)``.

    The sensor z axis follows the ground normal (the vehicle rests on the
    terrain) and its x axis is the heading ``yaw`` projected onto the ground
    plane. The origin is at ``(x, y, ground(x, y) + height)``.
    """
    n = np.asarray(scene.ground_normal(x, y), dtype=np.float64).reshape(3)
    f = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    ex = f - np.dot(f, n) * n
    ex /= np.linalg.norm(ex)
    ey = np.cross(n, ex)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = ex, ey, n
    T[:3, 3] = (x, y, float(scene.ground_height(x, y)) + height)
    return T


def scan(
    scene: Scene, pose, model: Union[str, LidarModel] = "hdl64", rng: Optional[np.random.Generator] = None
) -> dict:
    """Simulate one sweep from ``pose`` (4x4 ``world_T_sensor``).

    Returns a dict with ``points (N, 3)`` float32 in the sensor frame,
    ``intensity (N,)`` float32 in [0, 1], ``ring (N,)`` uint16 and
    ``time (N,)`` float32 seconds since the start of the sweep. Returns are
    kept when their noisy range lies in ``[min_range, max_range]`` and they
    survive the random dropout. ``rng`` drives all noise (default seed 0).
    """
    model = get_model(model)
    rng = np.random.default_rng(0) if rng is None else rng
    T = np.asarray(pose, dtype=np.float64)
    dirs_s, ring, column = beam_directions(model)  # (R, 3), (R,), (R,)
    dirs_w = dirs_s @ T[:3, :3].T  # (R, 3)
    origin = T[:3, 3]
    margin = 5.0 * model.range_noise
    hits = raycast(scene, origin, dirs_w, t_max=model.max_range + margin)

    n = len(dirs_s)
    noise = rng.standard_normal(n) * model.range_noise  # (R,)
    keep_draw = rng.random(n) >= model.dropout  # (R,)
    inten_noise = rng.standard_normal(n) * model.intensity_noise  # (R,)

    r = hits.t + noise
    valid = np.isfinite(hits.t) & keep_draw & (r >= model.min_range) & (r <= model.max_range)
    idx = np.nonzero(valid)[0]
    sub_hits = Hits(hits.t[idx], hits.kind[idx], hits.index[idx])
    p_world = origin + hits.t[idx, None] * dirs_w[idx]  # (N, 3)
    normals, refl = surface_properties(scene, p_world, sub_hits)
    cos_inc = np.abs(np.sum(normals * dirs_w[idx], axis=1))
    intensity = np.clip(refl * (0.25 + 0.75 * cos_inc) + inten_noise[idx], 0.0, 1.0)
    points = r[idx, None] * dirs_s[idx]
    time = column[idx] / (model.azimuth_steps * model.rate_hz)
    return dict(
        points=points.astype(np.float32),
        intensity=intensity.astype(np.float32),
        ring=ring[idx].astype(np.uint16),
        time=time.astype(np.float32),
    )
