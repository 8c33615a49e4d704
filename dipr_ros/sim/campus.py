"""An open campus (:func:`make_campus_scene`): rolling lawns, a meandering path, sparse large
buildings set far back, scattered trees, lamp posts, hedges and benches. Large distances and few
structures: the opposite of the street's canyon."""

from __future__ import annotations

import numpy as np

from .scene import Ground, Profile1D, Scene, SceneBuilder

ROUTE_STEP = 0.05  # (m) spacing of the route's polyline


def _campus_ground(rng: np.random.Generator, length: float) -> Ground:
    """Gentle slopes in x and y (lawn and paved path alike: one reflectivity)."""
    knots_x = np.arange(-250.0, length + 250.0 + 1e-9, 45.0)
    px = Profile1D.spline(knots_x, rng.uniform(-0.03, 0.03, len(knots_x)))
    knots_y = np.arange(-200.0, 200.0 + 1e-9, 50.0)
    py = Profile1D.spline(knots_y, rng.uniform(-0.02, 0.02, len(knots_y)))
    px = px.shifted(-float(px.value(0.0)))
    py = py.shifted(-float(py.value(0.0)))
    refl = float(rng.uniform(0.2, 0.32))
    return Ground(px, py, refl_road=refl, refl_side=refl)


def _route(rng: np.random.Generator, length: float) -> np.ndarray:
    """The path ``(M, 2)``: along +x from 0 with two superposed meanders (amplitudes 6-12 m and
    2-4 m, wavelengths 120-200 m and 50-80 m), sampled every ROUTE_STEP in x."""
    a1, a2 = rng.uniform(6.0, 12.0), rng.uniform(2.0, 4.0)
    k1, k2 = 2.0 * np.pi / rng.uniform(120.0, 200.0), 2.0 * np.pi / rng.uniform(50.0, 80.0)
    p1, p2 = rng.uniform(0.0, 2.0 * np.pi, 2)
    x = ROUTE_STEP * np.arange(int(length / ROUTE_STEP) + 1)
    y = a1 * (np.sin(k1 * x + p1) - np.sin(p1)) + a2 * (np.sin(k2 * x + p2) - np.sin(p2))
    return np.column_stack([x, y])


def _route_y_span(route: np.ndarray, x0: float, x1: float) -> tuple[float, float]:
    """Min and max route y over x in [x0, x1] (the route's own y beyond its ends)."""
    xs = route[:, 0]
    sel = (xs >= x0) & (xs <= x1)
    ys = route[sel, 1] if np.any(sel) else route[[0 if x1 < xs[0] else -1], 1]
    return float(ys.min()), float(ys.max())


def _add_buildings(b: SceneBuilder, rng, route: np.ndarray, length: float):
    """Large buildings 15-60 m off the path on both sides, 30-90 m apart."""
    for side in (-1.0, 1.0):
        x = -60.0 + rng.uniform(0.0, 40.0)
        while x < length + 60.0:
            hx, hy = rng.uniform(8.0, 30.0), rng.uniform(6.0, 20.0)
            yaw = float(rng.uniform(-0.6, 0.6))
            reach = float(np.hypot(hx, hy))
            lo, hi = _route_y_span(route, x - reach, x + reach)
            gap = rng.uniform(15.0, 60.0)
            cy = hi + gap + reach if side > 0 else lo - gap - reach
            z_lo, z_hi = b.footprint_z(x, cy, hx, hy, yaw)
            top = z_hi + rng.uniform(6.0, 20.0)
            refl = float(rng.uniform(0.2, 0.6))
            b.box(x, cy, z_lo - 1.0, top, hx, hy, yaw, refl)
            if rng.random() < 0.4:  # a lower wing
                wx, wy = hx * rng.uniform(0.3, 0.6), hy * rng.uniform(0.5, 0.9)
                lx = rng.choice([-1.0, 1.0]) * (hx + wx - 0.5)
                b.local_box((x, cy, yaw), lx, 0.0, z_lo - 1.0, z_hi + rng.uniform(3.0, 6.0), wx, wy, refl)
            x += 2.0 * hx + rng.uniform(30.0, 90.0)


def _add_trees(b: SceneBuilder, rng, route: np.ndarray, length: float, count: int):
    """Trees (trunk + one or two crowns) scattered up to 45 m off the path, crowns 2 m clear of it."""
    for _ in range(count):
        x = rng.uniform(-30.0, length + 30.0)
        rx, ry, rz = rng.uniform(1.5, 4.0), rng.uniform(1.5, 4.0), rng.uniform(1.5, 3.5)
        crown = max(rx, ry)
        lo, hi = _route_y_span(route, x - crown - 2.0, x + crown + 2.0)
        off = rng.uniform(crown + 2.0, 45.0)  # the crown clear of the path by 2 m and more
        y = hi + off if rng.random() < 0.5 else lo - off
        z = b.gz(x, y)
        r, h = rng.uniform(0.15, 0.45), rng.uniform(2.0, 4.5)
        b.cylinder(x, y, z - 0.5, z + h + 0.3, r, float(rng.uniform(0.3, 0.5)))
        refl = float(rng.uniform(0.35, 0.6))
        b.ellipsoid(x, y, z + h + 0.7 * rz, rx, ry, rz, refl)
        if rng.random() < 0.3:
            b.ellipsoid(x, y, z + h + 1.6 * rz, 0.6 * rx, 0.6 * ry, 0.7 * rz, refl)


def _add_path_furniture(b: SceneBuilder, rng, route: np.ndarray, length: float):
    """Lamp posts every 25-40 m, hedges and benches beside the path."""
    step = int(round(1.0 / ROUTE_STEP))
    coarse = route[::step]  # (K, 2) one per metre
    heading = np.arctan2(np.gradient(coarse[:, 1]), np.gradient(coarse[:, 0]))
    s = rng.uniform(0.0, 20.0)
    while s < length:
        i = int(s)
        side = rng.choice([-1.0, 1.0])
        nx, ny = -np.sin(heading[i]) * side, np.cos(heading[i]) * side
        px, py = coarse[i, 0] + 2.5 * nx, coarse[i, 1] + 2.5 * ny
        z = b.gz(px, py)
        b.cylinder(px, py, z - 0.5, z + rng.uniform(4.0, 6.0), 0.08, 0.45)
        s += rng.uniform(25.0, 40.0)
    s = rng.uniform(0.0, 15.0)
    while s < length:
        i = int(s)
        side = rng.choice([-1.0, 1.0])
        nx, ny = -np.sin(heading[i]) * side, np.cos(heading[i]) * side
        d = rng.uniform(3.2, 5.0)
        px, py = coarse[i, 0] + d * nx, coarse[i, 1] + d * ny
        z = b.gz(px, py)
        if rng.random() < 0.5:  # hedge along the path
            half = rng.uniform(2.0, 5.0)  # short: the path's bends stay clear of its ends
            b.box(
                px,
                py,
                z - 0.3,
                z + rng.uniform(0.6, 1.2),
                half,
                rng.uniform(0.4, 0.7),
                float(heading[i]),
                0.45,
            )
        else:  # bench
            b.box(px, py, z + 0.4, z + 0.47, 0.9, 0.22, float(heading[i]), 0.35)
            b.box(px + 0.22 * nx, py + 0.22 * ny, z + 0.45, z + 0.9, 0.9, 0.03, float(heading[i]), 0.35)
        s += rng.uniform(10.0, 30.0)


def make_campus_scene(seed: int, length: float = 300.0) -> Scene:
    """Procedural open campus along +x with a meandering path ``length`` m long (in x).

    ``scene.meta`` holds ``route`` ``(M, 2)``: the path's centre line (x from 0 to ``length``),
    where a sensor may travel, and ``sensor_height`` (1.2 m: a small vehicle or robot).
    """
    if length <= 0:
        raise ValueError(f"length: expected a positive path length in m, got {length}")
    rng = np.random.default_rng(seed)
    ground = _campus_ground(rng, length)
    route = _route(rng, length)
    b = SceneBuilder(ground)
    _add_buildings(b, rng, route, length)
    _add_trees(b, rng, route, length, count=int(0.4 * (length + 60.0)))
    _add_path_furniture(b, rng, route, length)
    meta = dict(kind="campus", seed=int(seed), length=float(length), route=route, sensor_height=1.2)
    return b.scene(meta)
