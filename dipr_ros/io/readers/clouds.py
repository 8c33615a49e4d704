"""One scan file by its extension: KITTI .bin (float32 x, y, z, reflectance), .pcd (pypcd4),
.ply (plyfile), .npy ((N, 3) or (N, 4) x, y, z[, intensity]; or (N, 3) with a
`<name>_intensity.npy` beside it, the dev data's layout)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import ReaderError, check_points

CLOUD_SUFFIXES = (".bin", ".pcd", ".ply", ".npy")
INTENSITY_NAMES = ("intensity", "reflectance", "reflectivity", "i", "scalar_intensity")
_XYZ = "expected x, y, z"


def load_cloud(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(points (N, 3) float32, intensity (N,) float32 or None) of a scan file; ReaderError (one
    line naming the file and the field) when it cannot be used."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise ReaderError(f"{path.name}: not a scan file; expected one of {', '.join(CLOUD_SUFFIXES)}")
    if not path.is_file():
        raise ReaderError(f"{path}: file not found")
    try:
        xyz, intensity = _LOADERS[suffix](path)
    except ReaderError:
        raise
    except Exception as exc:  # the libraries' own errors (ValueError, struct, Ply...)
        what = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ReaderError(f"{path.name}: cannot be read as {suffix} ({type(exc).__name__}: {what})") from None
    return check_points(path, xyz, intensity)


def _bin(path: Path):
    size = path.stat().st_size
    if size % 16:
        raise ReaderError(
            f"{path.name}: {size} bytes is not a whole number of points; "
            f"expected float32 x, y, z, reflectance (16 bytes a point)"
        )
    arr = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    return arr[:, :3], arr[:, 3]


def _fields(path: Path, names, get):
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise ReaderError(f"{path.name}: field '{missing[0]}' missing; {_XYZ} (fields: {', '.join(names)})")
    xyz = np.stack([np.asarray(get(c), dtype=np.float32) for c in "xyz"], axis=1)
    inten = next((n for n in INTENSITY_NAMES if n in names), None)
    return xyz, (None if inten is None else get(inten))


def _pcd(path: Path):
    from pypcd4 import PointCloud

    pc = PointCloud.from_path(path)
    names = list(pc.fields)
    arr = pc.pc_data
    return _fields(path, names, lambda n: arr[n])


def _ply(path: Path):
    from plyfile import PlyData

    ply = PlyData.read(str(path))
    if "vertex" not in ply:
        raise ReaderError(f"{path.name}: element 'vertex' missing; expected vertices with x, y, z")
    v = ply["vertex"].data
    return _fields(path, list(v.dtype.names), lambda n: v[n])


def _npy(path: Path):
    arr = np.load(path, allow_pickle=False)
    if arr.dtype.names:  # a structured array: fields by name
        return _fields(path, list(arr.dtype.names), lambda n: arr[n])
    if arr.ndim != 2 or arr.shape[1] not in (3, 4) or arr.dtype.kind not in "fiu":
        raise ReaderError(
            f"{path.name}: array of shape {arr.shape} and type {arr.dtype}; expected (N, 3) x, y, z "
            f"or (N, 4) x, y, z, intensity numbers"
        )
    if arr.shape[1] == 4:
        return arr[:, :3], arr[:, 3]
    side = path.with_name(path.stem + "_intensity.npy")
    return arr, (np.load(side, allow_pickle=False) if side.is_file() else None)


_LOADERS = {".bin": _bin, ".pcd": _pcd, ".ply": _ply, ".npy": _npy}
