"""sensor_msgs/PointCloud2 <-> numpy without ROS: works on any object with the message's fields
(rclpy messages, rosbags dataclasses, or the plain `CloudFields` below)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.errors import InputError

# sensor_msgs/PointField datatypes
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
_NUMPY = {
    INT8: "i1",
    UINT8: "u1",
    INT16: "i2",
    UINT16: "u2",
    INT32: "i4",
    UINT32: "u4",
    FLOAT32: "f4",
    FLOAT64: "f8",
}
_SIZE = {k: int(v[1]) for k, v in _NUMPY.items()}
TIME_FIELDS = ("time", "t", "timestamp", "offset_time")


class CloudDecodeError(InputError):
    """A PointCloud2 message whose layout or data cannot be decoded."""


@dataclass
class Field:
    """One sensor_msgs/PointField."""

    name: str
    offset: int
    datatype: int
    count: int = 1


@dataclass
class CloudFields:
    """The layout and data of a PointCloud2 (header excluded)."""

    height: int
    width: int
    fields: list
    is_bigendian: bool
    point_step: int
    row_step: int
    data: bytes
    is_dense: bool = True


@dataclass
class DecodedCloud:
    """Finite xyz points of a message plus optional per-point channels."""

    points: np.ndarray  # (N, 3) float32, finite rows only
    intensity: np.ndarray | None = None  # (N,) float32
    time: np.ndarray | None = None  # (N,) float64 seconds relative to the header stamp, when present
    num_total: int = 0  # height * width
    num_invalid: int = 0  # rows dropped for NaN / Inf coordinates
    extra: dict = field(default_factory=dict)


def _field_dtype(fields, is_bigendian: bool, point_step: int) -> np.dtype:
    names, formats, offsets = [], [], []
    order = ">" if is_bigendian else "<"
    for f in fields:
        name, off, dt, cnt = str(f.name), int(f.offset), int(f.datatype), int(f.count)
        if dt not in _NUMPY:
            raise CloudDecodeError(
                f"field '{name}': unsupported datatype {dt} (expected 1..8 as in sensor_msgs/PointField)"
            )
        if cnt < 1:
            continue
        if off < 0 or off + _SIZE[dt] * cnt > point_step:
            raise CloudDecodeError(
                f"field '{name}' (offset {off}, {_SIZE[dt] * cnt} bytes) does "
                f"not fit in point_step {point_step}"
            )
        if name in names:
            raise CloudDecodeError(f"field '{name}' appears twice")
        names.append(name)
        formats.append(order + _NUMPY[dt] if cnt == 1 else (order + _NUMPY[dt], (cnt,)))
        offsets.append(off)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def _as_bytes(data) -> np.ndarray:
    """The message's data as a flat uint8 array (bytes, array.array, numpy array or list)."""
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).reshape(-1)
    try:
        return np.frombuffer(memoryview(data).cast("B"), dtype=np.uint8)
    except TypeError:
        try:
            return np.asarray(data, dtype=np.uint8).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise CloudDecodeError(f"data is not a byte buffer ({type(data).__name__})") from exc


def _stamp_seconds(msg) -> float | None:
    stamp = getattr(getattr(msg, "header", None), "stamp", None)
    if stamp is None:
        return None
    sec = getattr(stamp, "sec", None)
    return None if sec is None else float(sec) + 1e-9 * float(getattr(stamp, "nanosec", 0))


def point_times(raw: np.ndarray, stamp: float | None) -> np.ndarray:
    """Per-point times (N,) float64 in seconds relative to the header stamp.

    Integer fields are nanosecond offsets (Ouster `t`, Livox / Hesai `offset_time`); float fields
    are seconds, relative (Velodyne `time`) or absolute (`timestamp`, > 1e6 s: made relative to
    the stamp).
    """
    t = raw.astype(np.float64)
    if np.issubdtype(raw.dtype, np.integer):
        return t * 1e-9
    if stamp is not None and len(t) and np.abs(t).max() > 1e6:
        return t - stamp
    return t


def decode(msg, intensity_fields=("intensity", "reflectivity", "i")) -> DecodedCloud:
    """Finite xyz (float32) and optional intensity / time of a PointCloud2-like message.

    Any field layout: float32 or float64 x/y/z at any offsets, padding, big-endian, organised
    clouds (height > 1, row padding) with NaN points. Raises CloudDecodeError naming the problem.
    """
    try:
        height, width = int(msg.height), int(msg.width)
        point_step, row_step = int(msg.point_step), int(msg.row_step)
        fields, big = list(msg.fields), bool(msg.is_bigendian)
        data = msg.data
    except (AttributeError, TypeError, ValueError) as exc:
        raise CloudDecodeError(f"not a PointCloud2 message: {exc}") from exc
    n = height * width
    if height < 0 or width < 0 or n == 0:
        raise CloudDecodeError(f"zero points (height {height} x width {width})")
    names = {str(f.name) for f in fields}
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise CloudDecodeError(
            f"missing field(s) {missing}: fields are {sorted(names)}; x, y and z are required"
        )
    if point_step <= 0:
        raise CloudDecodeError(f"point_step {point_step} must be positive")
    dtype = _field_dtype(fields, big, point_step)
    for c in "xyz":
        if c not in dtype.names:
            raise CloudDecodeError(f"field '{c}' has count 0; x, y and z need count 1")
        kind = dtype.fields[c][0]
        if kind.kind != "f" or kind.shape != ():
            raise CloudDecodeError(f"field '{c}' must be a single FLOAT32 or FLOAT64, got {kind}")
    if row_step < width * point_step:
        raise CloudDecodeError(f"row_step {row_step} < width {width} x point_step {point_step}")
    buf = _as_bytes(data)
    need = (height - 1) * row_step + width * point_step
    if buf.size < need:
        raise CloudDecodeError(
            f"truncated data: {buf.size} bytes, {need} needed for {height} x "
            f"{width} points (point_step {point_step}, row_step {row_step})"
        )
    if height == 1 or row_step == width * point_step:
        packed = buf[: n * point_step]
    else:  # organised cloud with row padding
        rows = np.lib.stride_tricks.as_strided(buf, shape=(height, width * point_step), strides=(row_step, 1))
        packed = np.ascontiguousarray(rows).reshape(-1)
    arr = np.frombuffer(packed, dtype=dtype, count=n)
    xyz = np.stack([arr["x"], arr["y"], arr["z"]], axis=1).astype(np.float32)  # (n, 3)
    valid = np.isfinite(xyz).all(axis=1)
    out = DecodedCloud(points=np.ascontiguousarray(xyz[valid]), num_total=n, num_invalid=int(n - valid.sum()))
    for name in intensity_fields:
        if name in dtype.names and dtype.fields[name][0].shape == ():
            out.intensity = arr[name][valid].astype(np.float32)
            break
    for name in TIME_FIELDS:
        if name in dtype.names and dtype.fields[name][0].shape == ():
            out.time = point_times(arr[name][valid], _stamp_seconds(msg))
            break
    return out


def encode(
    points: np.ndarray, intensity: np.ndarray | None = None, big_endian: bool = False, float64: bool = False
) -> CloudFields:
    """A dense PointCloud2 layout (x, y, z[, intensity]) of (N, 3) points, height 1."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points: expected shape (N, 3), got {pts.shape}")
    kind, size = (FLOAT64, 8) if float64 else (FLOAT32, 4)
    order = ">" if big_endian else "<"
    fields = [Field("x", 0, kind), Field("y", size, kind), Field("z", 2 * size, kind)]
    names, formats = ["x", "y", "z"], [order + _NUMPY[kind]] * 3
    if intensity is not None:
        fields.append(Field("intensity", 3 * size, FLOAT32))
        names.append("intensity")
        formats.append(order + "f4")
    dtype = np.dtype({"names": names, "formats": formats, "offsets": [f.offset for f in fields]})
    arr = np.zeros(len(pts), dtype=dtype)
    arr["x"], arr["y"], arr["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if intensity is not None:
        arr["intensity"] = np.asarray(intensity, dtype=np.float32).reshape(len(pts))
    return CloudFields(
        height=1,
        width=len(pts),
        fields=fields,
        is_bigendian=big_endian,
        point_step=dtype.itemsize,
        row_step=dtype.itemsize * len(pts),
        data=arr.tobytes(),
        is_dense=bool(np.isfinite(pts).all()),
    )
