"""Variants of a real recording (dipr_ros.sim.real_variants): on synthetic arrays, and on the
real KITTI-raw bag when the shared data is there."""

import numpy as np
import pytest

from dipr_ros.sim import VARIANTS, Variant, apply_variant, hdl64, real_sequence, vlp16
from dipr_ros.sim.lidar import beam_directions
from dipr_ros.sim.real_variants import (
    azimuth_deg,
    frame_indices,
    ring_elevations,
    ring_mask,
    rings_at_spacing,
    rings_from_elevation,
    rings_from_scan_order,
    select,
    wedge_mask,
)

from data_paths import shared_data_root


def _sweep(model, r=10.0):
    """A sweep of ``model`` at range ``r``, stored laser by laser from the front, each by
    increasing azimuth (KITTI's order), with its true rings."""
    dirs, ring, _ = beam_directions(model)
    az = np.mod(np.arctan2(dirs[:, 1], dirs[:, 0]) - np.radians(8.0), 2 * np.pi)  # start 8 deg left
    top_first = np.lexsort((az, -ring.astype(np.int64)))
    return (r * dirs[top_first]).astype(np.float32), ring[top_first]


def test_wedge_keeps_only_the_front_70_deg():
    pts, _ = _sweep(vlp16(720))
    keep = wedge_mask(pts)
    az = azimuth_deg(pts)
    assert np.all(np.abs(az[keep]) <= 35.0) and np.all(np.abs(az[~keep]) > 35.0)
    assert keep.mean() == pytest.approx(70.0 / 360.0, abs=0.01)
    with pytest.raises(ValueError, match="half_angle_deg"):
        wedge_mask(pts, 0.0)


def test_ring_masks_and_select():
    pts, ring = _sweep(hdl64(90))
    fields = dict(points=pts, ring=ring, time=np.arange(len(pts), dtype=np.float32), voxel=None)
    half = select(fields, ring_mask(ring, 2))
    assert len(np.unique(half["ring"])) == 32 and len(half["points"]) == len(half["time"]) == 90 * 32
    listed = select(fields, ring_mask(ring, [0, 5, 63]))
    np.testing.assert_array_equal(np.unique(listed["ring"]), [0, 5, 63])
    assert listed["voxel"] is None
    with pytest.raises(ValueError, match="ring step"):
        ring_mask(ring, 0)
    assert frame_indices(22, 2) == list(range(0, 22, 2)) and frame_indices(5, 3, 1) == [1, 4]
    with pytest.raises(ValueError, match="frame step"):
        frame_indices(5, 0)


def test_rings_from_scan_order_and_elevation():
    model = hdl64(180)
    pts, ring = _sweep(model)
    np.testing.assert_array_equal(rings_from_scan_order(pts, 64), ring)
    with pytest.raises(ValueError, match="gives 64 lasers, expected 32"):
        rings_from_scan_order(pts, 32)
    np.testing.assert_array_equal(rings_from_elevation(pts, model.elevation_deg), ring)


def test_vlp16_like_subset_of_an_hdl64():
    model = hdl64(90)
    pts, ring = _sweep(model)
    keep = rings_at_spacing(ring_elevations(pts, ring))
    assert len(keep) == 14  # +2 .. -24 deg every 2 deg
    el = np.sort(np.asarray(model.elevation_deg))[keep]
    assert np.all(np.abs(np.diff(el) - 2.0) < 0.45)  # the HDL-64's beams are ~0.4-0.5 deg apart
    out = apply_variant(dict(points=pts, ring=ring), "vlp16_like")
    assert len(np.unique(out["ring"])) == 14


def test_voxel_variants():
    pts, ring = _sweep(hdl64(400), r=np.float32(1.0))
    rng = np.random.default_rng(0)
    pts = pts * rng.uniform(3.0, 40.0, (len(pts), 1)).astype(np.float32)
    kf = apply_variant(dict(points=pts, ring=ring), "keyframe")
    assert 3000 <= len(kf["points"]) <= 5000 and kf["ring"] is None and kf["voxel"] > 0
    vox = apply_variant(dict(points=pts, ring=ring), "voxel_0.5")
    assert len(vox["points"]) < len(pts) and vox["voxel"] == 0.5
    with pytest.raises(ValueError, match="no ring field"):
        apply_variant(dict(points=pts, ring=None), "rings_32")
    with pytest.raises(ValueError, match="unknown variant"):
        apply_variant(dict(points=pts), "rings_7")
    with pytest.raises(ValueError, match="voxel or target_points"):
        Variant("both", voxel=0.3, target_points=(3000, 5000))


# -- the real bag ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def raw22():
    path = shared_data_root() / "rosbag_kitti_raw22"
    if not (path / "metadata.yaml").is_file():
        pytest.skip(f"real data not available: {path} (set DIPR_SHARED_DATA)")
    return path


@pytest.fixture(scope="module")
def full22(raw22):
    return real_sequence(raw22, "full")


def test_real_bag_rings(full22):
    seq = full22
    assert len(seq) == 22 and seq.poses.shape == (22, 4, 4)
    assert seq.rate_hz == pytest.approx(10.0, abs=0.1)
    for frame in seq.scans[:5]:
        assert len(np.unique(frame["ring"])) == 64
        el = ring_elevations(frame["points"], frame["ring"])
        assert np.all(np.diff(el) > 0)  # ring 0 lowest, as the Velodyne driver numbers them
        assert el[0] < -20.0 and el[-1] > 1.0  # KITTI's HDL-64E: about +2 to -24 deg


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_real_bag_variants(raw22, full22, name):
    seq = real_sequence(raw22, name, max_scans=2)
    v = VARIANTS[name]
    np.testing.assert_array_equal(seq.poses, full22.poses[:: v.frame_step][:2])
    assert seq.meta["source_indices"] == list(range(0, 22, v.frame_step))[:2]
    for frame, ref in zip(seq.scans, full22.scans[:: v.frame_step][:2]):
        n = len(frame["points"])
        if name in ("full", "rate_half"):
            np.testing.assert_array_equal(frame["points"], ref["points"])
        elif name.startswith("rings") or name == "vlp16_like":
            kept = {"rings_32": 32, "rings_16": 16, "vlp16_like": 14}[name]
            assert len(np.unique(frame["ring"])) == kept and n < len(ref["points"]) * (kept + 4) / 64
        elif name == "front_wedge_70":
            assert np.all(np.abs(azimuth_deg(frame["points"])) <= 35.0) and 0 < n < len(ref["points"])
        elif name == "keyframe":
            assert 3000 <= n <= 5000
        else:
            assert 0 < n < len(ref["points"])
    if name == "rate_half":
        assert len(real_sequence(raw22, name)) == 11 and seq.rate_hz == pytest.approx(5.0, abs=0.05)


def test_livox_keyframe_bag_without_rings():
    path = shared_data_root() / "rosbag_livox_hku2"
    if not (path / "metadata.yaml").is_file():
        pytest.skip(f"real data not available: {path} (set DIPR_SHARED_DATA)")
    with pytest.raises(ValueError, match="num_rings=None"):
        real_sequence(path, "full", max_scans=1)
    seq = real_sequence(path, "front_wedge_70", num_rings=None, max_scans=3)
    assert len(seq) == 3 and all(f["ring"] is None for f in seq.scans)
    assert all(np.all(np.abs(azimuth_deg(f["points"])) <= 35.0) for f in seq.scans)
    with pytest.raises(ValueError, match="no ring field"):
        real_sequence(path, "rings_32", num_rings=None, max_scans=1)
