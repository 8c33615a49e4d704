"""An indoor hall and corridor (:func:`make_indoor_scene`): a tall hall with pillars, shelves and
tables, opening into a long narrow corridor whose walls, door recesses and ceiling lights are
all that vary along it: a direction a scan matcher cannot pin down (degenerate)."""

from __future__ import annotations

import numpy as np

from .scene import Ground, Scene, SceneBuilder

ROUTE_STEP = 0.05  # (m) spacing of the route's polyline
WALL = 0.3  # (m) wall thickness


def _walls_with_gaps(b: SceneBuilder, x0, x1, y, z1, gaps, refl, recess=0.0, side=1.0):
    """A wall along x at ``y`` from ``x0`` to ``x1`` with openings ``[(g0, g1)]``; behind each
    opening a back wall ``recess`` further out (a door recess) when ``recess`` > 0."""
    edges = [x0] + [v for g in sorted(gaps) for v in g] + [x1]
    for a, c in zip(edges[0::2], edges[1::2]):
        if c - a > 1e-3:
            b.box(0.5 * (a + c), y, -0.5, z1, 0.5 * (c - a), 0.5 * WALL, 0.0, refl)
    if recess > 0:
        for g0, g1 in gaps:
            b.box(0.5 * (g0 + g1), y + side * recess, -0.5, z1, 0.5 * (g1 - g0), 0.5 * WALL, 0.0, refl * 0.8)


def _hall(b: SceneBuilder, hx, hy, height, corridor_w, corridor_h, refl):
    """Walls and ceiling of the hall ``[0, hx] x [-hy/2, hy/2]``, open to the corridor at x = hx."""
    y0, y1 = -0.5 * hy, 0.5 * hy
    b.box(0.5 * hx, y0 - 0.5 * WALL, -0.5, height, 0.5 * hx + WALL, 0.5 * WALL, 0.0, refl)
    b.box(0.5 * hx, y1 + 0.5 * WALL, -0.5, height, 0.5 * hx + WALL, 0.5 * WALL, 0.0, refl)
    b.box(-0.5 * WALL, 0.0, -0.5, height, 0.5 * WALL, 0.5 * hy, 0.0, refl)
    for lo, hi in ((y0, -0.5 * corridor_w), (0.5 * corridor_w, y1)):  # east wall around the opening
        b.box(hx + 0.5 * WALL, 0.5 * (lo + hi), -0.5, height, 0.5 * WALL, 0.5 * (hi - lo), 0.0, refl)
    b.box(hx + 0.5 * WALL, 0.0, corridor_h, height, 0.5 * WALL, 0.5 * corridor_w, 0.0, refl)  # lintel
    b.box(0.5 * hx, 0.0, height, height + 0.3, 0.5 * hx + WALL, 0.5 * hy + WALL, 0.0, refl * 0.7)


def _hall_contents(b: SceneBuilder, rng, hx, hy, route, clearance=1.5):
    """Pillars on a grid, shelves along the long walls, tables: none within ``clearance`` of the route."""

    def free(x, y, r):
        return np.min(np.hypot(route[:, 0] - x, route[:, 1] - y)) > clearance + r

    pitch = rng.uniform(6.0, 9.0)
    for x in np.arange(pitch, hx - 1.0, pitch):
        for y in np.arange(-0.5 * hy + pitch, 0.5 * hy - 1.0, pitch):
            if free(x, y, 0.4):
                if rng.random() < 0.5:
                    b.cylinder(x, y, -0.5, 20.0, rng.uniform(0.25, 0.4), 0.5)
                else:
                    b.box(x, y, -0.5, 20.0, 0.3, 0.3, 0.0, 0.5)
    for side in (-1.0, 1.0):  # shelves against the long walls
        x = rng.uniform(1.0, 3.0)
        while x < hx - 3.0:
            w = rng.uniform(1.0, 2.5)
            y = side * (0.5 * hy - 0.35)
            if free(x + w, y, 0.4):
                b.box(x + w, y, 0.0, rng.uniform(1.8, 2.4), w, 0.3, 0.0, float(rng.uniform(0.3, 0.7)))
            x += 2.0 * w + rng.uniform(0.5, 3.0)
    for _ in range(int(rng.integers(3, 7))):  # tables
        x, y = rng.uniform(2.0, hx - 2.0), rng.uniform(-0.5 * hy + 2.0, 0.5 * hy - 2.0)
        w, d = rng.uniform(0.6, 1.2), rng.uniform(0.4, 0.8)
        if free(x, y, np.hypot(w, d)):
            b.box(x, y, 0.72, 0.76, w, d, float(rng.uniform(-0.5, 0.5)), 0.4)
            b.box(x, y, 0.0, 0.72, 0.9 * w, 0.9 * d, 0.0, 0.3)


def _corridor(b: SceneBuilder, rng, x0, length, width, height, refl):
    """Walls (door recesses every 4-9 m on either side), ceiling and lights of the corridor
    ``[x0, x0 + length] x [-width/2, width/2]``, closed at its far end."""
    x1 = x0 + length
    for side in (-1.0, 1.0):
        gaps, x = [], x0 + rng.uniform(2.0, 6.0)
        while x < x1 - 2.0:
            w = rng.uniform(0.9, 1.2)
            gaps.append((x, x + w))
            x += w + rng.uniform(4.0, 9.0)
        y = side * (0.5 * width + 0.5 * WALL)
        _walls_with_gaps(b, x0, x1, y, height, gaps, refl, recess=0.25, side=side)
    b.box(x1 + 0.5 * WALL, 0.0, -0.5, height, 0.5 * WALL, 0.5 * width + WALL, 0.0, refl)
    b.box(
        0.5 * (x0 + x1), 0.0, height, height + 0.3, 0.5 * length + WALL, 0.5 * width + WALL, 0.0, refl * 0.7
    )
    pitch = rng.uniform(2.5, 4.0)
    for x in np.arange(x0 + 1.0, x1 - 0.5, pitch):  # ceiling lights
        b.box(x, 0.0, height - 0.06, height + 0.01, 0.6, 0.15, 0.0, 0.8)


def _route(hx, hy, length) -> np.ndarray:
    """Through the hall from x = 2 on a C1 bump (``hy / 4`` off the axis halfway), then straight
    down the corridor's axis to 2 m before its end; ``(M, 2)`` every ROUTE_STEP in x."""
    x = 2.0 + ROUTE_STEP * np.arange(int((hx + length - 4.0) / ROUTE_STEP) + 1)
    u = np.clip((x - 2.0) / (hx - 2.0), 0.0, 1.0)
    # in the corridor y = 0 exactly (its axis)
    y = np.where(u < 1.0, 0.25 * hy * 0.5 * (1.0 - np.cos(2.0 * np.pi * u)), 0.0)
    return np.column_stack([x, y])


def make_indoor_scene(seed: int, corridor_length: float = 60.0) -> Scene:
    """Procedural hall (24-36 x 16-24 m, 5-8 m high) opening into a corridor
    ``corridor_length`` m long (2-3 m wide, 2.6-3 m high), on a flat floor.

    ``scene.meta`` holds ``route`` ``(M, 2)`` (through the hall, then down the corridor),
    ``sensor_height`` (0.8 m: a robot or a hand-held rig), the hall's and corridor's extents.
    """
    if corridor_length < 10.0:
        raise ValueError(f"corridor_length: expected >= 10 m, got {corridor_length}")
    rng = np.random.default_rng(seed)
    hx, hy, height = rng.uniform(24.0, 36.0), rng.uniform(16.0, 24.0), rng.uniform(5.0, 8.0)
    width, c_height = rng.uniform(2.0, 3.0), rng.uniform(2.6, 3.0)
    refl = float(rng.uniform(0.3, 0.6))
    b = SceneBuilder(Ground.flat(0.0, refl=float(rng.uniform(0.2, 0.4))))
    route = _route(hx, hy, corridor_length)
    _hall(b, hx, hy, height, width, c_height, refl)
    _hall_contents(b, rng, hx, hy, route[route[:, 0] < hx])
    _corridor(b, rng, hx, corridor_length, width, c_height, refl)
    meta = dict(
        kind="indoor",
        seed=int(seed),
        route=route,
        sensor_height=0.8,
        hall=(float(hx), float(hy), float(height)),
        corridor=(float(hx), float(hx + corridor_length), float(width), float(c_height)),
    )
    return b.scene(meta)
