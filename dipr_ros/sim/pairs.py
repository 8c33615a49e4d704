"""Registration pairs and drives with exact ground truth.

Every function is deterministic given its seed. Transforms are 4x4 float64
with ``p_target = R @ p_source + t``; ``T_target_source = inv(world_T_target)
@ world_T_source``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Iterator, Optional, Tuple, Union

import numpy as np
from scipy.spatial import cKDTree

from .lidar import LidarModel, get_model, scan, sensor_pose
from .rgbd import DepthCamera, fragment, free_camera_spot, make_room, sample_view, view_trajectory
from .scene import Scene
from .street import make_street_scene

Range = Union[float, Tuple[float, float]]

_TAG_PAIR, _TAG_SCENE, _TAG_SCAN = 0, 1, 2


def derive_seed(*keys: int) -> int:
    """A 63-bit seed derived deterministically from integer ``keys``."""
    state = np.random.SeedSequence([int(k) for k in keys]).generate_state(2, dtype=np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1]))


def _sample_range(rng: np.random.Generator, value: Range) -> float:
    if np.ndim(value) == 0:
        return float(value)
    lo, hi = value
    return float(rng.uniform(lo, hi))


def _range_bounds(value: Range, tol: float = 0.0) -> Tuple[float, float]:
    if np.ndim(value) == 0:
        return float(value) - tol, float(value) + tol
    return float(value[0]), float(value[1])


def overlap_ratio(source, target, T_target_source, radius: float = 0.0375) -> float:
    """Fraction of source points with a target point within ``radius`` after applying the GT."""
    src = np.asarray(source, dtype=np.float64)
    T = np.asarray(T_target_source, dtype=np.float64)
    if len(src) == 0 or len(target) == 0:
        return 0.0
    d, _ = cKDTree(np.asarray(target, dtype=np.float64)).query(
        src @ T[:3, :3].T + T[:3, 3], distance_upper_bound=radius
    )
    return float(np.mean(np.isfinite(d)))


def relative_yaw_deg(T) -> float:
    """Yaw (degrees) of the rotation part of a 4x4 transform."""
    T = np.asarray(T)
    return float(np.degrees(np.arctan2(T[1, 0], T[0, 0])))


# ----------------------------------------------------------------------------
# LiDAR pairs
# ----------------------------------------------------------------------------


def _street_spot(scene: Scene, rng: np.random.Generator, clearance: float = 0.6):
    """A random drivable sensor position ``(x, y)`` on the street."""
    x0, x1 = scene.meta["x_range"]
    margin = min(40.0, 0.25 * (x1 - x0))
    y0, y1 = scene.meta["drive_y"]
    for _ in range(1000):
        x, y = rng.uniform(x0 + margin, x1 - margin), rng.uniform(y0 + 0.3, y1 - 0.3)
        if scene.clearance(x, y) >= clearance:
            return x, y
    raise RuntimeError("no free sensor position in the scene")


def _on_street(scene: Scene, x: float, y: float, clearance: float = 0.6) -> bool:
    x0, x1 = scene.meta["x_range"]
    y0, y1 = scene.meta["drive_y"]
    return x0 <= x <= x1 and y0 <= y <= y1 and scene.clearance(x, y) >= clearance


def lidar_pair(
    seed: int,
    baseline: Range = (2.0, 10.0),
    max_yaw_deg: float = 60.0,
    model: Union[str, LidarModel] = "hdl64",
    azimuth_steps: Optional[int] = None,
    scene: Optional[Scene] = None,
    scene_seed: Optional[int] = None,
    street_length: float = 300.0,
    sensor_height: float = 1.73,
) -> dict:
    """Two LiDAR sweeps of one street with known relative pose.

    The target sensor stands at a random drivable spot heading along the
    street; the source sensor is ``baseline`` metres away horizontally (a
    float, or uniform in a ``(lo, hi)`` range) in a random direction, with a
    yaw offset uniform in ``[-max_yaw_deg, max_yaw_deg]``; both follow the
    terrain tilt. The scene is ``scene`` if given, else the street generated
    from ``scene_seed`` (default ``seed``).

    Returns ``source (N, 3)``, ``target (M, 3)`` float32 in their sensor
    frames, ``T_target_source (4, 4)`` float64, ``source_intensity``,
    ``target_intensity`` (float32) and ``meta`` (seeds, model, sampled
    baseline and yaw offset, both world poses, ``source_ring``/``target_ring``).
    """
    ss = np.random.SeedSequence(int(seed))
    rng_pose, rng_src, rng_tgt = (np.random.default_rng(s) for s in ss.spawn(3))
    scene_seed = int(seed) if scene_seed is None else int(scene_seed)
    if scene is None:
        scene = make_street_scene(scene_seed, length=street_length)
    m = get_model(model, azimuth_steps)

    b = _sample_range(rng_pose, baseline)
    yaw_off = float(np.deg2rad(rng_pose.uniform(-max_yaw_deg, max_yaw_deg)))
    for _ in range(100):
        xt, yt = _street_spot(scene, rng_pose)
        for _ in range(200):
            phi = rng_pose.uniform(-np.pi, np.pi)
            xs, ys = xt + b * np.cos(phi), yt + b * np.sin(phi)
            if _on_street(scene, xs, ys):
                break
        else:
            continue
        break
    else:
        raise RuntimeError(f"could not place a source sensor at baseline {b:.2f} m")
    flip = np.pi if rng_pose.random() < 0.5 else 0.0
    heading = float(rng_pose.normal(0.0, np.deg2rad(4.0)) + flip)
    world_T_target = sensor_pose(scene, xt, yt, heading, sensor_height)
    world_T_source = sensor_pose(scene, xs, ys, heading + yaw_off, sensor_height)
    target = scan(scene, world_T_target, m, rng_tgt)
    source = scan(scene, world_T_source, m, rng_src)
    T = np.linalg.inv(world_T_target) @ world_T_source
    meta = dict(
        seed=int(seed),
        scene_seed=scene_seed,
        model=m.name,
        azimuth_steps=m.azimuth_steps,
        baseline=b,
        yaw_deg=float(np.degrees(yaw_off)),
        world_T_target=world_T_target,
        world_T_source=world_T_source,
        source_ring=source["ring"],
        target_ring=target["ring"],
    )
    return dict(
        source=source["points"],
        target=target["points"],
        T_target_source=T,
        source_intensity=source["intensity"],
        target_intensity=target["intensity"],
        meta=meta,
    )


def lidar_pairs(
    n: int, seed: int, pairs_per_scene: int = 4, street_length: float = 300.0, start: int = 0, **kwargs
) -> Iterator[dict]:
    """Yield LiDAR pairs ``start`` .. ``n - 1``; pair ``i`` uses seed ``derive_seed(seed, 0, i)``
    (the same pair whatever ``start`` and ``n``).

    Consecutive blocks of ``pairs_per_scene`` pairs share one street (seed
    ``derive_seed(seed, 1, i // pairs_per_scene)``). ``kwargs`` go to
    :func:`lidar_pair`.
    """
    scene, scene_key = None, None
    for i in range(start, n):
        block = i // max(int(pairs_per_scene), 1)
        if block != scene_key:
            scene_seed = derive_seed(seed, _TAG_SCENE, block)
            scene, scene_key = make_street_scene(scene_seed, length=street_length), block
        yield lidar_pair(derive_seed(seed, _TAG_PAIR, i), scene=scene, scene_seed=scene_seed, **kwargs)


def lidar_drive(
    seed: int,
    num_scans: int,
    speed_mps: float = 10.0,
    rate_hz: float = 10.0,
    model: Union[str, LidarModel] = "hdl64",
    azimuth_steps: Optional[int] = None,
    weave_amplitude: float = 1.2,
    sensor_height: float = 1.73,
    scene: Optional[Scene] = None,
) -> dict:
    """A drive along the street at constant speed, one sweep every ``1 / rate_hz`` s.

    The path follows ``+x`` with a gentle sinusoidal weave (wavelength
    80-160 m, amplitude up to ``weave_amplitude`` within the drivable band),
    and the heading is tangent to it. The street (seed ``seed``) is made long
    enough for the drive (its length, hence its layout, depends on the drive
    length once that exceeds 200 m). Returns ``scans`` (list of ``(N_k, 3)`` float32 in
    the sensor frame), ``intensities``, ``poses`` (list of ``world_T_sensor``),
    ``stamps`` (seconds) and ``meta``.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _TAG_PAIR]))
    distance = speed_mps * max(num_scans - 1, 0) / rate_hz
    if scene is None:
        scene = make_street_scene(int(seed), length=max(300.0, distance + 100.0))
    m = get_model(model, azimuth_steps)
    x_lo = scene.meta["x_range"][0] + 40.0
    if x_lo + distance > scene.meta["x_range"][1]:
        raise ValueError(f"a {distance:.0f} m drive does not fit in the given street")
    y0, y1 = scene.meta["drive_y"]
    yc = 0.5 * (y0 + y1)
    amp = min(weave_amplitude, max(0.5 * (y1 - y0) - 0.5, 0.0))
    wavelength, phase = rng.uniform(80.0, 160.0), rng.uniform(0.0, 2.0 * np.pi)
    xs = x_lo + 0.05 * np.arange(int((distance * 1.05 + 5.0) / 0.05))  # fixed grid: prefix-stable
    k = 2.0 * np.pi / wavelength
    ys = yc + amp * np.sin(k * xs + phase)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))])
    stamps = np.arange(num_scans) / rate_hz
    x_k = np.interp(speed_mps * stamps, arc, xs)
    y_k = yc + amp * np.sin(k * x_k + phase)
    yaw_k = np.arctan(amp * k * np.cos(k * x_k + phase))
    scans, intensities, poses = [], [], []
    for i in range(num_scans):
        T = sensor_pose(scene, float(x_k[i]), float(y_k[i]), float(yaw_k[i]), sensor_height)
        out = scan(scene, T, m, np.random.default_rng(derive_seed(seed, _TAG_SCAN, i)))
        scans.append(out["points"])
        intensities.append(out["intensity"])
        poses.append(T)
    meta = dict(
        seed=int(seed),
        model=m.name,
        azimuth_steps=m.azimuth_steps,
        speed_mps=float(speed_mps),
        rate_hz=float(rate_hz),
        wavelength=float(wavelength),
        amplitude=float(amp),
    )
    return dict(
        scans=scans, intensities=intensities, poses=poses, stamps=[float(s) for s in stamps], meta=meta
    )


# ----------------------------------------------------------------------------
# RGB-D pairs
# ----------------------------------------------------------------------------


def _candidate_view(room: Scene, rng: np.random.Generator, eye_a, target_a, max_tries: int = 200):
    """A second view near ``(eye_a, target_a)``: shifted eye and look-at point."""
    lx, ly, _ = room.meta["size"]
    for _ in range(max_tries):
        shift_e = rng.uniform(0.0, 1.5)
        shift_t = rng.uniform(0.0, 2.5)
        a_e, a_t = rng.uniform(-np.pi, np.pi, 2)
        dz = rng.uniform(-0.2, 0.2)
        eye = eye_a + np.array([shift_e * np.cos(a_e), shift_e * np.sin(a_e), dz])
        tgt = np.array(
            [target_a[0] + shift_t * np.cos(a_t), target_a[1] + shift_t * np.sin(a_t), rng.uniform(0.2, 1.2)]
        )
        tgt[:2] = np.clip(tgt[:2], 0.2, [lx - 0.2, ly - 0.2])
        if free_camera_spot(room, *eye) and 1.2 <= np.linalg.norm(tgt - eye) <= 3.2:
            return eye, tgt
    return None


def rgbd_pair(
    seed: int,
    overlap: Range = (0.3, 0.7),
    room: Optional[Scene] = None,
    room_seed: Optional[int] = None,
    camera: DepthCamera = DepthCamera(),
    n_frames: int = 8,
    voxel: float = 0.01,
    radius: float = 0.0375,
    max_attempts: int = 60,
) -> dict:
    """Two fragments of one room whose measured overlap lies in ``overlap``.

    ``overlap`` is a ``(lo, hi)`` range or a float (then +-0.05). Overlap is
    the fraction of source points with a target point within ``radius`` after
    GT alignment. Second views are sampled near the first and screened with a
    cheap low-resolution render before the full fragment is made; if none
    qualifies within ``max_attempts`` the closest one is returned and
    ``meta['overlap_in_range']`` is False.

    Returns ``source (N, 3)``, ``target (M, 3)`` float32 (each in its first
    camera's frame), ``T_target_source (4, 4)`` and ``meta``.
    """
    lo, hi = _range_bounds(overlap, 0.05)
    ss = np.random.SeedSequence(int(seed))
    rng_view, rng_tgt, rng_src = (np.random.default_rng(s) for s in ss.spawn(3))
    room_seed = int(seed) if room_seed is None else int(room_seed)
    if room is None:
        room = make_room(room_seed)
    coarse = replace(camera, width=max(camera.width // 4, 8), height=max(camera.height // 4, 6))

    eye_a, tgt_a = sample_view(room, rng_view)
    poses_a = view_trajectory(eye_a, tgt_a, rng_view, n_frames)
    frag_a = fragment(room, poses_a, rng_tgt, camera, voxel)
    tree_a = cKDTree(frag_a["points"].astype(np.float64))
    a_T_world = np.linalg.inv(poses_a[0])

    best = None
    attempts = 0
    for attempts in range(1, max_attempts + 1):  # noqa: B007 - the count is used after the loop
        cand = _candidate_view(room, rng_view, eye_a, tgt_a)
        if cand is None:
            continue
        poses_b = view_trajectory(*cand, rng_view, n_frames)
        rough = fragment(room, poses_b, None, coarse, 0.0, noise=False)["points"].astype(np.float64)
        T_ab = a_T_world @ poses_b[0]
        d, _ = tree_a.query(rough @ T_ab[:3, :3].T + T_ab[:3, 3], distance_upper_bound=radius)
        estimate = float(np.mean(np.isfinite(d))) if len(d) else 0.0
        if not (lo - 0.05 <= estimate <= hi + 0.05):
            continue
        rng_b = np.random.default_rng(rng_src.integers(2**63))
        frag_b = fragment(room, poses_b, rng_b, camera, voxel)
        ov = overlap_ratio(frag_b["points"], frag_a["points"], T_ab, radius)
        miss = max(lo - ov, ov - hi, 0.0)
        if best is None or miss < best[0]:
            best = (miss, ov, frag_b, T_ab)
        if miss == 0.0:
            break
    if best is None:
        raise RuntimeError("could not find a second view with any overlap")
    miss, ov, frag_b, T_ab = best
    meta = dict(
        seed=int(seed),
        room_seed=room_seed,
        overlap=ov,
        overlap_in_range=bool(miss == 0.0),
        overlap_range=(lo, hi),
        attempts=attempts,
        world_T_target=frag_a["world_T_fragment"],
        world_T_source=frag_b["world_T_fragment"],
        target_camera_poses=frag_a["camera_poses"],
        source_camera_poses=frag_b["camera_poses"],
        voxel=float(voxel),
    )
    return dict(source=frag_b["points"], target=frag_a["points"], T_target_source=T_ab, meta=meta)


def rgbd_pairs(n: int, seed: int, pairs_per_room: int = 3, start: int = 0, **kwargs) -> Iterator[dict]:
    """Yield RGB-D pairs ``start`` .. ``n - 1``; pair ``i`` uses seed ``derive_seed(seed, 0, i)``
    (the same pair whatever ``start`` and ``n``).

    Blocks of ``pairs_per_room`` pairs share one room (seed
    ``derive_seed(seed, 1, i // pairs_per_room)``). ``kwargs`` go to
    :func:`rgbd_pair`.
    """
    room, room_key = None, None
    for i in range(start, n):
        block = i // max(int(pairs_per_room), 1)
        if block != room_key:
            room_seed = derive_seed(seed, _TAG_SCENE, block)
            room, room_key = make_room(room_seed), block
        yield rgbd_pair(derive_seed(seed, _TAG_PAIR, i), room=room, room_seed=room_seed, **kwargs)
