"""Analytic scenes made of vectorised primitives, and an exact ray caster for them.

A :class:`Scene` is a height-field ground (a sum of two piecewise-quadratic 1-D
profiles, one in x and one in y, so that ray/ground intersection reduces to
solving quadratics) plus three primitive families stored as arrays:

* :class:`Boxes`: centre, half-extents and a yaw about the vertical axis,
* :class:`Cylinders`: vertical, closed (caps), centre xy, z range and radius,
* :class:`Ellipsoids`: axis-aligned, centre and semi-axes.

:func:`raycast` intersects rays sharing one origin with the whole scene and
returns the exact nearest hit (full occlusion). Primitives beyond the maximum
range are culled, and the remaining ones are culled per azimuth sector (only
primitives whose horizontal footprint overlaps a sector's azimuth interval are
tested against that sector's rays), which keeps a full 64-beam sweep cheap.

:func:`make_street_scene` builds the procedural outdoor street used by the
LiDAR simulator. All units are metres, all angles radians unless noted.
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

_BOUNDARY_TOL = 1e-7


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
        return Profile1D(lo, hi, ref, np.concatenate([[v0], a, [v]]),
                         np.concatenate([[m[0]], m, [end_slope]]),
                         np.concatenate([[0.0], cv, [0.0]]))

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
        return Ground(Profile1D.constant(z), Profile1D.constant(0.0), refl_road=refl,
                      refl_side=refl)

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
        return Cylinders(arr[:, 0:2].copy(), arr[:, 2].copy(), arr[:, 3].copy(),
                         arr[:, 4].copy(), arr[:, 5].copy())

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
    def from_primitives(ground: Optional[Ground] = None, boxes=(), cylinders=(), ellipsoids=(),
                        meta: Optional[dict] = None) -> "Scene":
        """Build a scene from row lists (see the ``from_rows`` constructors)."""
        return Scene(ground, Boxes.from_rows(boxes), Cylinders.from_rows(cylinders),
                     Ellipsoids.from_rows(ellipsoids), dict(meta or {}))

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
# Ray casting
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Hits:
    """Nearest hit per ray: distance ``t`` (inf when none), primitive kind and index."""

    t: np.ndarray  # (R,) float64
    kind: np.ndarray  # (R,) int8, KIND_*
    index: np.ndarray  # (R,) int32, index within its primitive family


def _wrap(a):
    """Wrap angles to [-pi, pi)."""
    return np.mod(a + np.pi, 2.0 * np.pi) - np.pi


def _quadratic_roots(A, B, C):
    """Both roots of ``A t^2 + B t + C = 0`` (numerically stable; nan/inf when absent)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(B * B - 4.0 * A * C)
        q = -0.5 * (B + np.copysign(sq, B))
        return q / A, C / q


def _nearest(t_all, t_min, t_max):
    """Row-wise nearest valid distance and its column, for a ``(n, K)`` matrix."""
    t_all = np.where((t_all > t_min) & (t_all <= t_max), t_all, np.inf)
    arg = np.argmin(t_all, axis=1)
    return np.take_along_axis(t_all, arg[:, None], axis=1)[:, 0], arg


def _fmin_valid(best, t, valid):
    return np.where(valid & (t < best), t, best)


def _hit_ground(g: Ground, o, d, t_min, t_max):
    """Nearest ground crossing of rays ``o + t d``; ``d`` is ``(n, 3)``."""
    dx, dy, dz = d[:, 0:1], d[:, 1:2], d[:, 2:3]  # (n, 1)
    ext_x = t_max * np.array([min(0.0, dx.min()), max(0.0, dx.max())])
    ext_y = t_max * np.array([min(0.0, dy.min()), max(0.0, dy.max())])
    kx = g.px.overlapping(o[0] + ext_x[0], o[0] + ext_x[1])
    ky = g.py.overlapping(o[1] + ext_y[0], o[1] + ext_y[1])
    KX, KY = (k.ravel() for k in np.meshgrid(kx, ky, indexing="ij"))  # (M,)
    px, py = g.px, g.py
    wx, wy = o[0] - px.ref[KX], o[1] - py.ref[KY]  # (M,)
    bx = px.b[KX] + 2.0 * px.c[KX] * wx
    by = py.b[KY] + 2.0 * py.c[KY] * wy
    C = o[2] - (px.a[KX] + px.b[KX] * wx + px.c[KX] * wx * wx) \
        - (py.a[KY] + py.b[KY] * wy + py.c[KY] * wy * wy)  # (M,)
    B = dz - bx * dx - by * dy  # (n, M)
    A = -(px.c[KX] * dx * dx + py.c[KY] * dy * dy)  # (n, M)
    best = np.full(len(d), np.inf)
    for t in _quadratic_roots(A, B, C):
        with np.errstate(invalid="ignore"):
            x = o[0] + t * dx
            y = o[1] + t * dy
            ok = ((t > t_min) & (t <= t_max)
                  & (x >= px.lo[KX] - _BOUNDARY_TOL) & (x <= px.hi[KX] + _BOUNDARY_TOL)
                  & (y >= py.lo[KY] - _BOUNDARY_TOL) & (y <= py.hi[KY] + _BOUNDARY_TOL))
        best = np.minimum(best, np.where(ok, t, np.inf).min(axis=1))
    return best


def _hit_boxes(bx: Boxes, o, d, t_min, t_max):
    """Nearest box hit (slab test in each box frame)."""
    c, s = np.cos(bx.yaw), np.sin(bx.yaw)  # (K,)
    rel = o - bx.center  # (K, 3)
    ol = (c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2])
    dx, dy = d[:, 0:1], d[:, 1:2]
    dl = (dx * c + dy * s, -dx * s + dy * c, np.broadcast_to(d[:, 2:3], (len(d), len(c))))
    t_near = np.full((len(d), len(c)), -np.inf)
    t_far = np.full((len(d), len(c)), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in range(3):
            inv = 1.0 / dl[axis]
            t1 = (-bx.half[:, axis] - ol[axis]) * inv
            t2 = (bx.half[:, axis] - ol[axis]) * inv
            t_near = np.fmax(t_near, np.fmin(t1, t2))
            t_far = np.fmin(t_far, np.fmax(t1, t2))
    t = np.where(t_near > t_min, t_near, t_far)
    t = np.where(t_near <= t_far, t, np.inf)
    return _nearest(t, t_min, t_max)


def _hit_cylinders(cy: Cylinders, o, d, t_min, t_max):
    """Nearest hit on closed vertical cylinders (side and both caps)."""
    rel = o[:2] - cy.xy  # (K, 2)
    dx, dy, dz = d[:, 0:1], d[:, 1:2], d[:, 2:3]
    A = dx * dx + dy * dy  # (n, 1)
    B = 2.0 * (rel[:, 0] * dx + rel[:, 1] * dy)  # (n, K)
    C = rel[:, 0] ** 2 + rel[:, 1] ** 2 - cy.radius ** 2  # (K,)
    best = np.full(B.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for t in _quadratic_roots(A, B, C):
            z = o[2] + t * dz
            best = _fmin_valid(best, t, (t > t_min) & (z >= cy.z0) & (z <= cy.z1))
        for zc in (cy.z0, cy.z1):
            t = (zc - o[2]) / dz
            px = rel[:, 0] + t * dx
            py = rel[:, 1] + t * dy
            best = _fmin_valid(best, t, (t > t_min) & (px * px + py * py <= cy.radius ** 2))
    return _nearest(best, t_min, t_max)


def _hit_ellipsoids(el: Ellipsoids, o, d, t_min, t_max):
    """Nearest hit on axis-aligned ellipsoids."""
    inv_r = 1.0 / el.radii  # (K, 3)
    ol = (o - el.center) * inv_r  # (K, 3)
    A = np.zeros((len(d), len(el)))
    B = np.zeros_like(A)
    for axis in range(3):
        da = d[:, axis:axis + 1] * inv_r[:, axis]  # (n, K)
        A += da * da
        B += 2.0 * da * ol[:, axis]
    C = np.sum(ol * ol, axis=1) - 1.0  # (K,)
    best = np.full(A.shape, np.inf)
    for t in _quadratic_roots(A, B, C):
        with np.errstate(invalid="ignore"):
            best = _fmin_valid(best, t, t > t_min)
    return _nearest(best, t_min, t_max)


def _azimuth_bounds_boxes(bx: Boxes, o, t_max):
    """Range-culled box indices and the azimuth interval (mid, half) of each footprint."""
    gap = np.linalg.norm(bx.center - o, axis=1) - np.linalg.norm(bx.half, axis=1)
    keep = np.nonzero(gap <= t_max)[0]
    ctr, half, yaw = bx.center[keep], bx.half[keep], bx.yaw[keep]
    c, s = np.cos(yaw), np.sin(yaw)
    rel = o[:2] - ctr[:, :2]  # (K, 2)
    lx = c * rel[:, 0] + s * rel[:, 1]
    ly = -s * rel[:, 0] + c * rel[:, 1]
    inside = (np.abs(lx) <= half[:, 0] + 1e-6) & (np.abs(ly) <= half[:, 1] + 1e-6)
    sx = np.array([1.0, 1.0, -1.0, -1.0])
    sy = np.array([1.0, -1.0, 1.0, -1.0])
    ax, ay = sx * half[:, 0:1], sy * half[:, 1:2]  # (K, 4) local corner offsets
    cx = ctr[:, 0:1] + c[:, None] * ax - s[:, None] * ay - o[0]  # (K, 4)
    cyy = ctr[:, 1:2] + s[:, None] * ax + c[:, None] * ay - o[1]
    centre_az = np.arctan2(ctr[:, 1] - o[1], ctr[:, 0] - o[0])
    rel_az = _wrap(np.arctan2(cyy, cx) - centre_az[:, None])
    lo, hi = rel_az.min(axis=1), rel_az.max(axis=1)
    mid = centre_az + 0.5 * (lo + hi)
    hw = np.where(inside, np.inf, 0.5 * (hi - lo))
    return keep, mid, hw


def _azimuth_bounds_round(xy, r_h, r_3d, centre3, o, t_max):
    """Range-culled indices and azimuth intervals for round footprints of radius ``r_h``."""
    keep = np.nonzero(np.linalg.norm(centre3 - o, axis=1) - r_3d <= t_max)[0]
    rel = xy[keep] - o[:2]  # (K, 2)
    rho = np.linalg.norm(rel, axis=1)
    rh = r_h[keep]
    mid = np.arctan2(rel[:, 1], rel[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        hw = np.where(rho <= rh + 1e-6, np.inf, np.arcsin(np.clip(rh / rho, 0.0, 1.0)))
    return keep, mid, hw


def raycast(scene: Scene, origin, dirs, t_max: float, t_min: float = 1e-6,
            rays_per_sector: int = 1024) -> Hits:
    """Exact nearest intersection of rays ``origin + t * dirs`` with ``scene``.

    ``origin`` is ``(3,)`` (world frame), ``dirs`` is ``(R, 3)`` unit vectors.
    Hits with ``t`` outside ``(t_min, t_max]`` are ignored. Rays are grouped
    into azimuth sectors of about ``rays_per_sector`` rays and each sector is
    only tested against primitives whose footprint overlaps its azimuths.
    """
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    n = len(d)
    t_best = np.full(n, np.inf)
    kind = np.full(n, KIND_NONE, dtype=np.int8)
    index = np.full(n, -1, dtype=np.int32)
    if n == 0:
        return Hits(t_best, kind, index)

    families = []  # (kind, primitives, keep, mid, half, hit_fn)
    if len(scene.boxes):
        families.append((KIND_BOX, scene.boxes, *_azimuth_bounds_boxes(scene.boxes, o, t_max),
                         _hit_boxes))
    if len(scene.cylinders):
        cy = scene.cylinders
        hz = 0.5 * (cy.z1 - cy.z0)
        c3 = np.column_stack([cy.xy, 0.5 * (cy.z0 + cy.z1)])
        families.append((KIND_CYLINDER, cy, *_azimuth_bounds_round(
            cy.xy, cy.radius, np.hypot(cy.radius, hz), c3, o, t_max), _hit_cylinders))
    if len(scene.ellipsoids):
        el = scene.ellipsoids
        bounds = _azimuth_bounds_round(el.center[:, :2], el.radii[:, :2].max(axis=1),
                                       el.radii.max(axis=1), el.center, o, t_max)
        families.append((KIND_ELLIPSOID, el, *bounds, _hit_ellipsoids))

    az = np.arctan2(d[:, 1], d[:, 0])
    n_sec = int(np.clip(n // max(rays_per_sector, 1), 1, 1440))
    sec = np.clip(((az + np.pi) * (n_sec / (2.0 * np.pi))).astype(np.int64), 0, n_sec - 1)
    order = np.argsort(sec, kind="stable")
    starts = np.searchsorted(sec[order], np.arange(n_sec + 1))
    for s in range(n_sec):
        ids = order[starts[s]:starts[s + 1]]
        if len(ids) == 0:
            continue
        ds = d[ids]  # (m, 3)
        a_lo, a_hi = az[ids].min(), az[ids].max()
        s_mid, s_half = 0.5 * (a_lo + a_hi), 0.5 * (a_hi - a_lo) + 1e-9
        tb = np.full(len(ids), np.inf)
        kb = np.full(len(ids), KIND_NONE, dtype=np.int8)
        ib = np.full(len(ids), -1, dtype=np.int32)
        if scene.ground is not None:
            tg = _hit_ground(scene.ground, o, ds, t_min, t_max)
            better = tg < tb
            tb[better], kb[better], ib[better] = tg[better], KIND_GROUND, 0
        for fam_kind, prims, keep, mid, half, hit_fn in families:
            if len(keep) == 0:
                continue
            sel = (half >= np.pi) | (np.abs(_wrap(mid - s_mid)) <= half + s_half)
            cand = keep[sel]
            if len(cand) == 0:
                continue
            sub = _subset(prims, cand)
            t, arg = hit_fn(sub, o, ds, t_min, t_max)
            better = t < tb
            tb[better], kb[better], ib[better] = t[better], fam_kind, cand[arg[better]]
        t_best[ids], kind[ids], index[ids] = tb, kb, ib
    return Hits(t_best, kind, index)


def _subset(prims, idx):
    """The primitives of one family at indices ``idx`` (same dataclass type)."""
    return type(prims)(**{k: v[idx] for k, v in prims.__dict__.items()})


def surface_properties(scene: Scene, points, hits: Hits):
    """Unit normals ``(R, 3)`` and reflectivities ``(R,)`` at hit ``points`` (world frame).

    Rows without a hit get a zero normal and zero reflectivity.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.zeros_like(p)
    refl = np.zeros(len(p))
    m = hits.kind == KIND_GROUND
    if np.any(m):
        normals[m] = scene.ground.normal(p[m, 0], p[m, 1])
        refl[m] = scene.ground.reflectivity(p[m, 0], p[m, 1])
    m = hits.kind == KIND_BOX
    if np.any(m):
        bx, k = scene.boxes, hits.index[m]
        c, s = np.cos(bx.yaw[k]), np.sin(bx.yaw[k])
        rel = p[m] - bx.center[k]
        local = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1],
                                 rel[:, 2]])
        axis = np.argmax(np.abs(local) / bx.half[k], axis=1)
        nl = np.zeros_like(local)
        nl[np.arange(len(k)), axis] = np.sign(local[np.arange(len(k)), axis])
        normals[m] = np.column_stack([c * nl[:, 0] - s * nl[:, 1], s * nl[:, 0] + c * nl[:, 1],
                                      nl[:, 2]])
        refl[m] = bx.refl[k]
    m = hits.kind == KIND_CYLINDER
    if np.any(m):
        cy, k = scene.cylinders, hits.index[m]
        radial = np.column_stack([p[m, :2] - cy.xy[k], np.zeros(len(k))])
        radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-12)
        top = np.abs(p[m, 2] - cy.z1[k]) < 1e-6
        bottom = np.abs(p[m, 2] - cy.z0[k]) < 1e-6
        radial[top] = (0.0, 0.0, 1.0)
        radial[bottom] = (0.0, 0.0, -1.0)
        normals[m] = radial
        refl[m] = cy.refl[k]
    m = hits.kind == KIND_ELLIPSOID
    if np.any(m):
        el, k = scene.ellipsoids, hits.index[m]
        g = (p[m] - el.center[k]) / el.radii[k] ** 2
        normals[m] = g / np.linalg.norm(g, axis=1, keepdims=True)
        refl[m] = el.refl[k]
    return normals, refl


# ----------------------------------------------------------------------------
# Procedural street
# ----------------------------------------------------------------------------


class _Builder:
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


def _street_ground(rng: np.random.Generator, length: float, road: dict) -> Ground:
    """Rolling terrain along x and a cross profile with road crown, curbs and sidewalks."""
    knots = np.arange(-200.0, length + 200.0 + 1e-9, 30.0)
    knots[1:-1] += rng.uniform(-6.0, 6.0, len(knots) - 2)
    slopes = rng.uniform(-0.04, 0.04, len(knots))
    px = Profile1D.spline(knots, slopes)
    px = px.shifted(-float(px.value(0.0)))

    wl, wr = road["half_left"], road["half_right"]
    sl, sr = road["sidewalk_left"], road["sidewalk_right"]
    hl, hr = road["curb_left"], road["curb_right"]
    cw = 0.03  # curb face width (nearly vertical ramp)
    kappa = rng.uniform(0.008, 0.014) / max(wl, wr)
    e = rng.uniform(-0.008, 0.008)
    gl, gr = rng.uniform(0.008, 0.025, 2)
    breaks = [-(wl + sl), -(wl + cw), -wl, wr, wr + cw, wr + sr]
    slopes_y = [-gl, -hl / cw, 2.0 * kappa * wl + e, hr / cw, gr]
    curv = [0.0, 0.0, -kappa, 0.0, 0.0]
    py = Profile1D.chain(breaks, slopes_y, curv)
    py = py.shifted(-float(py.value(0.0)))

    mark_left = -wl + 2.3
    mark_right = wr - 2.3
    lines = np.array([[0.0, 0.07, rng.uniform(8.0, 12.0), 0.35],
                      [mark_left, 0.06, 0.0, 1.0],
                      [mark_right, 0.06, 0.0, 1.0]])
    refl_road, refl_side, refl_line = (float(v) for v in rng.uniform([0.08, 0.2, 0.55],
                                                                      [0.15, 0.3, 0.75]))
    return Ground(px, py, refl_road=refl_road, refl_side=refl_side, road_y=(-wl, wr), lines=lines,
                  refl_line=refl_line)


def _add_building(b: _Builder, rng, cx, cy, hx, hy, yaw, height, storey, facade):
    """A building box plus facade details; ``facade`` is the local y sign facing the road."""
    z_lo, z_hi = b.footprint_z(cx, cy, hx, hy, yaw)
    base = z_hi
    refl = float(rng.uniform(0.15, 0.6))
    frame = (cx, cy, yaw)
    top = base + height
    b.box(cx, cy, z_lo - 1.0, top, hx, hy, yaw, refl)
    n_storeys = max(int(round(height / storey)), 1)
    fy = facade * hy  # local y of the facade plane

    if n_storeys >= 4 and rng.random() < 0.35:  # set-back upper tier
        inset = rng.uniform(1.5, 4.0)
        w = hx * rng.uniform(0.5, 0.9)
        ox = rng.uniform(-(hx - w), hx - w)
        extra = rng.uniform(3.0, 9.0)
        b.local_box(frame, ox, -facade * inset / 2.0, top - 0.01, top + extra, w,
                    hy - inset / 2.0, refl)
    if rng.random() < 0.3:  # roof structures
        for _ in range(rng.integers(1, 4)):
            w, dpt = rng.uniform(0.6, 2.0, 2)
            lx, ly = rng.uniform(-hx + w, hx - w), rng.uniform(-hy + dpt, hy - dpt)
            b.local_box(frame, lx, ly, top - 0.01, top + rng.uniform(1.0, 3.0), w, dpt, 0.4)
    if rng.random() < 0.35:  # pilasters
        spacing = rng.uniform(3.0, 5.0)
        prot, w = rng.uniform(0.2, 0.5), rng.uniform(0.15, 0.3)
        xs = np.arange(-hx + w, hx - w + 1e-9, spacing)[:9]
        for lx in xs:
            b.local_box(frame, lx, fy + facade * prot / 2.0, z_lo - 0.5, top, w, prot / 2.0, refl)
    if n_storeys >= 2 and rng.random() < 0.4:  # balconies with solid parapets
        bay = rng.uniform(3.5, 5.5)
        w, dpt = rng.uniform(0.8, 1.4), rng.uniform(0.9, 1.5)
        xs = np.arange(-hx + bay / 2.0, hx - bay / 2.0 + 1e-9, bay)
        count = 0
        for k in range(1, n_storeys):
            for lx in xs:
                if count < 14 and rng.random() < 0.6:
                    z0 = base + k * storey
                    b.local_box(frame, lx, fy + facade * dpt / 2.0, z0, z0 + 1.05, w,
                                dpt / 2.0, refl * 0.8)
                    count += 1
    if rng.random() < 0.3:  # ground-floor awning
        w, dpt = hx * rng.uniform(0.3, 0.9), rng.uniform(1.2, 2.0)
        z0 = base + rng.uniform(2.6, 3.2)
        lx, thick = rng.uniform(-(hx - w), hx - w), rng.uniform(0.1, 0.25)
        b.local_box(frame, lx, fy + facade * dpt / 2.0, z0, z0 + thick, w, dpt / 2.0,
                    float(rng.uniform(0.3, 0.8)))
    if rng.random() < 0.35:  # entrance steps
        w, dpt = rng.uniform(1.0, 1.6), rng.uniform(0.6, 1.0)
        lx = rng.uniform(-(hx - w), hx - w)
        for step in range(int(rng.integers(1, 3))):
            ext = dpt * (2 - step) / 2.0
            b.local_box(frame, lx, fy + facade * ext / 2.0, z_lo - 0.5, base + 0.16 * (step + 1),
                        w, ext / 2.0, 0.3)
    if rng.random() < 0.3:  # cornice
        prot = rng.uniform(0.3, 0.6)
        z0 = top - rng.uniform(0.4, 0.8)
        b.local_box(frame, 0.0, fy + facade * prot / 2.0, z0, top, hx, prot / 2.0, refl)


def _add_building_row(b: _Builder, rng, side, y_front, x0, x1, gaps, depth, heights, front=True):
    """Buildings along one side of the street between ``x0`` and ``x1``; returns alley gaps."""
    alleys = []
    x = x0
    while x < x1:
        blocked = [g for g in gaps if g[0] - 1.0 <= x < g[1]]
        if blocked:
            x = blocked[0][1]
            continue
        if front and rng.random() < 0.2:
            gap = rng.uniform(2.5, 8.0)
            alleys.append((x, x + gap))
            x += gap
        elif not front and rng.random() < 0.4:
            x += rng.uniform(10.0, 35.0)
            continue
        width = rng.uniform(8.0, 28.0) if front else rng.uniform(15.0, 40.0)
        nxt = [g[0] for g in gaps if g[0] > x]
        if nxt and x + width > min(nxt):
            width = min(nxt) - x
            if width < 5.0:
                x = min(nxt)
                continue
        dpt = rng.uniform(*depth)
        storey = rng.uniform(2.9, 3.6)
        height = storey * int(rng.integers(*heights))
        hx, hy = width / 2.0, dpt / 2.0
        setback = rng.uniform(0.0, 3.0) if rng.random() < 0.5 else rng.uniform(0.0, 0.4)
        yaw = 0.0
        if front and rng.random() < 0.12:
            yaw = float(np.deg2rad(rng.uniform(10.0, 30.0)) * rng.choice([-1.0, 1.0]))
            hx, hy = min(hx, 9.0), min(hy, 7.0)
        # Push the footprint back until its road-side extent clears the facade line.
        reach = abs(np.sin(yaw)) * hx + np.cos(yaw) * hy
        cx = x + width / 2.0
        cy = side * (y_front + setback + reach)
        _add_building(b, rng, cx, cy, hx, hy, yaw, height, storey, -side)
        x += width + (rng.uniform(0.0, 0.3) if rng.random() < 0.3 else 0.0)
    return alleys


def _add_car(b: _Builder, rng, x_start, y, heading):
    """A parked car (body + cabin) or a van starting at ``x_start``; returns its length."""
    refl = float(rng.uniform(0.2, 0.9))
    c, s = np.cos(heading), np.sin(heading)
    if rng.random() < 0.15:
        length, width, h = rng.uniform(4.8, 6.0), rng.uniform(1.9, 2.1), rng.uniform(1.8, 2.3)
        total = length + 0.8
        x = x_start + total / 2.0 - 0.4 * c
        z = b.gz(x, y)
        b.box(x, y, z + 0.2, z + h, length / 2.0, width / 2.0, heading, refl)
        hood = length / 2.0 + 0.4
        b.box(x + c * hood, y + s * hood, z + 0.25, z + 1.0, 0.4, width / 2.0 * 0.95, heading, refl)
        return total
    length, width = rng.uniform(3.8, 5.0), rng.uniform(1.7, 1.9)
    body = rng.uniform(0.6, 0.8)
    x = x_start + length / 2.0
    z = b.gz(x, y) + 0.18
    b.box(x, y, z, z + body, length / 2.0, width / 2.0, heading, refl)
    cab_l = length * rng.uniform(0.42, 0.58)
    off = -rng.uniform(0.05, 0.3) * length
    b.box(x + c * off, y + s * off, z + body - 0.01, z + body + rng.uniform(0.45, 0.6), cab_l / 2.0,
          width / 2.0 * rng.uniform(0.85, 0.93), heading, refl * 0.7)
    return length


def _add_tree(b: _Builder, rng, x, y):
    """A trunk plus one or two crown ellipsoids."""
    z = b.gz(x, y)
    r, h = rng.uniform(0.12, 0.3), rng.uniform(1.8, 3.5)
    b.cylinder(x, y, z - 0.5, z + h + 0.3, r, float(rng.uniform(0.3, 0.5)))
    rx, ry, rz = rng.uniform(1.2, 3.0), rng.uniform(1.2, 3.0), rng.uniform(1.2, 2.8)
    refl = float(rng.uniform(0.35, 0.6))
    ox, oy = rng.uniform(-0.3, 0.3, 2)
    b.ellipsoid(x + ox, y + oy, z + h + 0.7 * rz, rx, ry, rz, refl)
    if rng.random() < 0.3:
        b.ellipsoid(x, y, z + h + 1.6 * rz, 0.6 * rx, 0.6 * ry, 0.7 * rz, refl)


def _add_pole(b: _Builder, rng, x, y, side):
    """A lamp post with an arm over the road, or a traffic sign."""
    z = b.gz(x, y)
    if rng.random() < 0.65:
        h, r = rng.uniform(6.0, 9.0), rng.uniform(0.07, 0.12)
        b.cylinder(x, y, z - 0.5, z + h, r, 0.45)
        arm = rng.uniform(1.2, 2.2)
        b.box(x, y - side * arm / 2.0, z + h - 0.12, z + h, 0.06, arm / 2.0, 0.0, 0.45)
        b.box(x, y - side * arm, z + h - 0.3, z + h - 0.05, 0.25, 0.15, 0.0, 0.7)
    else:
        h = rng.uniform(2.2, 3.0)
        b.cylinder(x, y, z - 0.5, z + h, 0.04, 0.5)
        b.box(x, y, z + h - 0.65, z + h, 0.03, 0.3, float(rng.uniform(-0.3, 0.3)), 0.9)


def _add_sidewalk_furniture(b: _Builder, rng, side, w, s, x0, x1, gaps):
    """Trees, poles, bins, benches and bushes along one sidewalk."""
    def free(x):
        return not any(g[0] - 2.0 <= x <= g[1] + 2.0 for g in gaps)

    x = x0 + rng.uniform(0.0, 10.0)
    while x < x1:  # trees
        if free(x) and rng.random() < 0.7:
            _add_tree(b, rng, x, side * (w + rng.uniform(0.9, min(1.6, s - 0.6))))
        x += rng.uniform(7.0, 14.0)
    x = x0 + rng.uniform(0.0, 20.0)
    while x < x1:  # poles
        if free(x):
            _add_pole(b, rng, x, side * (w + 0.4), side)
        x += rng.uniform(22.0, 35.0)
    x = x0 + rng.uniform(0.0, 15.0)
    while x < x1:  # bins, benches, bollards
        y = side * (w + s - rng.uniform(0.5, 1.0))
        z = b.gz(x, y)
        u = rng.random()
        if not free(x):
            pass
        elif u < 0.35:
            h, yaw = rng.uniform(0.8, 1.1), float(rng.uniform(-0.5, 0.5))
            b.box(x, y, z - 0.1, z + h, 0.3, 0.3, yaw, 0.5)
        elif u < 0.6:
            hw = rng.uniform(0.8, 1.1)
            b.box(x, y, z + 0.4, z + 0.47, hw, 0.22, 0.0, 0.35)
            b.box(x, y + side * 0.22, z + 0.45, z + 0.9, hw, 0.03, 0.0, 0.35)
        elif u < 0.8:
            for k in range(int(rng.integers(2, 5))):
                b.cylinder(x + 1.4 * k, side * (w + 0.25), z - 0.3, z + 0.9, 0.08, 0.6)
        else:
            b.cylinder(x, y, z - 0.2, z + rng.uniform(0.6, 1.0), rng.uniform(0.3, 0.5), 0.4)
        x += rng.uniform(6.0, 20.0)


def _add_bushes_and_walls(b: _Builder, rng, side, y_back, x0, x1, alleys, gaps):
    """Bushes and low walls at the back of a sidewalk, and walls closing some alleys."""
    x = x0 + rng.uniform(0.0, 8.0)
    while x < x1:
        y = side * (y_back + rng.uniform(0.3, 1.5))
        if rng.random() < 0.5 and not any(g[0] <= x <= g[1] for g in gaps):
            rx, ry, rz = rng.uniform(0.5, 1.3, 3)
            b.ellipsoid(x, y, b.gz(x, y) + 0.3 * rz, rx, ry, rz * 0.8, float(rng.uniform(0.4, 0.6)))
        x += rng.uniform(4.0, 15.0)
    for a0, a1 in alleys:
        if rng.random() < 0.6:
            y = side * (y_back + rng.uniform(0.5, 3.0))
            h = rng.uniform(1.2, 2.5)
            z_lo, _ = b.footprint_z((a0 + a1) / 2.0, y, (a1 - a0) / 2.0, 0.15, 0.0)
            z_top = b.gz((a0 + a1) / 2.0, y) + h
            if rng.random() < 0.5:  # wall with a gate opening
                g0 = rng.uniform(a0, a1 - 1.0)
                for lo, hi in ((a0, g0), (g0 + 1.0, a1)):
                    if hi - lo > 0.3:
                        b.box((lo + hi) / 2.0, y, z_lo - 0.5, z_top, (hi - lo) / 2.0, 0.12,
                              0.0, 0.3)
            else:
                b.box((a0 + a1) / 2.0, y, z_lo - 0.5, z_top, (a1 - a0) / 2.0, 0.12, 0.0, 0.3)
    n_walls = int(rng.integers(1, 4))
    for _ in range(n_walls):  # free-standing low walls / fences along the property line
        x = rng.uniform(x0, x1)
        length = rng.uniform(6.0, 20.0)
        if any(g[0] - length <= x <= g[1] for g in gaps):
            continue
        y = side * (y_back + 0.15)
        z_lo, _ = b.footprint_z(x, y, length / 2.0, 0.1, 0.0)
        b.box(x, y, z_lo - 0.5, b.gz(x, y) + rng.uniform(0.5, 1.3), length / 2.0, 0.1, 0.0, 0.35)


def make_street_scene(seed: int, length: float = 300.0, width: float = 80.0) -> Scene:
    """Procedural street along +x, ``length`` long and about ``width`` wide.

    The road is centred on ``y = 0`` (asymmetric half widths of 6.5-8.5 m),
    with parking lanes, curbs, sidewalks, rows of buildings with facade
    details (set-backs, pilasters, balconies, awnings, steps), one or two
    cross streets, a sparser back row of taller buildings, parked cars, trees,
    poles, street furniture, bushes and walls. ``scene.meta`` holds the road
    layout, including ``drive_y``: the lateral band where a sensor may drive.
    """
    rng = np.random.default_rng(seed)
    road = dict(half_left=float(rng.uniform(6.5, 8.5)), half_right=float(rng.uniform(6.5, 8.5)),
                sidewalk_left=float(rng.uniform(2.5, 5.0)),
                sidewalk_right=float(rng.uniform(2.5, 5.0)),
                curb_left=float(rng.uniform(0.1, 0.18)), curb_right=float(rng.uniform(0.1, 0.18)))
    ground = _street_ground(rng, length, road)
    b = _Builder(ground)
    x0, x1 = -30.0, length + 30.0
    n_cross = int(rng.integers(1, 3))
    cross = []
    for k in range(n_cross):
        xc = length * (k + 1) / (n_cross + 1) + rng.uniform(-20.0, 20.0)
        wc = rng.uniform(12.0, 18.0)
        cross.append((xc - wc / 2.0, xc + wc / 2.0, int(rng.choice([-1, 1, 0]))))  # 0: both sides
    half_width = width / 2.0
    sides = ((-1, road["half_left"], road["sidewalk_left"]),
             (1, road["half_right"], road["sidewalk_right"]))
    for side, w, s in sides:
        gaps = [(g0, g1) for g0, g1, gs in cross if gs in (0, side)]
        y_front = w + s
        alleys = _add_building_row(b, rng, side, y_front, x0, x1, gaps, (8.0, 16.0), (2, 9))
        back_front = min(y_front + 19.0, half_width - 8.0)
        _add_building_row(b, rng, side, back_front, x0, x1, gaps, (6.0, 10.0), (4, 13), front=False)
        _add_sidewalk_furniture(b, rng, side, w, s, x0, x1, gaps)
        _add_bushes_and_walls(b, rng, side, y_front, x0, x1, alleys, gaps)
        xc = x0 + rng.uniform(0.0, 6.0)
        while xc < x1:  # parked cars
            if rng.random() < 0.6 and not any(g[0] - 3.0 <= xc <= g[1] + 3.0 for g in gaps):
                flip = np.pi if rng.random() < 0.5 else 0.0
                heading = float(rng.normal(0.0, np.deg2rad(2.0)) + flip)
                xc += _add_car(b, rng, xc, side * (w - 1.15 + rng.normal(0.0, 0.1)), heading)
                xc += rng.uniform(0.8, 3.0)
            else:
                xc += rng.uniform(3.0, 10.0)
    meta = dict(kind="street", seed=int(seed), length=float(length), width=float(width),
                x_range=(0.0, float(length)), road=road,
                drive_y=(-(road["half_left"] - 2.8), road["half_right"] - 2.8),
                cross_streets=[(float(a), float(c)) for a, c, _ in cross])
    return b.scene(meta)
