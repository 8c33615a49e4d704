"""Pair datasets in the shared pairs.json format: `PairSample` and its reader."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import DiprError
from ..core.evaluation import LIDAR_BENCHMARKS, RGBD_BENCHMARKS, evaluate


@dataclass
class PairSample:
    """One scan pair with ground truth."""

    dataset: str
    id: str
    benchmark: str
    kind: str  # "lidar" | "rgbd"
    source: np.ndarray  # (N, 3) float32
    target: np.ndarray  # (M, 3) float32
    T_target_source: np.ndarray | None  # (4, 4) float64; None: no transform (a negative pair)
    overlap: float | None = None

    def score(self, result, correspondences: bool = False) -> dict:
        """The benchmark's metrics (core.evaluation.evaluate) of a registration `Result` of this
        pair; `correspondences` adds the inlier ratio of the result's final correspondences."""
        corr = result.correspondences if correspondences else None
        return evaluate(
            result.transform,
            self.T_target_source,
            self.benchmark,
            self.source.astype(np.float64),
            self.target.astype(np.float64),
            None if corr is None else corr["source"].astype(np.float64),
            None if corr is None else corr["target"].astype(np.float64),
            registered=result.success,
        )


class PairsFileError(DiprError, ValueError):
    """A pairs.json that cannot be used: the message names the file, the pair, the key and what
    is expected there."""


def pairs_file(pairs_json: str | Path) -> Path:
    """The pairs.json that `pairs_json` names (the file, or a dataset folder holding it)."""
    path = Path(pairs_json)
    return path / "pairs.json" if path.is_dir() else path


def read_pairs(pairs_json: str | Path, select: range | None = None) -> list[PairSample]:
    """The pairs of one pairs.json (clouds loaded from paths relative to its folder), or of a
    folder of scans with a KITTI poses.txt (dipr_ros.io.readers.folder_pairs: consecutive pairs):
    all of them, or those at the indices `select` names (only their clouds are loaded)."""
    path = Path(pairs_json)
    if path.is_dir():
        from .readers.folder_pairs import folder_pairs, is_pair_folder

        if is_pair_folder(path):  # scans + poses.txt: consecutive pairs
            samples = [
                PairSample(path.name, pid, "LiDAR", "lidar", src, tgt, T)
                for pid, src, tgt, T in folder_pairs(path)
            ]
            return samples if select is None else [samples[i] for i in select]
    path = pairs_file(pairs_json)
    meta = _load(path)
    pairs = meta["pairs"]
    indices = range(len(pairs)) if select is None else select
    if indices and (indices[0] < 0 or indices[-1] >= len(pairs)):
        raise PairsFileError(
            f"{path}: pairs {indices.start}-{indices.stop - 1} asked for, it holds {len(pairs)}"
        )
    return [_sample(path, meta, i, pairs[i]) for i in indices]


@dataclass
class PairsOutline:
    """What a pairs.json holds, read without loading a cloud."""

    path: Path  # the pairs.json
    name: str  # the dataset name (as PairSample.dataset)
    clouds: list  # per pair, the cloud files it names (source, target)

    def __len__(self) -> int:
        return len(self.clouds)


def outline_pairs(pairs_json: str | Path) -> PairsOutline:
    """The outline of a pairs.json (PairsFileError when the file cannot be used)."""
    path = pairs_file(pairs_json)
    meta = _load(path)
    clouds = []
    for p in meta["pairs"]:
        names = [p.get(k) for k in ("source", "target")] if isinstance(p, dict) else []
        clouds.append([path.parent / n for n in names if isinstance(n, str)])
    return PairsOutline(path, meta.get("name", path.parent.name), clouds)


def _load(path: Path) -> dict:
    """The top-level object of a pairs file, with its list of pairs."""
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PairsFileError(f"{path}: cannot read pairs file ({exc})") from exc
    if not isinstance(meta, dict):
        raise PairsFileError(
            f"{path}: expected a JSON object with a 'pairs' list at the top level, got {_kind(meta)}"
        )
    if not isinstance(meta.get("pairs"), list):
        raise PairsFileError(
            f"{path}: 'pairs': expected a list of pairs (objects with {_KEYS}), "
            f"got {'nothing' if 'pairs' not in meta else _kind(meta['pairs'])}"
        )
    return meta


_KEYS = "id, source, target, T_target_source, benchmark"
_BENCHMARKS = LIDAR_BENCHMARKS + RGBD_BENCHMARKS


def _sample(path: Path, meta: dict, i: int, p) -> PairSample:
    """The PairSample of pair i, its clouds loaded; PairsFileError saying what is wrong."""
    where = f"{path}: pairs[{i}]"
    if not isinstance(p, dict):
        raise PairsFileError(f"{where}: expected an object with {_KEYS}, got {_kind(p)}")
    pair_id = _value(p, "id", where, (str, int), "a string naming the pair")
    where = f"{where} (id {str(pair_id)!r})"
    T = _transform(p, where)
    benchmark = _value(p, "benchmark", where, str, f"one of {list(_BENCHMARKS)}")
    if benchmark not in _BENCHMARKS:
        raise PairsFileError(f"{where}: 'benchmark' is {benchmark!r}, expected one of {list(_BENCHMARKS)}")
    root = path.parent
    return PairSample(
        dataset=meta.get("name", root.name),
        id=str(pair_id),
        benchmark=benchmark,
        kind=meta.get("kind", "lidar"),
        source=_cloud(root, p, "source", where),
        target=_cloud(root, p, "target", where),
        T_target_source=T,
        overlap=p.get("overlap"),
    )


def _value(p: dict, key: str, where: str, types, expected: str):
    if key not in p:
        raise PairsFileError(f"{where}: missing key '{key}' (expected {expected})")
    if isinstance(p[key], bool) or not isinstance(p[key], types):
        raise PairsFileError(f"{where}: '{key}' is {_kind(p[key])}, expected {expected}")
    return p[key]


def _transform(p: dict, where: str) -> np.ndarray:
    expected = "a 4x4 matrix: a list of 4 rows of 4 finite numbers"
    rows = _value(p, "T_target_source", where, list, expected)
    try:
        T = np.asarray(rows, dtype=np.float64)
    except (TypeError, ValueError):
        raise PairsFileError(
            f"{where}: 'T_target_source' holds values that are not numbers, expected {expected}"
        ) from None
    if T.shape != (4, 4):
        raise PairsFileError(f"{where}: 'T_target_source' has shape {T.shape}, expected {expected}")
    if not np.isfinite(T).all():
        raise PairsFileError(f"{where}: 'T_target_source' holds non-finite values, expected {expected}")
    return T


def _cloud(root: Path, p: dict, key: str, where: str) -> np.ndarray:
    """The (N, 3) array of the .npy file that p[key] names (relative to root); a .bin / .pcd / .ply
    scan is read by dipr_ros.io.readers (its xyz, float32)."""
    expected = "an (N, 3) array of numbers in a .npy file"
    name = _value(p, key, where, str, f"the path of {expected}, relative to the pairs file")
    file = root / name
    if file.suffix.lower() in (".bin", ".pcd", ".ply"):  # scan files, by the scan readers
        from .readers import ReaderError, load_cloud

        if not file.is_file():
            raise PairsFileError(f"{where}: '{key}' file {file} not found") from None
        try:
            return load_cloud(file)[0]
        except ReaderError as exc:
            raise PairsFileError(f"{where}: '{key}' {exc}") from None
    try:
        cloud = np.load(file)
    except FileNotFoundError:
        raise PairsFileError(f"{where}: '{key}' file {file} not found (expected {expected})") from None
    except (OSError, ValueError, EOFError) as exc:
        raise PairsFileError(
            f"{where}: '{key}' file {file} cannot be read as a .npy array "
            f"({type(exc).__name__}: {exc}); expected {expected}"
        ) from None
    if (
        not isinstance(cloud, np.ndarray)
        or cloud.ndim != 2
        or cloud.shape[1] != 3
        or cloud.dtype.kind not in "fiu"
    ):
        got = (
            f"an array of shape {cloud.shape} and type {cloud.dtype}"
            if isinstance(cloud, np.ndarray)
            else "an .npz archive"
        )
        raise PairsFileError(f"{where}: '{key}' file {file} holds {got}, expected {expected}")
    return cloud


def _kind(value) -> str:
    """What a JSON value is ('an object', 'a list', ...), for messages."""
    if isinstance(value, bool):
        return "true/false"
    if isinstance(value, (int, float)):
        return "a number"
    return {dict: "an object", list: "a list", str: "a string", type(None): "null"}.get(
        type(value), type(value).__name__
    )
