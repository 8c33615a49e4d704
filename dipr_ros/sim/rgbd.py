"""Indoor RGB-D-like fragments (3DMatch style) rendered from procedural rooms.

:func:`make_room` builds a furnished room as a :class:`~dipr_ros.sim.scene.Scene`
(floor ``z = 0``, walls and ceiling as boxes, furniture from boxes, cylinders
and ellipsoids). :func:`render_depth` ray casts a pinhole depth camera with a
range-dependent noise model, and :func:`fragment` fuses a few depth frames into
one voxel-downsampled cloud expressed in the first camera's frame.

Camera frames follow the optical convention: x right, y down, z forward.
Room coordinates span ``[0, Lx] x [0, Ly] x [0, H]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..core.ops import voxel_grid
from .raycast import Hits, raycast, surface_properties
from .scene import Ground, Scene, SceneBuilder

# ----------------------------------------------------------------------------
# Room generation
# ----------------------------------------------------------------------------


class _RoomBuilder(SceneBuilder):
    """Builder that also records furniture footprints as ``(x, y, radius, top)``."""

    def __init__(self, size):
        super().__init__(Ground.flat(0.0, refl=0.4))
        self.size = size
        self.obstacles: list = []

    def world(self, frame, lx, ly):
        cx, cy, yaw = frame
        c, s = np.cos(yaw), np.sin(yaw)
        return cx + c * lx - s * ly, cy + s * lx + c * ly

    def local_cylinder(self, frame, lx, ly, z0, z1, r, refl):
        x, y = self.world(frame, lx, ly)
        self.cylinder(x, y, z0, z1, r, refl)

    def local_ellipsoid(self, frame, lx, ly, z, rx, ry, rz, refl):
        x, y = self.world(frame, lx, ly)
        self.ellipsoid(x, y, z, rx, ry, rz, refl)


def _legs(b, frame, hx, hy, z1, w, inset, refl):
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            b.local_box(frame, sx * (hx - inset), sy * (hy - inset), 0.0, z1, w, w, refl)


def _clutter(b, rng, frame, hx, hy, z, count):
    """Small objects (books, mugs, balls) on a horizontal surface at height ``z``."""
    for _ in range(count):
        lx, ly = rng.uniform(-hx * 0.8, hx * 0.8), rng.uniform(-hy * 0.8, hy * 0.8)
        u = rng.random()
        refl = float(rng.uniform(0.2, 0.9))
        if u < 0.45:
            w, d, h = rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.15), rng.uniform(0.02, 0.25)
            b.box(*b.world(frame, lx, ly), z, z + h, w, d, float(rng.uniform(-np.pi, np.pi)), refl)
        elif u < 0.8:
            h, r = rng.uniform(0.08, 0.3), rng.uniform(0.03, 0.08)
            b.local_cylinder(frame, lx, ly, z, z + h, r, refl)
        else:
            r = rng.uniform(0.05, 0.12)
            b.local_ellipsoid(frame, lx, ly, z + r, r, r, r, refl)


def _table(b, rng, frame, hx, hy):
    h, top = rng.uniform(0.7, 0.78), rng.uniform(0.03, 0.05)
    refl = float(rng.uniform(0.3, 0.7))
    b.local_box(frame, 0.0, 0.0, h - top, h, hx, hy, refl)
    _legs(b, frame, hx, hy, h - top, rng.uniform(0.02, 0.035), 0.06, refl)
    _clutter(b, rng, frame, hx, hy, h, int(rng.integers(0, 4)))
    return h


def _chair(b, rng, frame, hx, hy):
    seat = rng.uniform(0.43, 0.48)
    refl = float(rng.uniform(0.2, 0.6))
    b.local_box(frame, 0.0, 0.0, seat - 0.04, seat, hx, hy, refl)
    _legs(b, frame, hx, hy, seat - 0.04, 0.015, 0.03, refl)
    top = seat + rng.uniform(0.35, 0.5)
    b.local_box(frame, 0.0, hy - 0.02, seat, top, hx, 0.02, refl)
    return top


def _shelf(b, rng, frame, hx, hy):
    h = rng.uniform(1.2, 2.0)
    refl = float(rng.uniform(0.3, 0.7))
    t = 0.02
    for sx in (-1.0, 1.0):
        b.local_box(frame, sx * (hx - t / 2), 0.0, 0.0, h, t / 2, hy, refl)
    b.local_box(frame, 0.0, hy - 0.005, 0.0, h, hx, 0.005, refl)
    n_boards = int(rng.integers(3, 6))
    boards = np.linspace(0.0, h - t, n_boards + 1)
    for z in boards:
        b.local_box(frame, 0.0, 0.0, z, z + t, hx - t, hy, refl)
    for z0, z1 in zip(boards[:-1], boards[1:]):  # books
        x = -hx + t
        while x < hx - t - 0.05:
            w = rng.uniform(0.015, 0.05)
            if rng.random() < 0.6:
                bh = min(rng.uniform(0.15, 0.3), z1 - z0 - t - 0.01)
                bd = hy * rng.uniform(0.6, 0.95)
                b.local_box(frame, x + w, hy - bd, z0 + t, z0 + t + bh, w, bd, float(rng.uniform(0.2, 0.9)))
            x += 2 * w + (rng.uniform(0.05, 0.3) if rng.random() < 0.2 else 0.0)
            if len(b.boxes) > 600:
                return h
    return h


def _sofa(b, rng, frame, hx, hy):
    refl = float(rng.uniform(0.2, 0.6))
    seat, back, arm_w = rng.uniform(0.4, 0.46), rng.uniform(0.75, 0.9), rng.uniform(0.12, 0.22)
    b.local_box(frame, 0.0, 0.0, 0.05, seat, hx - arm_w, hy, refl)
    b.local_box(frame, 0.0, hy - 0.1, 0.05, back, hx - arm_w, 0.1, refl)
    arm_h = rng.uniform(0.55, 0.65)
    for sx in (-1.0, 1.0):
        b.local_box(frame, sx * (hx - arm_w / 2), 0.0, 0.05, arm_h, arm_w / 2, hy, refl)
    for _ in range(int(rng.integers(0, 3))):
        r = rng.uniform(0.18, 0.25)
        lx = rng.uniform(-hx + 0.5, hx - 0.5)
        b.local_ellipsoid(frame, lx, hy - 0.3, seat + r * 0.9, r, 0.08, r, float(rng.uniform(0.3, 0.8)))
    return back


def _cabinet(b, rng, frame, hx, hy):
    h = rng.uniform(0.7, 1.1)
    refl = float(rng.uniform(0.3, 0.7))
    b.local_box(frame, 0.0, 0.0, 0.0, h, hx, hy, refl)
    n_drawers = int(rng.integers(2, 5))
    for z in np.linspace(0.1, h - 0.1, n_drawers):  # handles
        w = rng.uniform(0.05, 0.12)
        b.local_box(frame, 0.0, -hy - 0.015, z - 0.01, z + 0.01, w, 0.015, 0.8)
    _clutter(b, rng, frame, hx, hy, h, int(rng.integers(0, 4)))
    return h


def _desk(b, rng, frame, hx, hy):
    h = _table(b, rng, frame, hx, hy)
    mw = rng.uniform(0.25, 0.35)
    b.local_box(frame, rng.uniform(-0.2, 0.2), hy * 0.4, h, h + 0.12, 0.04, 0.04, 0.3)
    b.local_box(frame, 0.0, hy * 0.4, h + 0.12, h + 0.12 + rng.uniform(0.25, 0.35), mw, 0.015, 0.2)
    b.local_cylinder(frame, hx - 0.15, hy * 0.5, h, h + 0.4, 0.015, 0.5)
    b.local_cylinder(frame, hx - 0.15, hy * 0.5, h + 0.4, h + 0.5, 0.1, 0.8)
    return h + 0.5


def _bed(b, rng, frame, hx, hy):
    refl = float(rng.uniform(0.3, 0.8))
    b.local_box(frame, 0.0, 0.0, 0.05, rng.uniform(0.4, 0.55), hx, hy, refl)
    top = rng.uniform(0.9, 1.2)
    b.local_box(frame, 0.0, hy - 0.03, 0.0, top, hx, 0.03, float(rng.uniform(0.3, 0.7)))
    for sx in (-0.5, 0.5):
        b.local_ellipsoid(frame, sx * hx, hy - 0.3, 0.6, 0.3, 0.15, 0.1, 0.8)
    return top


def _plant(b, rng, frame, hx, hy):
    r, h = min(hx, hy) * 0.6, rng.uniform(0.25, 0.45)
    b.local_cylinder(frame, 0.0, 0.0, 0.0, h, r, float(rng.uniform(0.3, 0.6)))
    fr, fz = rng.uniform(0.25, 0.45), rng.uniform(0.3, 0.6)
    b.local_ellipsoid(frame, 0.0, 0.0, h + fz * 0.8, fr, fr * rng.uniform(0.8, 1.2), fz, 0.5)
    return h + 1.8 * fz


def _floor_lamp(b, rng, frame, hx, hy):
    h = rng.uniform(1.4, 1.8)
    b.local_cylinder(frame, 0.0, 0.0, 0.0, 0.03, 0.15, 0.5)
    b.local_cylinder(frame, 0.0, 0.0, 0.0, h, 0.015, 0.5)
    b.local_cylinder(frame, 0.0, 0.0, h - 0.1, h + 0.15, rng.uniform(0.15, 0.22), 0.85)
    return h + 0.15


def _box_stack(b, rng, frame, hx, hy):
    z = 0.0
    for _ in range(int(rng.integers(1, 4))):
        h = rng.uniform(0.2, 0.45)
        s = rng.uniform(0.7, 1.0)
        x, y = b.world(frame, rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05))
        b.box(
            x,
            y,
            z,
            z + h,
            hx * s,
            hy * s,
            frame[2] + float(rng.uniform(-0.3, 0.3)),
            float(rng.uniform(0.4, 0.6)),
        )
        z += h
    return z


def _bin(b, rng, frame, hx, hy):
    h = rng.uniform(0.3, 0.6)
    b.local_cylinder(frame, 0.0, 0.0, 0.0, h, min(hx, hy), float(rng.uniform(0.2, 0.7)))
    return h


# name: (builder, width range, depth range, against-wall probability, max count)
_FURNITURE = {
    "table": (_table, (0.8, 1.8), (0.6, 1.0), 0.2, 2),
    "chair": (_chair, (0.42, 0.5), (0.42, 0.5), 0.1, 4),
    "shelf": (_shelf, (0.6, 1.6), (0.28, 0.4), 1.0, 2),
    "sofa": (_sofa, (1.6, 2.4), (0.8, 0.95), 0.8, 1),
    "cabinet": (_cabinet, (0.6, 1.2), (0.4, 0.6), 0.9, 2),
    "desk": (_desk, (1.0, 1.6), (0.6, 0.8), 1.0, 1),
    "bed": (_bed, (1.0, 1.8), (1.9, 2.1), 1.0, 1),
    "plant": (_plant, (0.3, 0.5), (0.3, 0.5), 0.5, 2),
    "floor_lamp": (_floor_lamp, (0.3, 0.3), (0.3, 0.3), 0.5, 1),
    "boxes": (_box_stack, (0.3, 0.6), (0.3, 0.5), 0.5, 2),
    "bin": (_bin, (0.3, 0.5), (0.3, 0.5), 0.5, 2),
}


def _walls(b: _RoomBuilder, rng, lx, ly, h):
    """Walls, ceiling and wall-mounted details; returns inward wall descriptions."""
    t = 0.15
    refl = float(rng.uniform(0.5, 0.8))
    b.box(-t / 2, ly / 2, -0.5, h, t / 2, ly / 2 + t, 0.0, refl)
    b.box(lx + t / 2, ly / 2, -0.5, h, t / 2, ly / 2 + t, 0.0, refl)
    b.box(lx / 2, -t / 2, -0.5, h, lx / 2 + t, t / 2, 0.0, refl)
    b.box(lx / 2, ly + t / 2, -0.5, h, lx / 2 + t, t / 2, 0.0, refl)
    b.box(lx / 2, ly / 2, h, h + t, lx / 2 + t, ly / 2 + t, 0.0, float(rng.uniform(0.6, 0.9)))
    # Each wall: (point on wall, inward normal, tangent, length).
    walls = [
        ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), ly),
        ((lx, ly), (-1.0, 0.0), (0.0, -1.0), ly),
        ((lx, 0.0), (0.0, 1.0), (-1.0, 0.0), lx),
        ((0.0, ly), (0.0, -1.0), (1.0, 0.0), lx),
    ]
    for p0, n, tg, length in walls:  # baseboards
        frame = _wall_frame(p0, n, tg, length / 2)
        b.local_box(frame, 0.0, -0.01, 0.0, 0.08, length / 2, 0.012, 0.7)
    order = rng.permutation(4)
    feats = ["column", "chimney", "window", "door", "pictures", "pictures", "shelf"]
    for k, feat in enumerate(rng.permutation(feats)):
        p0, n, tg, length = walls[order[k % 4]]
        s = rng.uniform(0.7, length - 0.7)
        frame = _wall_frame(p0, n, tg, s)
        if feat == "column" and rng.random() < 0.6:
            w, d = rng.uniform(0.15, 0.25), rng.uniform(0.15, 0.3)
            b.local_box(frame, 0.0, -d, 0.0, h, w, d, refl)
            b.obstacles.append((*b.world(frame, 0.0, -d), max(w, d) * 1.5, h))
        elif feat == "chimney" and rng.random() < 0.5:
            w, d = rng.uniform(0.4, 0.8), rng.uniform(0.15, 0.3)
            b.local_box(frame, 0.0, -d, 0.0, h, w, d, refl)
            b.obstacles.append((*b.world(frame, 0.0, -d), w + 0.1, h))
        elif feat == "window":
            w, zs = rng.uniform(0.5, 0.9), rng.uniform(0.8, 1.0)
            b.local_box(frame, 0.0, -0.1, zs - 0.05, zs, w + 0.05, 0.1, 0.8)
            b.local_box(frame, 0.0, -0.05, zs - 0.6, zs - 0.15, w * 0.9, 0.05, 0.6)
            for sx in (-1.0, 1.0):
                b.local_box(frame, sx * w, -0.03, zs, zs + 1.3, 0.04, 0.03, 0.8)
            b.local_box(frame, 0.0, -0.03, zs + 1.3, zs + 1.36, w + 0.04, 0.03, 0.8)
        elif feat == "door":
            w = 0.45
            for sx in (-1.0, 1.0):
                b.local_box(frame, sx * (w + 0.04), -0.025, 0.0, 2.1, 0.04, 0.025, 0.9)
            b.local_box(frame, 0.0, -0.025, 2.1, 2.18, w + 0.08, 0.025, 0.9)
            b.local_box(frame, 0.0, -0.01, 0.0, 2.1, w, 0.01, float(rng.uniform(0.3, 0.7)))
            b.local_box(frame, w - 0.1, -0.04, 1.0, 1.03, 0.06, 0.02, 0.9)
        elif feat == "pictures":
            w, hh, z = rng.uniform(0.2, 0.6), rng.uniform(0.15, 0.45), rng.uniform(1.3, 1.8)
            b.local_box(frame, 0.0, -0.015, z - hh, z + hh, w, 0.015, float(rng.uniform(0.2, 0.9)))
        elif feat == "shelf":
            w, z = rng.uniform(0.4, 0.7), rng.uniform(1.4, 1.9)
            b.local_box(frame, 0.0, -0.12, z, z + 0.03, w, 0.12, 0.6)
            shelf_frame = (*b.world(frame, 0.0, -0.12), frame[2])
            _clutter(b, rng, shelf_frame, w, 0.1, z + 0.03, int(rng.integers(1, 4)))
    if rng.random() < 0.6:  # ceiling lamp
        x, y = rng.uniform(0.3 * lx, 0.7 * lx), rng.uniform(0.3 * ly, 0.7 * ly)
        b.cylinder(x, y, h - 0.6, h, 0.01, 0.5)
        b.ellipsoid(x, y, h - 0.7, 0.22, 0.22, 0.15, 0.85)
    return walls


def _wall_frame(p0, n, tg, s):
    """Frame on a wall at arc length ``s``: local +y points into the wall, x along it."""
    x = p0[0] + tg[0] * s
    y = p0[1] + tg[1] * s
    return (x, y, float(np.arctan2(n[0], -n[1])))


def make_room(seed: int) -> Scene:
    """A furnished room from ``seed`` (4-7.5 m wide, 2.5-3 m high).

    ``scene.meta`` holds ``size = (Lx, Ly, H)`` and ``obstacles``: furniture
    footprints as rows ``(x, y, radius, top_height)`` used to place cameras.
    """
    rng = np.random.default_rng(seed)
    lx, ly, h = (float(v) for v in rng.uniform([4.0, 4.0, 2.5], [7.0, 7.5, 3.0]))
    b = _RoomBuilder((lx, ly, h))
    walls = _walls(b, rng, lx, ly, h)
    names = list(_FURNITURE)
    counts = {k: 0 for k in names}
    n_items = int(np.clip(lx * ly / 3.0, 6, 14)) + int(rng.integers(0, 3))
    placed = 0
    for _ in range(200):
        if placed >= n_items:
            break
        name = names[int(rng.integers(len(names)))]
        build, wr, dr, p_wall, max_count = _FURNITURE[name]
        if counts[name] >= max_count:
            continue
        hx, hy = rng.uniform(*wr) / 2, rng.uniform(*dr) / 2
        if rng.random() < p_wall:
            p0, n, tg, length = walls[int(rng.integers(4))]
            if length < 2 * hx + 0.4:
                continue
            frame = _wall_frame(p0, n, tg, rng.uniform(hx + 0.2, length - hx - 0.2))
            cx, cy = b.world(frame, 0.0, -(hy + 0.02))
            frame = (cx, cy, frame[2])
        else:
            cx, cy = rng.uniform(0.6 + hx, lx - 0.6 - hx), rng.uniform(0.6 + hy, ly - 0.6 - hy)
            frame = (cx, cy, float(rng.uniform(-np.pi, np.pi)))
        radius = float(np.hypot(hx, hy))
        if any(np.hypot(cx - ox, cy - oy) < radius + orad * 0.8 for ox, oy, orad, _ in b.obstacles):
            continue
        top = build(b, rng, frame, hx, hy)
        b.obstacles.append((cx, cy, radius, float(top)))
        counts[name] += 1
        placed += 1
    meta = dict(
        kind="room", seed=int(seed), size=(lx, ly, h), obstacles=np.array(b.obstacles, dtype=np.float64)
    )
    return b.scene(meta)


# ----------------------------------------------------------------------------
# Depth camera
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class DepthCamera:
    """Pinhole depth camera with a Kinect-like axial noise model.

    Depth noise sigma is ``noise_a + noise_b * (z - noise_z0)**2`` metres.
    Pixels whose surface is seen at more than ``max_incidence_deg`` from its
    normal, or dropped with probability ``dropout``, have no depth.
    """

    width: int = 160
    height: int = 120
    fov_deg: tuple = (60.0, 45.0)
    depth_min: float = 0.3
    depth_max: float = 3.5
    noise_a: float = 0.0012
    noise_b: float = 0.0019
    noise_z0: float = 0.4
    dropout: float = 0.02
    max_incidence_deg: float = 80.0

    def rays(self) -> np.ndarray:
        """Per-pixel rays in the camera frame with unit z, shape ``(H * W, 3)``, row-major."""
        fx = 0.5 * self.width / np.tan(np.deg2rad(self.fov_deg[0]) / 2)
        fy = 0.5 * self.height / np.tan(np.deg2rad(self.fov_deg[1]) / 2)
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        x = (u - 0.5 * self.width) / fx
        y = (v - 0.5 * self.height) / fy
        return np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1)


def look_at(eye, target, roll: float = 0.0) -> np.ndarray:
    """``world_T_camera`` (optical frame) at ``eye`` looking at ``target`` with world +z up."""
    eye = np.asarray(eye, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    c, s = np.cos(roll), np.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, fwd, eye
    return T


def render_depth(
    scene: Scene,
    world_T_camera,
    camera: DepthCamera = DepthCamera(),
    rng: Optional[np.random.Generator] = None,
    noise: bool = True,
) -> np.ndarray:
    """Noisy depth image ``(H, W)`` float32 in metres (0 where there is no valid depth)."""
    rng = np.random.default_rng(0) if rng is None else rng
    T = np.asarray(world_T_camera, dtype=np.float64)
    rays_c = camera.rays()  # (P, 3), unit z
    norm = np.linalg.norm(rays_c, axis=1)
    dirs_w = (rays_c / norm[:, None]) @ T[:3, :3].T  # (P, 3)
    hits = raycast(
        scene, T[:3, 3], dirs_w, t_max=camera.depth_max * float(norm.max()) + 0.1, rays_per_sector=256
    )
    depth = hits.t / norm  # (P,) axial depth
    n = len(depth)
    gauss = rng.standard_normal(n)
    keep = rng.random(n) >= camera.dropout
    hit = np.isfinite(depth)
    idx = np.nonzero(hit)[0]
    p = T[:3, 3] + hits.t[idx, None] * dirs_w[idx]
    normals, _ = surface_properties(scene, p, Hits(hits.t[idx], hits.kind[idx], hits.index[idx]))
    cos_inc = np.ones(n)
    cos_inc[idx] = np.abs(np.sum(normals * dirs_w[idx], axis=1))
    if noise:
        sigma = camera.noise_a + camera.noise_b * (depth - camera.noise_z0) ** 2
        depth = depth + np.where(hit, gauss * sigma, 0.0)
    else:
        keep = np.ones(n, dtype=bool)
    ok = (
        hit
        & keep
        & (depth >= camera.depth_min)
        & (depth <= camera.depth_max)
        & (cos_inc >= np.cos(np.deg2rad(camera.max_incidence_deg)))
    )
    return np.where(ok, depth, 0.0).astype(np.float32).reshape(camera.height, camera.width)


def backproject(depth, camera: DepthCamera = DepthCamera()) -> np.ndarray:
    """Camera-frame points ``(N, 3)`` float64 from the valid pixels of ``depth``."""
    d = np.asarray(depth, dtype=np.float64).reshape(-1)
    m = d > 0
    return camera.rays()[m] * d[m, None]


def voxel_downsample(points, voxel: float) -> np.ndarray:
    """Centroid of the points in each occupied voxel, ordered by voxel key (float64; the points
    themselves for voxel <= 0)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if voxel <= 0 or len(p) == 0:
        return p.copy()
    return voxel_grid(p, voxel)


def fragment(
    room: Scene,
    camera_poses,
    rng: Optional[np.random.Generator] = None,
    camera: DepthCamera = DepthCamera(),
    voxel: float = 0.01,
    noise: bool = True,
) -> dict:
    """Fuse depth frames from ``camera_poses`` (F, 4, 4 ``world_T_camera``) into one cloud.

    Points are expressed in the first camera's frame (the fragment frame) and
    voxel-downsampled (centroid per ``voxel`` cell; 0 disables it). Returns
    ``points (N, 3)`` float32, ``world_T_fragment (4, 4)``, ``camera_poses
    (F, 4, 4)`` and ``num_raw`` (fused points before downsampling).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    poses = np.asarray(camera_poses, dtype=np.float64).reshape(-1, 4, 4)
    frag_T_world = np.linalg.inv(poses[0])
    clouds = []
    for T in poses:
        pc = backproject(render_depth(room, T, camera, rng, noise), camera)  # (n, 3) camera frame
        M = frag_T_world @ T
        clouds.append(pc @ M[:3, :3].T + M[:3, 3])
    raw = np.concatenate(clouds, axis=0)
    pts = voxel_downsample(raw, voxel)
    return dict(
        points=pts.astype(np.float32),
        world_T_fragment=poses[0].copy(),
        camera_poses=poses,
        num_raw=int(len(raw)),
    )


def free_camera_spot(room: Scene, x: float, y: float, z: float, margin: float = 0.35) -> bool:
    """Whether a camera at ``(x, y, z)`` is inside the room and clear of tall furniture."""
    lx, ly, h = room.meta["size"]
    if not (margin <= x <= lx - margin and margin <= y <= ly - margin and 0.2 <= z <= h - 0.2):
        return False
    obs = room.meta["obstacles"]
    if len(obs) == 0:
        return True
    near = np.hypot(obs[:, 0] - x, obs[:, 1] - y) < obs[:, 2] + margin
    return not np.any(near & (obs[:, 3] > z - 0.3))


def sample_view(room: Scene, rng: np.random.Generator, distance=(1.4, 3.0), max_tries: int = 500):
    """Random camera ``eye (3,)`` and look-at ``target (3,)`` inside ``room``."""
    lx, ly, h = room.meta["size"]
    for _ in range(max_tries):
        eye = np.array(
            [rng.uniform(0.5, lx - 0.5), rng.uniform(0.5, ly - 0.5), rng.uniform(1.2, min(1.8, h - 0.4))]
        )
        if not free_camera_spot(room, *eye):
            continue
        target = np.array([rng.uniform(0.2, lx - 0.2), rng.uniform(0.2, ly - 0.2), rng.uniform(0.2, 1.2)])
        if distance[0] <= np.linalg.norm(target - eye) <= distance[1]:
            return eye, target
    raise RuntimeError("could not place a camera in the room")


def view_trajectory(
    eye,
    target,
    rng: np.random.Generator,
    n_frames: int = 8,
    sweep: float = 0.8,
    pan: float = 2.0,
    jitter: float = 0.1,
) -> np.ndarray:
    """A short hand-held-like sweep of ``n_frames`` poses (F, 4, 4) around one view.

    The eye slides ``sweep`` metres sideways while the look-at point pans
    ``pan`` metres the same way, with small random jitter and roll.
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    fwd = target - eye
    side = np.cross(fwd, [0.0, 0.0, 1.0])
    side /= max(np.linalg.norm(side), 1e-9)
    s = np.linspace(-0.5, 0.5, n_frames)
    poses = []
    for k in range(n_frames):
        e = eye + s[k] * sweep * side + rng.normal(0.0, jitter * 0.3, 3)
        t = target + s[k] * pan * side + rng.normal(0.0, jitter, 3)
        poses.append(look_at(e, t, roll=float(rng.normal(0.0, np.deg2rad(3.0)))))
    return np.stack(poses)
