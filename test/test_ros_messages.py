"""register_node's message side without a running node (no DDS, no spin): PointCloud2 decoding of
rclpy messages (valid layouts compared with the original arrays, malformed ones named) and the
message conversions. The ROS-free parts are tested in test_app_*.py."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from dipr_ros.app.frontend import decode_points, twist_between
from dipr_ros.core.diagnostics import ERROR, OK, Diagnosis
from dipr_ros.core.geometry import make_transform, rotation_about_z
from dipr_ros.io.pointcloud2 import UINT32, CloudDecodeError, decode, encode
from dipr_ros.ros import messages as m

from cloud_variants import FLOAT32, FLOAT64, UINT8, UINT16, Field, base_points, layout, malformed_variants
from numerics import (
    eigenvector_atol,
    elementwise_rtol,
    gamma,
    quaternion_round_trip_atol,
    unit_roundoff,
)

pytestmark = pytest.mark.ros

F64 = np.float64
TRIG = elementwise_rtol(F64, 4)  # np.cos / np.sin: within 4 ulp (relative)
# rotation_about_z(np.radians(deg)): cos / sin of an angle rounded twice (2 u |angle| <= 4 pi u)
YAW_ATOL = TRIG + 4 * np.pi * unit_roundoff(F64)


def _msg(cf, frame="velodyne", stamp=12.25):
    msg = m.cloud_fields_to_msg(cf, frame, stamp)
    assert type(msg).__name__ == "PointCloud2"
    return msg


def _xyz_columns(pts):
    return {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}


# -- decoding valid layouts ----------------------------------------------------------------------
def test_decode_float32_with_intensity_round_trip():
    pts = base_points(1000)
    inten = np.linspace(0, 255, 1000, dtype=np.float32)
    msg = m.point_cloud2(pts, "velodyne", 3.5, intensity=inten)
    assert msg.header.frame_id == "velodyne" and m.stamp_key(msg.header.stamp) == "3.500000000"
    out = decode(msg)
    np.testing.assert_array_equal(out.points, pts)
    np.testing.assert_array_equal(out.intensity, inten)
    assert out.num_total == 1000 and out.num_invalid == 0


@pytest.mark.parametrize("big_endian", [False, True])
def test_decode_float64(big_endian):
    pts = base_points(800).astype(np.float64) * 1.000001
    out = decode(m.point_cloud2(pts, "lidar", 1.0, big_endian=big_endian, float64=True))
    np.testing.assert_array_equal(out.points, pts.astype(np.float32))


def test_decode_big_endian_float32():
    pts = base_points(500)
    cf = encode(pts, intensity=np.arange(500, dtype=np.float32), big_endian=True)
    assert cf.data != encode(pts, intensity=np.arange(500, dtype=np.float32)).data
    out = decode(_msg(cf))
    np.testing.assert_array_equal(out.points, pts)
    np.testing.assert_array_equal(out.intensity, np.arange(500, dtype=np.float32))


def test_decode_padding_and_odd_offsets():
    """Unaligned float32 x/y/z after a uint8 flag, a float64 field in between, trailing padding."""
    n = 700
    pts = base_points(n)
    fields = [
        Field("flag", 0, UINT8),
        Field("x", 1, FLOAT32),
        Field("range", 5, FLOAT64),
        Field("y", 13, FLOAT32),
        Field("z", 21, FLOAT32),
        Field("ring", 25, UINT16),
    ]
    cols = dict(_xyz_columns(pts), flag=np.ones(n), range=np.linalg.norm(pts, axis=1), ring=np.arange(n) % 64)
    cf = layout(cols, fields, point_step=31)  # 4 bytes of padding at the end of each point
    out = decode(_msg(cf))
    np.testing.assert_array_equal(out.points, pts)
    assert out.intensity is None and out.time is None


def test_decode_organised_cloud_with_nans_and_row_padding():
    h, w = 16, 90
    pts = base_points(h * w)
    bad = np.zeros(h * w, bool)
    bad[::7] = True
    pts[bad, 1] = np.nan
    pts[3, 2] = np.inf
    bad[3] = True
    fields = [
        Field("x", 0, FLOAT32),
        Field("y", 4, FLOAT32),
        Field("z", 8, FLOAT32),
        Field("intensity", 16, FLOAT32),
    ]
    cols = dict(_xyz_columns(pts), intensity=np.arange(h * w, dtype=np.float32))
    cf = layout(cols, fields, point_step=32, height=h, row_pad=24)
    assert cf.row_step == w * 32 + 24 and cf.height == h and cf.width == w
    out = decode(_msg(cf))
    np.testing.assert_array_equal(out.points, pts[~bad])
    np.testing.assert_array_equal(out.intensity, np.arange(h * w, dtype=np.float32)[~bad])
    assert out.num_total == h * w and out.num_invalid == int(bad.sum())


@pytest.mark.parametrize("big_endian", [False, True])
def test_decode_intensity_and_time_fields(big_endian):
    """An Ouster-like layout: x y z (float32), padding, intensity, t (uint32 ns), reflectivity."""
    n = 640
    pts = base_points(n)
    fields = [
        Field("x", 0, FLOAT32),
        Field("y", 4, FLOAT32),
        Field("z", 8, FLOAT32),
        Field("intensity", 16, FLOAT32),
        Field("time", 20, FLOAT32),
        Field("reflectivity", 24, UINT16),
        Field("ring", 26, UINT8),
    ]
    inten = np.linspace(0, 1000, n, dtype=np.float32)
    t = np.linspace(0, 0.1, n, dtype=np.float32)
    cols = dict(
        _xyz_columns(pts), intensity=inten, time=t, reflectivity=np.arange(n), ring=np.arange(n) % 128
    )
    out = decode(_msg(layout(cols, fields, point_step=48, big_endian=big_endian)))
    np.testing.assert_array_equal(out.points, pts)
    np.testing.assert_array_equal(out.intensity, inten)
    np.testing.assert_array_equal(out.time, t)


def test_decode_float64_xyz_mixed_with_float32_intensity():
    n = 300
    pts = base_points(n).astype(np.float64)
    fields = [
        Field("x", 0, FLOAT64),
        Field("y", 8, FLOAT64),
        Field("z", 16, FLOAT64),
        Field("intensity", 24, FLOAT32),
    ]
    cols = dict(_xyz_columns(pts), intensity=np.full(n, 7.0))
    out = decode(_msg(layout(cols, fields, point_step=32)))
    np.testing.assert_array_equal(out.points, pts.astype(np.float32))
    assert np.all(out.intensity == 7.0)


# -- decoding malformed messages -----------------------------------------------------------------
VARIANTS = malformed_variants()
DECODE_ERRORS = [v for v in VARIANTS if v[0] != "too_few_points_for_preset"]  # that one decodes


def test_there_are_at_least_15_malformed_variants():
    assert len(VARIANTS) >= 15
    assert len({name for name, _, _ in VARIANTS}) == len(VARIANTS)


@pytest.mark.parametrize("name,cf,words", DECODE_ERRORS, ids=[v[0] for v in DECODE_ERRORS])
def test_malformed_messages_are_named(name, cf, words):
    with pytest.raises(CloudDecodeError) as err:
        decode_points(_msg(cf))
    assert words in str(err.value), (name, str(err.value))


# -- conversions ---------------------------------------------------------------------------------
@pytest.mark.numerics
def test_pose_round_trip_and_quaternion_convention():
    T = make_transform(rotation_about_z(np.radians(30.0)), [1.0, -2.0, 0.5])
    pose = m.pose_stamped(T, "odom", m.sec_to_stamp(5.25))
    assert pose.header.frame_id == "odom" and pose.header.stamp.sec == 5
    assert pose.header.stamp.nanosec == 250_000_000
    q = pose.pose.orientation
    # eigh's eigenvector of the Bar-Itzhack matrix (numerics.eigenvector_atol), against sin / cos of
    # 15 deg (YAW_ATOL, as T's own entries)
    q_atol = eigenvector_atol(F64, 4, 1.0, 4 / 3, gamma(3, F64) + YAW_ATOL) + YAW_ATOL
    np.testing.assert_allclose(
        [q.x, q.y, q.z, q.w], [0, 0, np.sin(np.radians(15)), np.cos(np.radians(15))], rtol=0, atol=q_atol
    )
    atol = quaternion_round_trip_atol(F64, YAW_ATOL)
    np.testing.assert_allclose(m.pose_to_transform(pose.pose), T, rtol=0, atol=atol)


@pytest.mark.numerics
def test_odometry_and_path_messages():
    T0, T1 = np.eye(4), make_transform(rotation_about_z(0.1), [1.0, 0.0, 0.0])
    twist = twist_between(T0, T1, 0.5)
    np.testing.assert_array_equal(twist[0], [2.0, 0, 0])  # inv(I) T1 and 1 / 0.5: exact
    # scipy's rotation vector of Rz(0.1) (entries TRIG off): Markley's quaternion, its norm, atan2
    # and sin (4 ulp each): relative; x and y are differences of exact zeros
    rtol = 4 * TRIG + gamma(20, F64)
    np.testing.assert_allclose(twist[1], [0, 0, 0.2], rtol=rtol, atol=0)
    assert twist_between(T0, T1, 0.0) is None
    odo = m.odometry(T1, "odom", "velodyne", m.sec_to_stamp(1.0), twist)
    assert odo.child_frame_id == "velodyne" and odo.header.frame_id == "odom"
    assert odo.twist.twist.linear.x == 2.0
    assert odo.twist.twist.angular.z == pytest.approx(0.2, rel=rtol, abs=0)
    atol = quaternion_round_trip_atol(F64, TRIG)  # Rz(0.1): cos / sin of an exact angle
    np.testing.assert_allclose(m.pose_to_transform(odo.pose.pose), T1, rtol=0, atol=atol)
    p = m.path([m.pose_stamped(T0, "odom", 0.0), m.pose_stamped(T1, "odom", 1.0)], "odom", 1.0)
    assert len(p.poses) == 2 and p.header.frame_id == "odom"
    tf = m.transform_stamped(T1, "odom", "velodyne", 1.0)
    assert tf.child_frame_id == "velodyne" and tf.transform.translation.x == 1.0  # copied


def test_stamps_are_exact():
    st = m.sec_to_stamp(1797188955.818058012)
    assert m.stamp_key(st).startswith("1797188955.8180")
    from builtin_interfaces.msg import Time

    assert m.stamp_key(Time(sec=3, nanosec=7)) == "3.000000007"
    assert m.stamp_to_sec(Time(sec=3, nanosec=500_000_000)) == 3.5


def test_diagnostic_status_conversion():
    d = Diagnosis(ERROR, "bad input: truncated data", {"exit_stage": "failed", "stages_run": "0"})
    st = m.diagnostic_status(d, "dipr_ros: register_node", "velodyne")
    assert m.status_level(st) == ERROR and st.hardware_id == "velodyne"
    assert m.status_values(st) == {"exit_stage": "failed", "stages_run": "0"}
    arr = m.diagnostic_array([st], m.sec_to_stamp(2.0))
    assert arr.status[0].name == "dipr_ros: register_node"
    assert m.status_level(m.diagnostic_status(Diagnosis(OK, "ok"), "n", "h")) == OK


def test_decode_time_units_are_seconds_from_the_stamp():
    """uint32 nanosecond offsets (Ouster `t`) and absolute float64 times (`timestamp`)."""
    n = 200
    pts = base_points(n)
    fields = [Field("x", 0, FLOAT32), Field("y", 4, FLOAT32), Field("z", 8, FLOAT32), Field("t", 12, UINT32)]
    ns = np.linspace(0, 99_000_000, n).astype(np.uint32)
    msg = _msg(layout(dict(_xyz_columns(pts), t=ns), fields, point_step=16))
    np.testing.assert_array_equal(decode(msg).time, ns * 1e-9)  # the same float64 product
    stamp = 1_700_000_000.25
    fields = fields[:3] + [Field("timestamp", 16, FLOAT64)]
    absolute = stamp + np.linspace(-0.1, 0.0, n)
    msg = _msg(layout(dict(_xyz_columns(pts), timestamp=absolute), fields, point_step=24), stamp=stamp)
    # one rounding of |stamp| each: the float64 field, sec_to_stamp's t * 1e9 and the decoder's
    # sec + 1e-9 nanosec (the subtraction of two such close values is exact: Sterbenz)
    atol = elementwise_rtol(F64, 2) * stamp
    np.testing.assert_allclose(decode(msg).time, np.linspace(-0.1, 0.0, n), rtol=0, atol=atol)
