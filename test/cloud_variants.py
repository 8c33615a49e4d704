"""PointCloud2 layouts for the decode and node tests: valid ones built field by field with numpy
structured arrays (the reference), and malformed variants with the words their error must name."""

from __future__ import annotations

import numpy as np

from dipr_ros.io.pointcloud2 import FLOAT32, FLOAT64, INT32, UINT8, UINT16, CloudFields, Field, encode

_NP = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def layout(
    columns: dict, fields: list, point_step: int, big_endian: bool = False, height: int = 1, row_pad: int = 0
) -> CloudFields:
    """Pack `columns` (name -> (N,) or (N, count) array) at the given Field offsets.

    Organised clouds: `height` rows of N / height points, each row followed by `row_pad` bytes.
    """
    order = ">" if big_endian else "<"
    dtype = np.dtype(
        {
            "names": [f.name for f in fields],
            "formats": [
                order + _NP[f.datatype] if f.count == 1 else (order + _NP[f.datatype], (f.count,))
                for f in fields
            ],
            "offsets": [f.offset for f in fields],
            "itemsize": point_step,
        }
    )
    n = len(next(iter(columns.values())))
    arr = np.zeros(n, dtype=dtype)
    for f in fields:
        arr[f.name] = columns[f.name]
    width = n // height
    rows = arr.tobytes()
    rs = width * point_step
    data = b"".join(rows[r * rs : (r + 1) * rs] + b"\xab" * row_pad for r in range(height))
    return CloudFields(
        height=height,
        width=width,
        fields=list(fields),
        is_bigendian=big_endian,
        point_step=point_step,
        row_step=rs + row_pad,
        data=data,
        is_dense=False,
    )


def base_points(n: int = 2000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-20, 20, size=(n, 3)).astype(np.float32)


def xyzi(n: int = 2000) -> CloudFields:
    pts = base_points(n)
    return encode(pts, intensity=np.linspace(0, 1, n, dtype=np.float32))


def _with(cf: CloudFields, **kw) -> CloudFields:
    d = dict(cf.__dict__)
    d.update(kw)
    d["fields"] = list(d["fields"])
    return CloudFields(**d)


def _fields(cf: CloudFields, name: str, **kw) -> list:
    return [
        Field(f.name, kw.get("offset", f.offset), kw.get("datatype", f.datatype), kw.get("count", f.count))
        if f.name == name
        else f
        for f in cf.fields
    ]


def _non_finite(value: float, n: int = 500) -> CloudFields:
    return encode(np.full((n, 3), value, dtype=np.float32))


def _z_int32_count3() -> CloudFields:
    n = 500
    fields = [
        Field("x", 0, FLOAT32),
        Field("y", 4, FLOAT32),
        Field("z", 8, INT32, 3),
        Field("intensity", 20, FLOAT32),
    ]
    pts = base_points(n)
    return layout(
        {
            "x": pts[:, 0],
            "y": pts[:, 1],
            "z": np.repeat(pts[:, 2:3].astype(np.int32), 3, 1),
            "intensity": np.zeros(n),
        },
        fields,
        24,
    )


def _organised_truncated() -> CloudFields:
    pts = base_points(400)
    fields = [Field("x", 0, FLOAT32), Field("y", 4, FLOAT32), Field("z", 8, FLOAT32)]
    cf = layout({"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}, fields, 12, height=4, row_pad=8)
    return _with(cf, data=cf.data[: -(cf.row_step + 20)])


def malformed_variants() -> list:
    """[(name, CloudFields, words the error message must contain)] - 20 kinds of bad message."""
    v = xyzi()  # x, y, z, intensity float32 at 0, 4, 8, 12; point_step 16
    dup = list(v.fields) + [Field("y", 12, FLOAT32)]
    return [
        ("truncated_data", _with(v, data=v.data[: len(v.data) // 2]), "truncated data"),
        ("data_empty", _with(v, data=b""), "truncated data: 0 bytes"),
        (
            "point_step_too_small",
            _with(v, point_step=8, row_step=8 * v.width),
            "does not fit in point_step 8",
        ),
        ("point_step_zero", _with(v, point_step=0, row_step=0), "point_step 0 must be positive"),
        ("missing_x", _with(v, fields=[f for f in v.fields if f.name != "x"]), "missing field(s) ['x']"),
        ("missing_z", _with(v, fields=[f for f in v.fields if f.name != "z"]), "missing field(s) ['z']"),
        ("zero_width", _with(v, width=0, row_step=0, data=b""), "zero points"),
        ("zero_height", _with(v, height=0, data=b""), "zero points"),
        ("unsupported_datatype", _with(v, fields=_fields(v, "x", datatype=9)), "unsupported datatype 9"),
        (
            "datatype_zero",
            _with(v, fields=_fields(v, "intensity", datatype=0)),
            "field 'intensity': unsupported datatype 0",
        ),
        (
            "x_int32",
            _with(v, fields=_fields(v, "x", datatype=INT32)),
            "field 'x' must be a single FLOAT32 or FLOAT64",
        ),
        (
            "y_uint8",
            _with(v, fields=_fields(v, "y", datatype=UINT8)),
            "field 'y' must be a single FLOAT32 or FLOAT64",
        ),
        ("z_int32_count_3", _z_int32_count3(), "field 'z' must be a single FLOAT32 or FLOAT64"),
        ("row_step_too_small", _with(v, row_step=v.row_step - 1), "row_step"),
        (
            "field_offset_beyond_point_step",
            _with(v, fields=_fields(v, "intensity", offset=100)),
            "field 'intensity' (offset 100, 4 bytes) does not fit in point_step 16",
        ),
        ("duplicate_field", _with(v, fields=dup), "field 'y' appears twice"),
        ("all_nan", _non_finite(np.nan), "no finite points"),
        ("all_inf", _non_finite(np.inf), "no finite points"),
        ("too_few_points_for_preset", encode(base_points(10)), "for preset 'kitti'"),
        ("organised_truncated", _organised_truncated(), "truncated data"),
    ]


__all__ = [
    "FLOAT32",
    "FLOAT64",
    "INT32",
    "UINT8",
    "UINT16",
    "Field",
    "base_points",
    "layout",
    "malformed_variants",
    "xyzi",
]
