"""Spinning multi-beam LiDARs: the models and their sweep by exact ray casting.

A :class:`LidarModel` describes the beam elevations, the number of azimuth columns per
revolution at its rotation rate and the noise model; it is a :class:`.scanner.Scanner`.
:func:`scan` casts one sweep from a sensor pose (or along a motion) and returns the points in
the SENSOR frame (x forward, y left, z up), with intensity, ring (0 = lowest beam, as in the
Velodyne ROS driver) and the firing time within the sweep.

The presets carry datasheet figures: VLP-16 (16 beams, +-15 deg at 2 deg, 1800 columns at
10 Hz: 0.2 deg, 100 m), HDL-32E (32 beams, +10.67 to -30.67 deg at 1.33 deg, 2170 columns at
10 Hz: its 46.08 us firing cycle, 100 m), VLP-32C (32 non-uniform beams +15 to -25 deg, denser
around the horizon, from its user manual's laser table, 1800 columns at 10 Hz, 200 m), HDL-64E
(+2 to -24.9 deg), OS1-64 (+-16.6 deg, 1024 columns) and OS0-128 (128 beams over 90 deg,
+-45 deg, 1024 columns, short range: 50 m). A spinning LiDAR fires at a fixed rate, so its
columns per sweep scale inversely with the rotation rate (:meth:`LidarModel.at_rate`: 1800 at
10 Hz are 900 at 20 Hz and 3600 at 5 Hz); Ouster's modes (512 / 1024 / 2048 columns at 10 or
20 Hz) are modelled the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional, Union

import numpy as np

from . import scanner as _scanner
from .scanner import CHUNK_S, PoseOrMotion, Rays, Scanner
from .scene import Scene


@dataclass(frozen=True)
class LidarModel:
    """Beam layout and measurement model of a spinning LiDAR.

    ``elevation_deg`` lists one elevation per beam (any order; rings are
    numbered from the lowest beam). Column ``j`` fires at azimuth
    ``pi - 2 pi (j + 0.5) / azimuth_steps`` (clockwise seen from above,
    starting behind the sensor) at time ``j / (azimuth_steps * rate_hz)``;
    ``azimuth_steps`` are the columns of one sweep at ``rate_hz``.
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

    @property
    def frame_s(self) -> float:
        """One sweep (s)."""
        return 1.0 / self.rate_hz

    @property
    def column_rate_hz(self) -> float:
        """Columns fired per second: fixed by the firing cycle, whatever the rotation rate."""
        return self.azimuth_steps * self.rate_hz

    def with_azimuth_steps(self, azimuth_steps: Optional[int]) -> "LidarModel":
        """The same model with a different number of columns (``None`` keeps it)."""
        return self if azimuth_steps is None else replace(self, azimuth_steps=int(azimuth_steps))

    def at_rate(self, rate_hz: float) -> "LidarModel":
        """The same sensor spinning at ``rate_hz``: the columns per sweep scale by
        ``self.rate_hz / rate_hz`` (the firing rate, hence the points per second, stay)."""
        if not np.isfinite(rate_hz) or rate_hz <= 0:
            raise ValueError(f"rate_hz: expected a positive rotation rate in Hz, got {rate_hz}")
        steps = int(round(self.column_rate_hz / rate_hz))
        return replace(self, azimuth_steps=max(steps, 1), rate_hz=float(rate_hz))

    def directions_and_times(self, start: float = 0.0, duration: Optional[float] = None) -> Rays:
        """The rays of one sweep (``duration`` None) or of the columns fired in
        ``[start, start + duration)``, column-major (every beam of a column, column by column)."""
        if duration is None and start == 0.0:
            dirs, ring, column = beam_directions(self)
            return Rays(dirs, column / (self.azimuth_steps * self.rate_hz), ring)
        duration = self.frame_s if duration is None else float(duration)
        if duration < 0:
            raise ValueError(f"duration: expected >= 0 s, got {duration}")
        first = int(round(start * self.column_rate_hz))
        cols = first + np.arange(int(round(duration * self.column_rate_hz)))  # (C,)
        dirs, ring = _column_rays(self, cols % self.azimuth_steps)
        time = np.repeat((cols - first) / self.column_rate_hz, self.num_beams)
        return Rays(dirs, time, ring)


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


def vlp16(azimuth_steps: Optional[int] = None) -> LidarModel:
    """Velodyne VLP-16: 16 beams from -15 to +15 deg every 2 deg, 1800 columns (0.2 deg) at 10 Hz,
    100 m, +-3 cm accuracy."""
    elev = tuple(float(e) for e in np.arange(-15.0, 15.0 + 1.0, 2.0))
    model = LidarModel("vlp16", elev, 1800, min_range=0.5, max_range=100.0, range_noise=0.015)
    return model.with_azimuth_steps(azimuth_steps)


def hdl32(azimuth_steps: Optional[int] = None) -> LidarModel:
    """Velodyne HDL-32E: 32 beams from -30.67 to +10.67 deg (1.33 deg apart), 2170 columns
    (~0.17 deg) at 10 Hz, 100 m."""
    elev = tuple(float(e) for e in np.linspace(-30.67, 10.67, 32))
    model = LidarModel("hdl32", elev, 2170, min_range=1.0, max_range=100.0, range_noise=0.02)
    return model.with_azimuth_steps(azimuth_steps)


# VLP-32C laser elevations (deg) as its user manual tabulates them (Table 9-6), top to bottom:
# 0.333 deg apart around the horizon, sparser towards +15 and -25
VLP32C_ELEVATION_DEG = (
    15.0, 10.333, 7.0, 4.667, 3.333, 2.333, 1.667, 1.333, 1.0, 0.667, 0.333, 0.0,
    -0.333, -0.667, -1.0, -1.333, -1.667, -2.0, -2.333, -2.667, -3.0, -3.333, -3.667, -4.0,
    -4.667, -5.333, -6.148, -7.254, -8.843, -11.31, -15.639, -25.0,
)  # fmt: skip


def vlp32c(azimuth_steps: Optional[int] = None) -> LidarModel:
    """Velodyne VLP-32C (Ultra Puck): 32 non-uniform beams from -25 to +15 deg, 1800 columns
    (0.2 deg) at 10 Hz, 200 m."""
    model = LidarModel(
        "vlp32c", VLP32C_ELEVATION_DEG, 1800, min_range=1.0, max_range=200.0, range_noise=0.015
    )
    return model.with_azimuth_steps(azimuth_steps)


def os0_128(azimuth_steps: Optional[int] = None) -> LidarModel:
    """Ouster OS0-128: 128 uniform beams over a 90 deg vertical field (+-45 deg), 1024 columns at
    10 Hz, short range (50 m), 0.3 m minimum."""
    elev = tuple(float(e) for e in np.linspace(45.0, -45.0, 128))
    model = LidarModel("os0_128", elev, 1024, min_range=0.3, max_range=50.0, range_noise=0.03)
    return model.with_azimuth_steps(azimuth_steps)


_PRESETS = {
    "hdl64": hdl64,
    "os1_64": os1_64,
    "os1": os1_64,
    "vlp16": vlp16,
    "hdl32": hdl32,
    "vlp32c": vlp32c,
    "os0_128": os0_128,
}
PRESET_NAMES = tuple(sorted(_PRESETS))


def get_model(model: Union[str, LidarModel], azimuth_steps: Optional[int] = None) -> LidarModel:
    """Resolve a preset name (``'hdl64'``, ``'vlp16'``, ...) or pass a model through."""
    if isinstance(model, LidarModel):
        return model.with_azimuth_steps(azimuth_steps)
    try:
        return _PRESETS[model](azimuth_steps)
    except (KeyError, TypeError):
        raise ValueError(f"unknown LiDAR model {model!r}; choose from {list(PRESET_NAMES)}") from None


def _column_rays(model: LidarModel, cols: np.ndarray):
    """Directions ``(C * B, 3)`` and rings ``(C * B,)`` of the columns ``cols (C,)``, column-major."""
    elev = np.deg2rad(np.asarray(model.elevation_deg, dtype=np.float64))  # (B,)
    ring_of_beam = np.argsort(np.argsort(elev, kind="stable"), kind="stable").astype(np.uint16)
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
    return dirs.reshape(-1, 3), ring.reshape(-1).copy()


def beam_directions(model: LidarModel):
    """Unit ray directions in the sensor frame in firing order (column-major).

    Returns ``dirs (R, 3)``, ``ring (R,)`` uint16 and ``column (R,)`` int64
    with ``R = azimuth_steps * num_beams``.
    """
    cols = np.arange(model.azimuth_steps)
    dirs, ring = _column_rays(model, cols)
    column = np.repeat(cols, model.num_beams)
    return dirs, ring, column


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
    scene: Scene,
    pose: PoseOrMotion,
    model: Union[str, Scanner] = "hdl64",
    rng: Optional[np.random.Generator] = None,
    start: float = 0.0,
    duration: Optional[float] = None,
    chunk_s: float = CHUNK_S,
) -> dict:
    """Simulate one sweep of ``model`` (a preset name of :func:`get_model` or any Scanner, the
    rosette included) from ``pose`` (4x4 ``world_T_sensor``, or a function of the time since the
    sweep's start for a moving sensor): :func:`.scanner.scan`.

    Returns a dict with ``points (N, 3)`` float32 in the sensor frame,
    ``intensity (N,)`` float32 in [0, 1], ``ring (N,)`` uint16 and
    ``time (N,)`` float32 seconds since the start of the sweep. Returns are
    kept when their noisy range lies in ``[min_range, max_range]`` and they
    survive the random dropout. ``rng`` drives all noise (default seed 0).
    """
    scanner = get_model(model) if isinstance(model, str) else model
    return _scanner.scan(scene, pose, scanner, rng, start, duration, chunk_s)
