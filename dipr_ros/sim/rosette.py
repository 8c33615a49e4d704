"""A Livox-Avia-like solid-state LiDAR: a non-repetitive rosette scan (:class:`RosetteScanner`).

Two counter-rotating Risley prisms steer each emitter along the sum of two rotations,

    u(t) = (cos(w1 t) + cos(w2 t)) / 2,   v(t) = (sin(w1 t) + sin(w2 t)) / 2   (|u, v| <= 1),

a rosette of petals through the centre that turns a little with every petal; with
incommensurate prism rates it never repeats, so the covered part of the field of view grows with
the integration time. ``lines`` emitters sit one above the other (the Avia has 6 lines) and
fire in turn at ``point_rate_hz`` in all: the Avia's 240 000 points/s are 24 000 points per
0.1 s frame over a 70.4 x 77.2 deg (horizontal x vertical) field, 190 m at 10 % reflectivity,
2 cm range precision. The azimuth is ``u`` times the horizontal half-field, the elevation ``v``
times the vertical half-field less the emitters' spread, plus the emitter's offset, so that every
ray stays inside the field. ``ring`` is the emitter line (the ``line`` field of the Livox driver).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from .scanner import Rays


@dataclass(frozen=True)
class RosetteScanner:
    """Non-repetitive rosette scanner; implements :class:`.scanner.Scanner`."""

    name: str = "livox_avia"
    fov_h_deg: float = 70.4  # full horizontal field (deg)
    fov_v_deg: float = 77.2  # full vertical field (deg)
    point_rate_hz: float = 240_000.0  # points per second, all emitters together
    lines: int = 6  # emitters, one above the other
    line_spacing_deg: float = 0.8  # vertical offset between neighbouring emitters
    prism_hz: tuple = (137.3, -93.1)  # rotation rates of the two prisms (opposite senses)
    integration_s: float = 0.1  # firing time of one frame
    rate_hz: float = 10.0  # frames per second
    min_range: float = 1.0
    max_range: float = 190.0
    range_noise: float = 0.02
    dropout: float = 0.05
    intensity_noise: float = 0.02

    def __post_init__(self):
        if not (0 < self.fov_h_deg < 180 and 0 < self.fov_v_deg < 180):
            raise ValueError(
                f"{self.name}: field of view must be in (0, 180) deg, got {self.fov_h_deg} x {self.fov_v_deg}"
            )
        if self.lines < 1 or self.point_rate_hz <= 0 or self.integration_s <= 0 or self.rate_hz <= 0:
            raise ValueError(
                f"{self.name}: lines ({self.lines}), point_rate_hz ({self.point_rate_hz}), integration_s "
                f"({self.integration_s}) and rate_hz ({self.rate_hz}) must be positive"
            )
        spread = 0.5 * (self.lines - 1) * self.line_spacing_deg
        if spread >= 0.5 * self.fov_v_deg:
            raise ValueError(f"{self.name}: the emitters' spread {2 * spread} deg exceeds the vertical field")

    @property
    def frame_s(self) -> float:
        """One frame's integration time (s)."""
        return self.integration_s

    @property
    def points_per_frame(self) -> int:
        return int(round(self.point_rate_hz * self.integration_s))

    def with_integration(self, integration_s: float) -> "RosetteScanner":
        """The same scanner integrating ``integration_s`` per frame (more time: more coverage)."""
        return replace(self, integration_s=float(integration_s))

    def at_rate(self, rate_hz: float) -> "RosetteScanner":
        """Frames at ``rate_hz``, each integrating ``1 / rate_hz`` (the point rate stays)."""
        if not np.isfinite(rate_hz) or rate_hz <= 0:
            raise ValueError(f"rate_hz: expected a positive frame rate in Hz, got {rate_hz}")
        return replace(self, rate_hz=float(rate_hz), integration_s=1.0 / float(rate_hz))

    def angles_deg(self, start: float = 0.0, duration: Optional[float] = None):
        """Azimuth (left positive) and elevation (deg) ``(R,)`` each, times ``(R,)`` since
        ``start`` and emitter lines ``(R,)`` of the points fired in ``[start, start + duration)``."""
        duration = self.integration_s if duration is None else float(duration)
        if duration < 0:
            raise ValueError(f"duration: expected >= 0 s, got {duration}")
        first = int(round(start * self.point_rate_hz))
        k = first + np.arange(int(round(duration * self.point_rate_hz)))  # (R,) global firing index
        t = k / self.point_rate_hz  # sensor clock
        w1, w2 = (2.0 * np.pi * f for f in self.prism_hz)
        u = 0.5 * (np.cos(w1 * t) + np.cos(w2 * t))  # (R,) in the unit disk
        v = 0.5 * (np.sin(w1 * t) + np.sin(w2 * t))
        line = (k % self.lines).astype(np.uint16)
        offset = (line - 0.5 * (self.lines - 1)) * self.line_spacing_deg
        spread = 0.5 * (self.lines - 1) * self.line_spacing_deg
        az = u * 0.5 * self.fov_h_deg
        el = v * (0.5 * self.fov_v_deg - spread) + offset
        return az, el, t - first / self.point_rate_hz, line

    def directions_and_times(self, start: float = 0.0, duration: Optional[float] = None) -> Rays:
        """The rays of one frame (``duration`` None: ``integration_s``) from sensor clock ``start``."""
        az, el, time, line = self.angles_deg(start, duration)
        a, e = np.deg2rad(az), np.deg2rad(el)
        dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=1)  # (R, 3)
        return Rays(dirs, time, line)


def livox_avia(integration_s: float = 0.1, rate_hz: Optional[float] = None) -> RosetteScanner:
    """The Livox Avia: 70.4 x 77.2 deg, 240 000 points/s, 6 lines; frames of ``integration_s``
    at ``rate_hz`` (default ``1 / integration_s``)."""
    rate = 1.0 / integration_s if rate_hz is None else float(rate_hz)
    return RosetteScanner(integration_s=float(integration_s), rate_hz=rate)


def fov_coverage(az_deg, el_deg, fov_h_deg: float, fov_v_deg: float, cell_deg: float = 1.0) -> float:
    """Fraction of the ``cell_deg`` cells inside the elliptical field ``fov_h x fov_v`` that hold
    at least one of the directions ``(az_deg, el_deg)`` (each ``(R,)``)."""
    nx, ny = int(np.ceil(fov_h_deg / cell_deg)), int(np.ceil(fov_v_deg / cell_deg))
    cx = (np.arange(nx) + 0.5) * cell_deg - 0.5 * nx * cell_deg  # (nx,) cell centres
    cy = (np.arange(ny) + 0.5) * cell_deg - 0.5 * ny * cell_deg
    inside = (cx[:, None] / (0.5 * fov_h_deg)) ** 2 + (
        cy[None, :] / (0.5 * fov_v_deg)
    ) ** 2 <= 1.0  # (nx, ny)
    ix = np.clip(((np.asarray(az_deg) + 0.5 * nx * cell_deg) / cell_deg).astype(np.int64), 0, nx - 1)
    iy = np.clip(((np.asarray(el_deg) + 0.5 * ny * cell_deg) / cell_deg).astype(np.int64), 0, ny - 1)
    hit = np.zeros((nx, ny), dtype=bool)
    hit[ix, iy] = True
    return float(np.count_nonzero(hit & inside) / np.count_nonzero(inside))
