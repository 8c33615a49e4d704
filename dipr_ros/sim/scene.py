"""Analytic scenes made of vectorised primitives.

A :class:`Scene` is a height-field ground (a sum of two piecewise-quadratic 1-D
profiles, one in x and one in y, so that ray/ground intersection reduces to
solving quadratics) plus three primitive families stored as arrays:

* :class:`Boxes`: centre, half-extents and a yaw about the vertical axis,
* :class:`Cylinders`: vertical, closed (caps), centre xy, z range and radius,
* :class:`Ellipsoids`: axis-aligned, centre and semi-axes.

:class:`SceneBuilder` collects primitives while a scene is generated (the street in
:mod:`.street`, the rooms in :mod:`.rgbd`); :mod:`.raycast` intersects rays with a scene.
All units are metres, all angles radians unless noted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

KIND_NONE = -1
KIND_GROUND = 0
KIND_BOX = 1
KIND_CYLINDER = 2
KIND_ELLIPSOID = 3


# ----------------------------------------------------------------------------
# Ground
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Profile1D:
    """Continuous piecewise-quadratic function of one variable.

    Segment ``k`` covers ``[lo[k], hi[k]]`` (the first and last may be
    infinite) and evaluates ``a + b w + c w**2`` with ``w = u - ref[k]``.
    """

    lo: np.ndarray  # (K,)
    hi: np.ndarray  # (K,)
    ref: np.ndarray  # (K,) finite expansion points
    a: np.ndarray  # (K,)
    b: np.ndarray  # (K,)
    c: np.ndarray  # (K,)

    @staticmethod
    def constant(value: float = 0.0) -> "Profile1D":
        """A constant function over the whole real line."""
        one = lambda v: np.array([v], dtype=np.float64)
        return Profile1D(one(-np.inf), one(np.inf), one(0.0), one(value), one(0.0), one(0.0))

    @staticmethod
    def chain(breaks, slopes, curvatures, v0: float = 0.0) -> "Profile1D":
        """C0 chain of quadratic pieces with linear extensions at both ends.

        Piece ``k`` spans ``[breaks[k], breaks[k+1]]``, starts with the value
        reached by the previous piece (``v0`` for the first), slope
        ``slopes[k]`` and curvature ``curvatures[k]`` (the coefficient of
        ``w**2``). Left of ``breaks[0]`` the function continues linearly with
        the first slope, right of ``breaks[-1]`` with the final slope.
        """
        br = np.asarray(breaks, dtype=np.float64)  # (K+1,)
        m = np.asarray(slopes, dtype=np.float64)  # (K,)
        cv = np.asarray(curvatures, dtype=np.float64)  # (K,)
        length = np.diff(br)
        if np.any(length <= 0):
            raise ValueError("breaks must be strictly increasing")
        a = np.empty(len(m))
        v = float(v0)
        for k in range(len(m)):
            a[k] = v
            v = v + m[k] * length[k] + cv[k] * length[k] ** 2
        end_slope = m[-1] + 2.0 * cv[-1] * length[-1]
        lo = np.concatenate([[-np.inf], br[:-1], [br[-1]]])
        hi = np.concatenate([[br[0]], br[1:], [np.inf]])
        ref = np.concatenate([[br[0]], br[:-1], [br[-1]]])
        return Profile1D(
            lo,
            hi,
            ref,
            np.concatenate([[v0], a, [v]]),
            np.concatenate([[m[0]], m, [end_slope]]),
            np.concatenate([[0.0], cv, [0.0]]),
        )

    @staticmethod
    def spline(knots, slopes, v0: float = 0.0) -> "Profile1D":
        """C1 quadratic spline through prescribed slopes at the knots."""
        kn = np.asarray(knots, dtype=np.float64)
        m = np.asarray(slopes, dtype=np.float64)
        return Profile1D.chain(kn, m[:-1], np.diff(m) / (2.0 * np.diff(kn)), v0)

    def segment(self, u) -> np.ndarray:
        """Index of the segment containing each ``u``."""
        k = np.searchsorted(self.lo, np.asarray(u, dtype=np.float64), side="right") - 1
        return np.clip(k, 0, len(self.lo) - 1)

    def value(self, u) -> np.ndarray:
        """Function value at ``u`` (any shape)."""
        u = np.asarray(u, dtype=np.float64)
        k = self.segment(u)
        w = u - self.ref[k]
        return self.a[k] + self.b[k] * w + self.c[k] * w * w

    def derivative(self, u) -> np.ndarray:
        """First derivative at ``u`` (any shape)."""
        u = np.asarray(u, dtype=np.float64)
        k = self.segment(u)
        return self.b[k] + 2.0 * self.c[k] * (u - self.ref[k])

    def shifted(self, dv: float) -> "Profile1D":
        """The same profile plus a constant."""
        return Profile1D(self.lo, self.hi, self.ref, self.a + dv, self.b, self.c)

    def overlapping(self, u_min: float, u_max: float) -> np.ndarray:
        """Indices of the segments that intersect ``[u_min, u_max]``."""
        return np.nonzero((self.lo <= u_max) & (self.hi >= u_min))[0]


@dataclass(frozen=True)
class Ground:
    """Height field ``z = px(x) + py(y)`` with a simple reflectivity map.

    ``lines`` holds painted road markings as rows ``(y_centre, half_width,
    dash_period, duty)``; a period of 0 means a solid line.
    """

    px: Profile1D
    py: Profile1D
    refl_road: float = 0.12
    refl_side: float = 0.25
    road_y: tuple = (-np.inf, np.inf)
    lines: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # (L, 4)
    refl_line: float = 0.65

    @staticmethod
    def flat(z: float = 0.0, refl: float = 0.3) -> "Ground":
        """A horizontal plane at height ``z``."""
        return Ground(Profile1D.constant(z), Profile1D.constant(0.0), refl_road=refl, refl_side=refl)

    def height(self, x, y) -> np.ndarray:
        """Ground height at ``(x, y)``."""
        return self.px.value(x) + self.py.value(y)

    def normal(self, x, y) -> np.ndarray:
        """Unit upward normal at ``(x, y)``, shape ``(..., 3)``."""
        gx = self.px.derivative(x)
        gy = self.py.derivative(y)
        gx, gy = np.broadcast_arrays(gx, gy)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def reflectivity(self, x, y) -> np.ndarray:
        """Surface reflectivity in [0, 1] at ``(x, y)``."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        on_road = (y >= self.road_y[0]) & (y <= self.road_y[1])
        refl = np.where(on_road, self.refl_road, self.refl_side)
        for yc, hw, period, duty in self.lines:
            on = np.abs(y - yc) <= hw
            if period > 0:
                on &= np.mod(x, period) < duty * period
            refl = np.where(on & on_road, self.refl_line, refl)
        return refl


# ----------------------------------------------------------------------------
# Primitives
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Boxes:
    """Boxes with a yaw about +z: ``p_world = centre + Rz(yaw) p_local``."""

    center: np.ndarray  # (K, 3)
    half: np.ndarray  # (K, 3)
    yaw: np.ndarray  # (K,)
    refl: np.ndarray  # (K,)

    @staticmethod
    def from_rows(rows) -> "Boxes":
        """Build from rows ``(cx, cy, cz, hx, hy, hz, yaw, refl)``."""
        arr = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
        return Boxes(arr[:, 0:3].copy(), arr[:, 3:6].copy(), arr[:, 6].copy(), arr[:, 7].copy())

    def __len__(self) -> int:
        return len(self.yaw)


@dataclass(frozen=True)
class Cylinders:
    """Closed vertical cylinders."""

    xy: np.ndarray  # (K, 2)
    z0: np.ndarray  # (K,)
    z1: np.ndarray  # (K,)
    radius: np.ndarray  # (K,)
    refl: np.ndarray  # (K,)

    @staticmethod
    def from_rows(rows) -> "Cylinders":
        """Build from rows ``(x, y, z0, z1, radius, refl)``."""
        arr = np.asarray(rows, dtype=np.float64).reshape(-1, 6)
        return Cylinders(
            arr[:, 0:2].copy(), arr[:, 2].copy(), arr[:, 3].copy(), arr[:, 4].copy(), arr[:, 5].copy()
        )

    def __len__(self) -> int:
        return len(self.radius)


@dataclass(frozen=True)
class Ellipsoids:
    """Axis-aligned ellipsoids."""

    center: np.ndarray  # (K, 3)
    radii: np.ndarray  # (K, 3)
    refl: np.ndarray  # (K,)

    @staticmethod
    def from_rows(rows) -> "Ellipsoids":
        """Build from rows ``(cx, cy, cz, rx, ry, rz, refl)``."""
        arr = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
        return Ellipsoids(arr[:, 0:3].copy(), arr[:, 3:6].copy(), arr[:, 6].copy())

    def __len__(self) -> int:
        return len(self.refl)


@dataclass(frozen=True)
class Scene:
    """A ground height field (optional) plus boxes, cylinders and ellipsoids."""

    ground: Optional[Ground]
    boxes: Boxes
    cylinders: Cylinders
    ellipsoids: Ellipsoids
    meta: dict = field(default_factory=dict)

    @staticmethod
    def from_primitives(
        ground: Optional[Ground] = None, boxes=(), cylinders=(), ellipsoids=(), meta: Optional[dict] = None
    ) -> "Scene":
        """Build a scene from row lists (see the ``from_rows`` constructors)."""
        return Scene(
            ground,
            Boxes.from_rows(boxes),
            Cylinders.from_rows(cylinders),
            Ellipsoids.from_rows(ellipsoids),
            dict(meta or {}),
        )

    def ground_height(self, x, y) -> np.ndarray:
        """Ground height at ``(x, y)`` (0 when the scene has no ground)."""
        if self.ground is None:
            return np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)
        return self.ground.height(x, y)

    def ground_normal(self, x, y) -> np.ndarray:
        """Unit ground normal at ``(x, y)``, shape ``(..., 3)``."""
        if self.ground is None:
            shape = np.broadcast(np.asarray(x), np.asarray(y)).shape
            return np.broadcast_to(np.array([0.0, 0.0, 1.0]), shape + (3,)).copy()
        return self.ground.normal(x, y)

    def clearance(self, x: float, y: float) -> float:
        """Horizontal distance from ``(x, y)`` to the nearest primitive footprint."""
        best = np.inf
        p = np.array([x, y], dtype=np.float64)
        if len(self.boxes):
            rel = p - self.boxes.center[:, :2]  # (K, 2)
            c, s = np.cos(self.boxes.yaw), np.sin(self.boxes.yaw)
            local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], 1)
            excess = np.maximum(np.abs(local) - self.boxes.half[:, :2], 0.0)
            best = min(best, float(np.min(np.linalg.norm(excess, axis=1))))
        if len(self.cylinders):
            d = np.linalg.norm(p - self.cylinders.xy, axis=1) - self.cylinders.radius
            best = min(best, float(max(np.min(d), 0.0)))
        if len(self.ellipsoids):
            rh = np.max(self.ellipsoids.radii[:, :2], axis=1)
            d = np.linalg.norm(p - self.ellipsoids.center[:, :2], axis=1) - rh
            best = min(best, float(max(np.min(d), 0.0)))
        return best


# ----------------------------------------------------------------------------
# Building scenes
# ----------------------------------------------------------------------------


class SceneBuilder:
    """Accumulates primitive rows while a scene is generated."""

    def __init__(self, ground: Optional[Ground]):
        self.ground = ground
        self.boxes: list = []
        self.cylinders: list = []
        self.ellipsoids: list = []

    def gz(self, x, y) -> float:
        """Ground height at a point (0 without ground)."""
        return 0.0 if self.ground is None else float(self.ground.height(x, y))

    def box(self, cx, cy, z0, z1, hx, hy, yaw=0.0, refl=0.3):
        """Box with footprint centre ``(cx, cy)``, spanning heights ``[z0, z1]``."""
        self.boxes.append((cx, cy, 0.5 * (z0 + z1), hx, hy, 0.5 * (z1 - z0), yaw, refl))

    def footprint_z(self, cx, cy, hx, hy, yaw):
        """Min and max ground height over a rotated footprint's corners and centre."""
        c, s = np.cos(yaw), np.sin(yaw)
        lx = np.array([0.0, hx, hx, -hx, -hx])
        ly = np.array([0.0, hy, -hy, hy, -hy])
        if self.ground is None:
            return 0.0, 0.0
        z = self.ground.height(cx + c * lx - s * ly, cy + s * lx + c * ly)
        return float(z.min()), float(z.max())

    def local_box(self, frame, lx, ly, z0, z1, hx, hy, refl):
        """Box placed in a building frame ``(cx, cy, yaw)``; ``lx, ly`` local footprint centre."""
        cx, cy, yaw = frame
        c, s = np.cos(yaw), np.sin(yaw)
        self.box(cx + c * lx - s * ly, cy + s * lx + c * ly, z0, z1, hx, hy, yaw, refl)

    def cylinder(self, x, y, z0, z1, r, refl=0.3):
        self.cylinders.append((x, y, z0, z1, r, refl))

    def ellipsoid(self, x, y, z, rx, ry, rz, refl=0.4):
        self.ellipsoids.append((x, y, z, rx, ry, rz, refl))

    def scene(self, meta: dict) -> Scene:
        return Scene.from_primitives(self.ground, self.boxes, self.cylinders, self.ellipsoids, meta)
