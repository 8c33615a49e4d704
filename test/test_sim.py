"""Tests for the deterministic simulators in dipr_ros.sim."""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dipr_ros.sim import (
    DepthCamera,
    Ground,
    Scene,
    fragment,
    hdl64,
    lidar_drive,
    lidar_pair,
    lidar_pairs,
    make_room,
    make_street_scene,
    os1_64,
    overlap_ratio,
    raycast,
    relative_yaw_deg,
    render_depth,
    rgbd_pair,
    rgbd_pairs,
    sample_view,
    scan,
    sensor_pose,
    view_trajectory,
    voxel_downsample,
)
from dipr_ros.sim.lidar import beam_directions
from dipr_ros.sim.scene import KIND_GROUND

from numerics import PHYSICAL_TOLERANCE, elementwise_rtol, gamma, reduction_atol, unit_roundoff

STEPS = 256  # reduced azimuth resolution keeps the tests fast
F64 = np.float64
# R^T R - I (2-norm) of sensor_pose's rotation: five chained <= 3-term steps over unit vectors
# (normalise the ground normal, f . n, project f, normalise, cross product), 3 x entrywise
SENSOR_POSE_DEFECT = 3 * reduction_atol(F64, 3, 1.0, depth=5)
# np.linalg.inv (LAPACK gesv) of a pose: |A X - I| <= gamma(3n) |L| |U| |X| (Higham, ASNA Thm 9.4),
# <= 3 * 3 * 4 in the rotation block (|L|, |X| <= 1, partial pivoting's growth <= 2^(3-1)), twice
# in X^T X; a product of two poses adds 3 reduction_atol(3 terms of unit vectors)
INVERSE_DEFECT = 2 * 36 * gamma(12, F64)
PRODUCT_DEFECT = 3 * reduction_atol(F64, 3, 1.0)
# rgbd's look_at: the same five steps (normalise, cross, normalise, cross, roll), and the roll's
# (cos, sin) 2 TRIG off unit length (np.cos / np.sin: 4 ulp each)
LOOK_AT_DEFECT = 3 * reduction_atol(F64, 3, 1.0, depth=5) + 2 * elementwise_rtol(F64, 4)
RGBD_DEFECT = INVERSE_DEFECT + 2 * LOOK_AT_DEFECT + PRODUCT_DEFECT  # inv(look_at) @ look_at


def _transform(points, T):
    p = np.asarray(points, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def _nn(source, target, T):
    """Nearest-neighbour distances (N,) from transformed source points to the target."""
    return cKDTree(np.asarray(target, dtype=np.float64)).query(_transform(source, T))[0]


def _assert_rigid(T, defect):
    """T is a rigid transform whose R^T R - I is within `defect` (2-norm) by construction."""
    assert T.shape == (4, 4) and T.dtype == np.float64
    # R R^T - I: the defect and this product's own 3-term rounding
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), rtol=0, atol=defect + PRODUCT_DEFECT)
    # det(R)^2 = det(I + D) within 3 |D| of 1; LU's backward error gamma(9) |L| |U| (<= 3 * 4,
    # Higham Thm 9.3) moves det by <= ||R^-1||_F ||dR||_F <= sqrt(3) * 3 * 12 gamma(9)
    det_atol = 1.5 * defect * (1 + defect) + math.sqrt(3) * 36 * gamma(9, F64) + gamma(3, F64)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0, rel=0, abs=det_atol)
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def street():
    return make_street_scene(0)


# ---------------------------------------------------------------- scenes --


def test_street_scene_is_deterministic():
    a, b, c = make_street_scene(3), make_street_scene(3), make_street_scene(4)
    for fam in ("boxes", "cylinders", "ellipsoids"):
        for key, value in getattr(a, fam).__dict__.items():
            np.testing.assert_array_equal(value, getattr(b, fam).__dict__[key])
    assert len(a.boxes) > 200 and len(a.cylinders) > 20 and len(a.ellipsoids) > 20
    assert len(a.boxes) != len(c.boxes) or not np.array_equal(a.boxes.center, c.boxes.center)
    x = np.linspace(-50.0, 350.0, 50)
    np.testing.assert_array_equal(a.ground_height(x, 0.0 * x), b.ground_height(x, 0.0 * x))


def test_street_scene_extent(street):
    centers = street.boxes.center
    assert centers[:, 0].min() < 10.0 and centers[:, 0].max() > 290.0
    assert np.abs(centers[:, 1]).max() < 45.0 and np.abs(centers[:, 1]).max() > 30.0
    y0, y1 = street.meta["drive_y"]
    assert y0 < 0.0 < y1


@pytest.mark.numerics
def test_culling_matches_brute_force(street):
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(6000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origin = np.array([120.0, 1.0, street.ground_height(120.0, 1.0) + 1.7])
    fast = raycast(street, origin, dirs, t_max=120.0)
    # A single sector means no azimuth culling at all. Culling only drops candidates: each ray's
    # distance to a primitive is the same elementwise arithmetic either way, the nearest a min.
    slow = raycast(street, origin, dirs, t_max=120.0, rays_per_sector=10**9)
    np.testing.assert_array_equal(fast.t, slow.t)
    np.testing.assert_array_equal(fast.kind, slow.kind)


@pytest.mark.numerics
def test_ground_hit_is_first_crossing(street):
    ground_only = Scene.from_primitives(street.ground)
    pose = sensor_pose(street, 60.0, 2.0, 0.3)
    dirs, _, _ = beam_directions(hdl64(16))
    dirs = dirs @ pose[:3, :3].T  # (R, 3)
    hits = raycast(ground_only, pose[:3, 3], dirs, t_max=150.0)
    assert np.all(hits.kind[np.isfinite(hits.t)] == KIND_GROUND)
    ok = np.isfinite(hits.t)
    p = pose[:3, 3] + hits.t[ok, None] * dirs[ok]
    # the residual z - h(x, y) of the root t of the patch's quadratic: the coefficients', the
    # stable root formula's and this evaluation's rounding (<= 10 steps each) of its terms
    magnitude = abs(pose[2, 3]) + hits.t[ok] * np.abs(dirs[ok, 2])
    for profile, axis in ((street.ground.px, 0), (street.ground.py, 1)):
        k = profile.segment(p[:, axis])
        w = np.abs(pose[axis, 3] - profile.ref[k]) + hits.t[ok] * np.abs(dirs[ok, axis])
        magnitude += np.abs(profile.a[k]) + np.abs(profile.b[k]) * w + np.abs(profile.c[k]) * w * w
    atol = reduction_atol(F64, 9, 1.0, depth=2) * magnitude
    assert np.all(np.abs(p[:, 2] - street.ground_height(p[:, 0], p[:, 1])) <= atol)
    # Dense marching: every ray is above the ground before its hit, and misses stay above it.
    ts = np.linspace(0.05, 150.0, 3000)
    q = pose[:3, 3] + ts[None, :, None] * dirs[:, None, :]  # (R, S, 3)
    above = q[..., 2] - street.ground_height(q[..., 0], q[..., 1]) > 0
    before = ts[None, :] < np.where(ok, hits.t, np.inf)[:, None] - PHYSICAL_TOLERANCE  # 1 mm before
    assert np.all(above | ~before)


@pytest.mark.numerics
def test_sensor_pose_on_ground(street):
    T = sensor_pose(street, 100.0, -1.5, 0.4, height=1.73)
    _assert_rigid(T, SENSOR_POSE_DEFECT)
    # the height and the z axis are these very calls' results (same code, same inputs)
    assert T[2, 3] == street.ground_height(100.0, -1.5) + 1.73
    np.testing.assert_array_equal(T[:3, 2], street.ground_normal(100.0, -1.5))
    assert np.degrees(np.arctan2(T[1, 0], T[0, 0])) == pytest.approx(np.degrees(0.4), abs=0.5)


# ----------------------------------------------------------------- LiDAR --


@pytest.mark.numerics
@pytest.mark.parametrize("make_model", [hdl64, os1_64])
def test_scan_shapes_ranges_rings(street, make_model):
    model = make_model(STEPS)
    out = scan(street, sensor_pose(street, 150.0, 0.5, 0.2), model, np.random.default_rng(1))
    n = len(out["points"])
    assert out["points"].shape == (n, 3) and out["points"].dtype == np.float32
    assert out["intensity"].shape == (n,) and out["intensity"].dtype == np.float32
    assert out["ring"].shape == (n,) and out["ring"].dtype == np.uint16
    assert out["time"].shape == (n,) and out["time"].dtype == np.float32
    assert 0.6 * STEPS * 64 < n < 0.97 * STEPS * 64  # dropout removes some returns
    r = np.linalg.norm(out["points"].astype(np.float64), axis=1)
    slack = elementwise_rtol(np.float32, 1) * model.max_range  # the points' float32 rounding
    assert r.min() >= model.min_range - slack and r.max() <= model.max_range + slack
    assert out["ring"].max() < 64 and len(np.unique(out["ring"])) == 64
    assert out["time"].min() >= 0.0 and out["time"].max() < 1.0 / model.rate_hz
    assert out["intensity"].min() >= 0.0 and out["intensity"].max() <= 1.0
    elev = np.degrees(np.arcsin(out["points"][:, 2] / r))
    lo, hi = min(model.elevation_deg), max(model.elevation_deg)
    assert elev.min() > lo - 0.1 and elev.max() < hi + 0.1
    # Ring 0 is the lowest beam.
    assert np.median(elev[out["ring"] == 0]) < np.median(elev[out["ring"] == 63])


@pytest.mark.numerics
def test_presets():
    m = hdl64()
    assert m.num_beams == 64 and 1800 <= m.azimuth_steps <= 2100
    assert max(m.elevation_deg) == 2.0 and min(m.elevation_deg) < -24.0  # linspace's start: exact
    spacing = -np.diff(np.sort(m.elevation_deg)[::-1])
    assert spacing.max() > 1.3 * spacing.min()  # non-uniform like an HDL-64E
    o = os1_64()
    assert o.num_beams == 64 and o.azimuth_steps == 1024
    # linspace: start + i step, two roundings of terms <= 16.6 + 33.2, and i times step's rounding
    # (u 33.2); each difference and 33.2 / 63 one more
    u = unit_roundoff(F64)
    atol = 2 * (gamma(2, F64) * 49.8 + u * 33.2) + 2 * u * 33.2 / 63
    assert np.allclose(np.diff(np.sort(o.elevation_deg)), 33.2 / 63, rtol=0, atol=atol)
    assert hdl64(100).azimuth_steps == 100


def test_scan_is_deterministic(street):
    pose = sensor_pose(street, 80.0, 0.0, 0.0)
    a = scan(street, pose, hdl64(STEPS), np.random.default_rng(5))
    b = scan(street, pose, hdl64(STEPS), np.random.default_rng(5))
    c = scan(street, pose, hdl64(STEPS), np.random.default_rng(6))
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert len(a["points"]) != len(c["points"]) or not np.array_equal(a["points"], c["points"])


def test_occlusion_behind_wall():
    ground = Ground.flat(0.0)
    wall = (10.0, 0.0, 2.0, 0.1, 6.0, 4.0, 0.0, 0.5)  # box: centre, half-extents, yaw, reflectivity
    ball = (20.0, 0.0, 1.5, 1.0, 1.0, 1.0, 0.5)  # ellipsoid behind the wall
    pole = (20.0, 15.0, 0.0, 4.0, 0.3, 0.5)  # cylinder off to the side, not occluded
    pose = np.eye(4)
    pose[2, 3] = 1.7
    model = hdl64(720)
    with_wall = Scene.from_primitives(ground, boxes=[wall], ellipsoids=[ball], cylinders=[pole])
    no_wall = Scene.from_primitives(ground, ellipsoids=[ball], cylinders=[pole])
    occluded = scan(with_wall, pose, model, np.random.default_rng(0))["points"]
    visible = scan(no_wall, pose, model, np.random.default_rng(0))["points"]

    def near_ball(p):
        return np.linalg.norm(p - np.array([20.0, 0.0, -0.2]), axis=1) < 1.1

    assert near_ball(visible).sum() > 20
    assert near_ball(occluded).sum() == 0
    in_shadow = (np.abs(occluded[:, 1]) < 5.0 * occluded[:, 0] / 10.0) & (occluded[:, 0] > 0)
    assert occluded[in_shadow, 0].max() < 9.9 + 0.1  # nothing returned behind the wall face
    pole_pts = np.linalg.norm(occluded[:, :2] - np.array([20.0, 15.0]), axis=1) < 0.4
    assert pole_pts.sum() > 5


# ------------------------------------------------------------ LiDAR pairs --


@pytest.mark.numerics
def test_lidar_pair_ground_truth_small_baseline():
    pair = lidar_pair(1, baseline=2.0, max_yaw_deg=45.0, azimuth_steps=1024)
    T = pair["T_target_source"]
    _assert_rigid(T, INVERSE_DEFECT + 2 * SENSOR_POSE_DEFECT + PRODUCT_DEFECT)  # inv(pose) @ pose
    assert pair["source"].dtype == np.float32 and pair["target"].dtype == np.float32
    assert pair["source_intensity"].shape == (len(pair["source"]),)
    assert pair["target_intensity"].shape == (len(pair["target"]),)
    d_gt = _nn(pair["source"], pair["target"], T)
    assert np.median(d_gt) < 0.1
    assert np.linalg.norm(T[:2, 3]) == pytest.approx(2.0, abs=0.05)


@pytest.mark.slow
def test_lidar_pair_ground_truth_large_baseline():
    pair = lidar_pair(2, baseline=10.0, max_yaw_deg=60.0, azimuth_steps=1024)
    T = pair["T_target_source"]
    d_gt = _nn(pair["source"], pair["target"], T)
    d_id = _nn(pair["source"], pair["target"], np.eye(4))
    assert np.median(d_gt) < 0.15
    assert np.median(d_id) > 2.5 * np.median(d_gt)
    above_ground = pair["source"][:, 2] > -1.2  # sensor is ~1.73 m up: skip the ground
    assert np.median(d_gt[above_ground]) < 0.15
    assert np.median(d_id[above_ground]) > 5.0 * np.median(d_gt[above_ground])


def test_lidar_pairs_baseline_yaw_and_determinism():
    kwargs = dict(baseline=(3.0, 6.0), max_yaw_deg=30.0, azimuth_steps=64)
    first = list(lidar_pairs(4, 11, pairs_per_scene=2, **kwargs))
    again = list(lidar_pairs(4, 11, pairs_per_scene=2, **kwargs))
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a["source"], b["source"])
        np.testing.assert_array_equal(a["target"], b["target"])
        np.testing.assert_array_equal(a["T_target_source"], b["T_target_source"])
    for pair in first:
        T, meta = pair["T_target_source"], pair["meta"]
        assert 3.0 <= meta["baseline"] <= 6.0 and abs(meta["yaw_deg"]) <= 30.0
        assert 3.0 - 0.1 <= np.linalg.norm(T[:3, 3]) <= 6.0 + 0.1
        assert abs(relative_yaw_deg(T)) <= 30.5
        assert relative_yaw_deg(T) == pytest.approx(meta["yaw_deg"], abs=1.0)
        # Nearly a pure yaw: the tilt comes from the terrain only.
        assert abs(T[2, 2]) > np.cos(np.deg2rad(5.0))
    seeds = [p["meta"]["scene_seed"] for p in first]
    assert seeds[0] == seeds[1] != seeds[2] == seeds[3]
    # from a later pair on: the same pairs (a chunk of a set is simulated on its own)
    tail = list(lidar_pairs(4, 11, pairs_per_scene=2, start=3, **kwargs))
    assert len(tail) == 1
    np.testing.assert_array_equal(tail[0]["source"], first[3]["source"])
    np.testing.assert_array_equal(tail[0]["T_target_source"], first[3]["T_target_source"])
    assert not np.array_equal(first[0]["T_target_source"], first[1]["T_target_source"])


def test_lidar_pair_seed_changes_output():
    a = lidar_pair(5, azimuth_steps=64)
    b = lidar_pair(5, azimuth_steps=64)
    c = lidar_pair(6, azimuth_steps=64)
    np.testing.assert_array_equal(a["source"], b["source"])
    np.testing.assert_array_equal(a["T_target_source"], b["T_target_source"])
    assert not np.array_equal(a["T_target_source"], c["T_target_source"])


@pytest.mark.numerics
def test_lidar_drive():
    drive = lidar_drive(3, num_scans=5, speed_mps=10.0, rate_hz=10.0, azimuth_steps=128)
    assert len(drive["scans"]) == len(drive["poses"]) == len(drive["stamps"]) == 5
    # k / rate_hz correctly rounded (u |stamp|); the difference and the literal 0.1 one rounding each
    atol = unit_roundoff(F64) * 2 * (max(drive["stamps"]) + 0.1)
    np.testing.assert_allclose(np.diff(drive["stamps"]), 0.1, rtol=0, atol=atol)
    poses = np.stack(drive["poses"])
    steps = np.linalg.norm(np.diff(poses[:, :2, 3], axis=0), axis=1)
    np.testing.assert_allclose(steps, 1.0, atol=0.02)
    yaw = np.degrees(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))
    assert np.all(np.abs(np.diff(yaw)) < 2.0)
    for pts in drive["scans"]:
        assert pts.dtype == np.float32 and pts.shape[1] == 3 and len(pts) > 1000
    T01 = np.linalg.inv(poses[1]) @ poses[0]
    assert np.median(_nn(drive["scans"][0], drive["scans"][1], T01)) < 0.3
    again = lidar_drive(3, num_scans=2, speed_mps=10.0, rate_hz=10.0, azimuth_steps=128)
    np.testing.assert_array_equal(again["scans"][1], drive["scans"][1])


# ------------------------------------------------------------------ RGB-D --


@pytest.mark.numerics
def test_voxel_downsample():
    p = np.array([[0.001, 0.001, 0.001], [0.003, 0.003, 0.003], [0.5, 0.5, 0.5]])
    out = voxel_downsample(p, 0.01)
    rtol = elementwise_rtol(F64, 3)  # the sum of two, the division and the literal 0.002 (0.5 / 1: exact)
    np.testing.assert_allclose(out, [[0.002, 0.002, 0.002], [0.5, 0.5, 0.5]], rtol=rtol, atol=0)


def test_depth_image_and_fragment():
    room = make_room(2)
    rng = np.random.default_rng(0)
    eye, target = sample_view(room, rng)
    poses = view_trajectory(eye, target, rng, n_frames=4)
    cam = DepthCamera()
    depth = render_depth(room, poses[0], cam, np.random.default_rng(1))
    assert depth.shape == (cam.height, cam.width) and depth.dtype == np.float32
    valid = depth[depth > 0]
    assert valid.size > 0.5 * depth.size
    assert valid.min() >= cam.depth_min and valid.max() <= cam.depth_max
    frag = fragment(room, poses, np.random.default_rng(2))
    pts = frag["points"]
    assert pts.dtype == np.float32 and pts.shape[1] == 3
    assert 20_000 < len(pts) < 250_000
    np.testing.assert_array_equal(frag["world_T_fragment"], poses[0])
    extent = np.ptp(pts, axis=0)
    assert extent.max() < 8.0 and extent.min() > 0.5
    again = fragment(room, poses, np.random.default_rng(2))["points"]
    np.testing.assert_array_equal(pts, again)


@pytest.mark.slow
def test_rgbd_pair_overlap_and_ground_truth():
    pair = rgbd_pair(4, overlap=(0.3, 0.7))
    T, meta = pair["T_target_source"], pair["meta"]
    _assert_rigid(T, RGBD_DEFECT)
    assert meta["overlap_in_range"] and 0.3 <= meta["overlap"] <= 0.7
    # the same call on the same arrays as rgbd_pair's (same code path): bit-identical
    assert overlap_ratio(pair["source"], pair["target"], T) == meta["overlap"]
    assert overlap_ratio(pair["source"], pair["target"], np.eye(4)) < 0.5 * meta["overlap"]
    np.testing.assert_array_equal(T, np.linalg.inv(meta["world_T_target"]) @ meta["world_T_source"])
    again = rgbd_pair(4, overlap=(0.3, 0.7))
    np.testing.assert_array_equal(pair["source"], again["source"])
    np.testing.assert_array_equal(pair["target"], again["target"])


def test_rgbd_pairs_share_rooms():
    small = DepthCamera(80, 60)
    pairs = list(rgbd_pairs(2, 9, pairs_per_room=2, overlap=(0.4, 0.6), camera=small))
    assert pairs[0]["meta"]["room_seed"] == pairs[1]["meta"]["room_seed"]
    for p in pairs:
        assert p["meta"]["overlap_in_range"] and 0.4 <= p["meta"]["overlap"] <= 0.6
    assert not np.array_equal(pairs[0]["T_target_source"], pairs[1]["T_target_source"])
    # a later pair alone (simulated_pairs(start=...)): the same pair, id and all
    from dipr_ros.sim.samples import simulated_pairs

    (second,) = simulated_pairs("rgbd", 2, 9, start=1, pairs_per_room=2, overlap=(0.4, 0.6), camera=small)
    assert second.id == "rgbd_9_001"
    np.testing.assert_array_equal(second.source, pairs[1]["source"])
    np.testing.assert_array_equal(second.T_target_source, pairs[1]["T_target_source"])
