"""An exact ray caster for the analytic scenes of :mod:`.scene`.

:func:`raycast` intersects rays sharing one origin with the whole scene and
returns the exact nearest hit (full occlusion). Primitives beyond the maximum
range are culled, and the remaining ones are culled per azimuth sector (only
primitives whose horizontal footprint overlaps a sector's azimuth interval are
tested against that sector's rays), which keeps a full 64-beam sweep cheap.
:func:`surface_properties` gives the normal and reflectivity at each hit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import (
    KIND_BOX,
    KIND_CYLINDER,
    KIND_ELLIPSOID,
    KIND_GROUND,
    KIND_NONE,
    Boxes,
    Cylinders,
    Ellipsoids,
    Ground,
    Scene,
)

_BOUNDARY_TOL = 1e-7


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
    C = (
        o[2]
        - (px.a[KX] + px.b[KX] * wx + px.c[KX] * wx * wx)
        - (py.a[KY] + py.b[KY] * wy + py.c[KY] * wy * wy)
    )  # (M,)
    B = dz - bx * dx - by * dy  # (n, M)
    A = -(px.c[KX] * dx * dx + py.c[KY] * dy * dy)  # (n, M)
    best = np.full(len(d), np.inf)
    for t in _quadratic_roots(A, B, C):
        with np.errstate(invalid="ignore"):
            x = o[0] + t * dx
            y = o[1] + t * dy
            ok = (
                (t > t_min)
                & (t <= t_max)
                & (x >= px.lo[KX] - _BOUNDARY_TOL)
                & (x <= px.hi[KX] + _BOUNDARY_TOL)
                & (y >= py.lo[KY] - _BOUNDARY_TOL)
                & (y <= py.hi[KY] + _BOUNDARY_TOL)
            )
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
    C = rel[:, 0] ** 2 + rel[:, 1] ** 2 - cy.radius**2  # (K,)
    best = np.full(B.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for t in _quadratic_roots(A, B, C):
            z = o[2] + t * dz
            best = _fmin_valid(best, t, (t > t_min) & (z >= cy.z0) & (z <= cy.z1))
        for zc in (cy.z0, cy.z1):
            t = (zc - o[2]) / dz
            px = rel[:, 0] + t * dx
            py = rel[:, 1] + t * dy
            best = _fmin_valid(best, t, (t > t_min) & (px * px + py * py <= cy.radius**2))
    return _nearest(best, t_min, t_max)


def _hit_ellipsoids(el: Ellipsoids, o, d, t_min, t_max):
    """Nearest hit on axis-aligned ellipsoids."""
    inv_r = 1.0 / el.radii  # (K, 3)
    ol = (o - el.center) * inv_r  # (K, 3)
    A = np.zeros((len(d), len(el)))
    B = np.zeros_like(A)
    for axis in range(3):
        da = d[:, axis : axis + 1] * inv_r[:, axis]  # (n, K)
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


def raycast(
    scene: Scene, origin, dirs, t_max: float, t_min: float = 1e-6, rays_per_sector: int = 1024
) -> Hits:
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
        families.append((KIND_BOX, scene.boxes, *_azimuth_bounds_boxes(scene.boxes, o, t_max), _hit_boxes))
    if len(scene.cylinders):
        cy = scene.cylinders
        hz = 0.5 * (cy.z1 - cy.z0)
        c3 = np.column_stack([cy.xy, 0.5 * (cy.z0 + cy.z1)])
        families.append(
            (
                KIND_CYLINDER,
                cy,
                *_azimuth_bounds_round(cy.xy, cy.radius, np.hypot(cy.radius, hz), c3, o, t_max),
                _hit_cylinders,
            )
        )
    if len(scene.ellipsoids):
        el = scene.ellipsoids
        bounds = _azimuth_bounds_round(
            el.center[:, :2], el.radii[:, :2].max(axis=1), el.radii.max(axis=1), el.center, o, t_max
        )
        families.append((KIND_ELLIPSOID, el, *bounds, _hit_ellipsoids))

    az = np.arctan2(d[:, 1], d[:, 0])
    n_sec = int(np.clip(n // max(rays_per_sector, 1), 1, 1440))
    sec = np.clip(((az + np.pi) * (n_sec / (2.0 * np.pi))).astype(np.int64), 0, n_sec - 1)
    order = np.argsort(sec, kind="stable")
    starts = np.searchsorted(sec[order], np.arange(n_sec + 1))
    for s in range(n_sec):
        ids = order[starts[s] : starts[s + 1]]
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
        local = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]])
        axis = np.argmax(np.abs(local) / bx.half[k], axis=1)
        nl = np.zeros_like(local)
        nl[np.arange(len(k)), axis] = np.sign(local[np.arange(len(k)), axis])
        normals[m] = np.column_stack([c * nl[:, 0] - s * nl[:, 1], s * nl[:, 0] + c * nl[:, 1], nl[:, 2]])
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
