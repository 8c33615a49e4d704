"""Training / validation pair datasets: simulated LiDAR and RGB-D, the public KITTI odometry layout,
and the 3DMatch layout with Predator / GeoTransformer metadata; plus sensor-like augmentation.

Every dataset is a sequence of `PairSample` (source, target, T_target_source), loaded lazily.
Metadata pickles and .pth fragments are read without executing code (restricted unpickling).
"""

from __future__ import annotations

import io
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..core.errors import DiprError
from ..io.pairs import PairSample

KITTI_TRAIN, KITTI_VAL, KITTI_TEST = (0, 1, 2, 3, 4, 5), (6, 7), (8, 9, 10)


class DatasetError(DiprError, ValueError):
    """A training dataset is missing, malformed or not in the expected layout."""


# ---------------------------------------------------------------------------------------------
# simulated data


class SimulatedPairs:
    """Simulated pairs, generated on first use from (seed, index) and kept in memory.

    kind 'lidar': street scenes, `baseline` m apart, yaw offset up to `max_yaw_deg` (KITTI rule);
    kind 'rgbd': indoor fragments with `overlap` (3DMatch rule).
    """

    def __init__(self, kind: str, n: int, seed: int, cache: bool = True, **kwargs):
        if kind not in ("lidar", "rgbd"):
            raise DatasetError(f"simulated kind '{kind}': expected 'lidar' or 'rgbd'")
        if n < 1:
            raise DatasetError(f"simulated dataset size {n}: expected at least 1 pair")
        self.kind, self.n, self.seed, self.kwargs, self.cache = kind, int(n), int(seed), kwargs, cache
        self._cache: dict[int, PairSample] = {}

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> PairSample:
        if not 0 <= i < self.n:
            raise IndexError(i)
        if i in self._cache:
            return self._cache[i]
        from ..sim.pairs import derive_seed, lidar_pair, rgbd_pair

        s = derive_seed(self.seed, i)
        if self.kind == "lidar":
            p, bench = lidar_pair(s, **self.kwargs), "KITTI"
        else:
            p, bench = rgbd_pair(s, **self.kwargs), "3DMatch"
        out = PairSample(
            dataset=f"sim_{self.kind}_s{self.seed}",
            id=f"{self.kind}_{self.seed}_{i:04d}",
            benchmark=bench,
            kind=self.kind,
            source=p["source"].astype(np.float32),
            target=p["target"].astype(np.float32),
            T_target_source=np.asarray(p["T_target_source"], dtype=np.float64),
            overlap=p.get("meta", {}).get("overlap"),
        )
        if self.cache:
            self._cache[i] = out
        return out


# ---------------------------------------------------------------------------------------------
# KITTI odometry (public layout)


def read_kitti_calib(path: Path) -> np.ndarray:
    """Tr (velodyne -> camera 0) of a KITTI calib.txt as a 4x4 matrix."""
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read KITTI calibration ({exc})") from exc
    for line in lines:
        if line.startswith("Tr:"):
            vals = np.array(line.split()[1:], dtype=np.float64)
            if vals.size != 12:
                raise DatasetError(f"{path}: 'Tr:' has {vals.size} numbers, expected 12 (3x4)")
            T = np.eye(4)
            T[:3] = vals.reshape(3, 4)
            return T
    raise DatasetError(f"{path}: no 'Tr:' line (velodyne -> camera calibration)")


def read_kitti_poses(path: Path) -> np.ndarray:
    """Camera-0 poses of a KITTI poses/XX.txt: (F, 4, 4)."""
    try:
        vals = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot read KITTI poses ({exc})") from exc
    if vals.shape[1] != 12:
        raise DatasetError(f"{path}: {vals.shape[1]} numbers per line, expected 12 (3x4 row-major)")
    poses = np.tile(np.eye(4), (len(vals), 1, 1))
    poses[:, :3] = vals.reshape(-1, 3, 4)
    return poses


def read_kitti_scan(path: Path) -> np.ndarray:
    """xyz (N, 3) float32 of a KITTI velodyne .bin (x, y, z, reflectance float32)."""
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size == 0 or raw.size % 4:
        raise DatasetError(f"{path}: {raw.size} float32 values, expected a non-empty multiple of 4")
    return raw.reshape(-1, 4)[:, :3].copy()


class KittiOdometryPairs:
    """Scan pairs of the KITTI odometry layout: <root>/sequences/XX/{velodyne/*.bin, calib.txt} and
    <root>/poses/XX.txt. Pairs as in Predator / GeoTransformer: from each kept frame, the first
    later frame at least `min_distance` m away; the next pair starts there."""

    def __init__(self, root: str | Path, sequences: Sequence[int] = KITTI_TRAIN, min_distance: float = 10.0):
        self.root = Path(root)
        if not (self.root / "sequences").is_dir():
            raise DatasetError(
                f"{self.root}: no 'sequences' folder (expected the KITTI odometry layout "
                f"<root>/sequences/XX/velodyne/*.bin, <root>/poses/XX.txt)"
            )
        self.items: list[tuple[int, Path, Path, np.ndarray]] = []
        for seq in sequences:
            sdir = self.root / "sequences" / f"{seq:02d}"
            pose_file = self.root / "poses" / f"{seq:02d}.txt"
            if not sdir.is_dir():
                continue
            if not pose_file.is_file():
                raise DatasetError(f"{pose_file}: missing (ground truth of sequence {seq:02d})")
            Tr = read_kitti_calib(sdir / "calib.txt")
            cam = read_kitti_poses(pose_file)
            velo = np.linalg.inv(Tr)[None] @ cam @ Tr[None]  # (F, 4, 4) world_T_velodyne
            scans = sorted((sdir / "velodyne").glob("*.bin"))
            if len(scans) != len(velo):
                raise DatasetError(f"{sdir}: {len(scans)} scans but {len(velo)} poses")
            pos = velo[:, :3, 3]
            i = 0
            while i < len(scans):
                far = np.nonzero(np.linalg.norm(pos[i + 1 :] - pos[i], axis=1) >= min_distance)[0]
                if not len(far):
                    break
                j = i + 1 + int(far[0])
                T = np.linalg.inv(velo[i]) @ velo[j]  # T_target(i)_source(j)
                self.items.append((seq, scans[i], scans[j], T))
                i = j
        if not self.items:
            raise DatasetError(
                f"{self.root}: no pairs >= {min_distance} m apart in sequences {list(sequences)}"
            )

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> PairSample:
        seq, tgt, src, T = self.items[i]
        return PairSample(
            dataset=f"kitti_{seq:02d}",
            id=f"{seq:02d}_{tgt.stem}_{src.stem}",
            benchmark="KITTI",
            kind="lidar",
            source=read_kitti_scan(src),
            target=read_kitti_scan(tgt),
            T_target_source=T,
        )


# ---------------------------------------------------------------------------------------------
# 3DMatch (Predator / GeoTransformer layouts)

_SAFE_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("collections", "OrderedDict"),
}


class _SafeUnpickler(pickle.Unpickler):
    """Unpickler that builds only numpy arrays, dtypes and builtin containers."""

    def find_class(self, module, name):
        if (module, name) in _SAFE_GLOBALS or (module == "numpy" and re.fullmatch(r"dtype\[\w+\]", name)):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(
            f"refusing to load {module}.{name} (only numpy arrays and plain "
            f"containers are allowed in dataset metadata)"
        )


def safe_unpickle(data: bytes, what: str):
    """Plain containers / numpy arrays of a pickle, or DatasetError."""
    try:
        return _SafeUnpickler(io.BytesIO(data)).load()
    except Exception as exc:  # any failure is a bad file
        raise DatasetError(f"{what}: cannot be read as plain metadata ({type(exc).__name__}: {exc})") from exc


def read_fragment(path: Path) -> np.ndarray:
    """xyz (N, 3) float32 of a 3DMatch fragment: .pth (torch.save of an array), .npy or .npz."""
    if not path.is_file():
        raise DatasetError(f"{path}: fragment file missing")
    if path.suffix == ".pth":
        import torch

        allowed = [np.ndarray, np.dtype, getattr(np, "_core", np.core).multiarray._reconstruct]
        allowed += [type(np.dtype(t)) for t in ("float32", "float64")]
        try:
            with torch.serialization.safe_globals(allowed):
                arr = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise DatasetError(
                f"{path}: cannot be read with torch.load(weights_only=True) ({type(exc).__name__}: {exc})"
            ) from exc
        arr = arr.numpy() if hasattr(arr, "numpy") else np.asarray(arr)
    elif path.suffix in (".npy", ".npz"):
        arr = np.load(path, allow_pickle=False)
        if isinstance(arr, np.lib.npyio.NpzFile):
            arr = arr[arr.files[0]]
    else:
        raise DatasetError(f"{path}: unknown fragment format (expected .pth, .npy or .npz)")
    arr = np.asarray(arr, dtype=np.float32)
    if arr.ndim != 2 or arr.shape[1] < 3 or len(arr) == 0:
        raise DatasetError(f"{path}: fragment of shape {arr.shape}, expected (N, 3)")
    return np.ascontiguousarray(arr[:, :3])


def _rt(rot, trans, where: str) -> np.ndarray:
    R = np.asarray(rot, dtype=np.float64)
    t = np.asarray(trans, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,):
        raise DatasetError(f"{where}: rotation {R.shape} / translation {t.shape}, expected (3, 3) / (3,)")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


@dataclass
class _FragmentPair:
    target: str
    source: str
    T: np.ndarray
    overlap: float | None


def read_3dmatch_metadata(path: Path) -> list[_FragmentPair]:
    """Fragment pairs of a metadata pickle.

    GeoTransformer: a list of dicts {'pcd0', 'pcd1', 'rotation', 'translation', 'overlap'} where the
    transform maps pcd1 (source) into pcd0 (target). Predator: a dict of lists {'src', 'tgt', 'rot',
    'trans', 'overlap'} where the transform maps src into tgt.
    """
    try:
        data = safe_unpickle(path.read_bytes(), str(path))
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read metadata ({exc})") from exc
    out = []
    if isinstance(data, list):
        for k, d in enumerate(data):
            if not isinstance(d, dict) or not {"pcd0", "pcd1", "rotation", "translation"} <= set(d):
                raise DatasetError(
                    f"{path}: entry {k} lacks pcd0 / pcd1 / rotation / translation (GeoTransformer metadata)"
                )
            out.append(
                _FragmentPair(
                    str(d["pcd0"]),
                    str(d["pcd1"]),
                    _rt(d["rotation"], d["translation"], f"{path} entry {k}"),
                    float(d["overlap"]) if "overlap" in d else None,
                )
            )
    elif isinstance(data, dict):
        if not {"src", "tgt", "rot", "trans"} <= set(data):
            raise DatasetError(f"{path}: dict metadata lacks src / tgt / rot / trans (Predator metadata)")
        n = len(data["src"])
        ov = data.get("overlap")
        for k in range(n):
            out.append(
                _FragmentPair(
                    str(data["tgt"][k]),
                    str(data["src"][k]),
                    _rt(data["rot"][k], data["trans"][k], f"{path} entry {k}"),
                    float(ov[k]) if ov is not None else None,
                )
            )
    else:
        raise DatasetError(
            f"{path}: metadata is a {type(data).__name__}, expected a list (GeoTransformer) "
            f"or a dict (Predator)"
        )
    if not out:
        raise DatasetError(f"{path}: no fragment pairs")
    return out


def read_gt_log(path: Path) -> list[tuple[int, int, np.ndarray]]:
    """(i, j, T) of a 3DMatch gt.log: header 'i j n' then a 4x4 matrix mapping fragment j into i."""
    try:
        lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ({exc})") from exc
    if len(lines) % 5:
        raise DatasetError(f"{path}: {len(lines)} non-empty lines, expected groups of 5 (header + 4x4)")
    out = []
    for g in range(0, len(lines), 5):
        try:
            i, j = int(lines[g][0]), int(lines[g][1])
            T = np.array(lines[g + 1 : g + 5], dtype=np.float64)
        except (ValueError, IndexError) as exc:
            raise DatasetError(f"{path}: bad record at line {g + 1} ({exc})") from exc
        if T.shape != (4, 4):
            raise DatasetError(f"{path}: record at line {g + 1} is not a 4x4 matrix")
        out.append((i, j, T))
    return out


class ThreeDMatchPairs:
    """3DMatch fragment pairs from a metadata pickle (paths relative to `root`) or from the
    benchmark layout <root>/<scene>/gt.log with <root>/<scene>/cloud_bin_<i>.{pth,npy}."""

    def __init__(
        self,
        root: str | Path,
        metadata: str | Path | None = None,
        min_overlap: float = 0.0,
        benchmark: str = "3DMatch",
    ):
        self.root, self.benchmark = Path(root), benchmark
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: no such 3DMatch data folder")
        if metadata:
            pairs = read_3dmatch_metadata(Path(metadata))
        else:
            pairs = []
            logs = sorted(self.root.glob("*/gt.log"))
            if not logs:
                raise DatasetError(f"{self.root}: no metadata given and no <scene>/gt.log found")
            for log in logs:
                for i, j, T in read_gt_log(log):
                    frag = lambda k, log=log: next(
                        (
                            str(p.relative_to(self.root))
                            for ext in (".pth", ".npy", ".npz")
                            for p in [log.parent / f"cloud_bin_{k}{ext}"]
                            if p.is_file()
                        ),
                        str((log.parent / f"cloud_bin_{k}.pth").relative_to(self.root)),
                    )
                    pairs.append(_FragmentPair(frag(i), frag(j), T, None))
        self.pairs = [p for p in pairs if p.overlap is None or p.overlap >= min_overlap]
        if not self.pairs:
            raise DatasetError(f"{self.root}: no pairs with overlap >= {min_overlap}")

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> PairSample:
        p = self.pairs[i]
        return PairSample(
            dataset="3dmatch",
            id=f"{p.target}<-{p.source}",
            benchmark=self.benchmark,
            kind="rgbd",
            source=read_fragment(self.root / p.source),
            target=read_fragment(self.root / p.target),
            T_target_source=p.T,
            overlap=p.overlap,
        )


# ---------------------------------------------------------------------------------------------
# augmentation


@dataclass
class Augmentation:
    """Random perturbations that make pairs look like other sensors and other poses."""

    max_points: int = 30000  # random subsample of each cloud beyond this
    noise: float = 0.01  # Gaussian jitter (m)
    scale: tuple = (0.8, 1.2)  # one scale for both clouds
    shift: float = 2.0  # uniform source shift per axis (m)
    yaw_deg: float = 180.0  # source rotation about z
    tilt_deg: float = 3.0  # source rotation about x / y
    dropout: tuple = (0.0, 0.3)  # fraction of points dropped (sensor dropout)
    crop_prob: float = 0.3  # probability of removing a random sector (partial overlap)
    crop_deg: float = 90.0  # width of that sector


def augmentation_for(kind: str) -> Augmentation:
    """Defaults per sensor kind: 'lidar' (spec values, yaw + small tilt, sector crops) or 'rgbd'
    (fragments in arbitrary orientation: full rotation, finer noise, smaller shift, no crops)."""
    if kind == "lidar":
        return Augmentation()
    if kind == "rgbd":
        return Augmentation(noise=0.005, shift=0.5, tilt_deg=180.0, crop_prob=0.0)
    raise ValueError(f"unknown sensor kind '{kind}'; expected 'lidar' or 'rgbd'")


def _rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    cz, sz = np.cos(yaw), np.sin(yaw)
    cy, sy = np.cos(pitch), np.sin(pitch)
    cx, sx = np.cos(roll), np.sin(roll)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return rz @ ry @ rx


def augment_pair(sample: PairSample, rng: np.random.Generator, aug: Augmentation | None) -> PairSample:
    """A perturbed copy of `sample` (float64 clouds) whose T_target_source stays exact."""
    src = sample.source.astype(np.float64)
    tgt = sample.target.astype(np.float64)
    T = sample.T_target_source.copy()
    if aug is None:
        return PairSample(
            sample.dataset, sample.id, sample.benchmark, sample.kind, src, tgt, T, sample.overlap
        )

    def thin(x):
        keep = rng.random(len(x)) >= rng.uniform(*aug.dropout)
        if rng.random() < aug.crop_prob:  # drop an azimuth sector around the sensor
            az = np.degrees(np.arctan2(x[:, 1], x[:, 0]))
            start = rng.uniform(-180.0, 180.0)
            keep &= ((az - start) % 360.0) > aug.crop_deg
        x = x[keep] if keep.sum() >= 0.25 * len(x) else x
        if aug.max_points and len(x) > aug.max_points:
            x = x[np.sort(rng.choice(len(x), aug.max_points, replace=False))]
        return x + rng.normal(0.0, aug.noise, x.shape) if aug.noise > 0 else x

    src, tgt = thin(src), thin(tgt)
    s = rng.uniform(*aug.scale)
    src, tgt = src * s, tgt * s
    T[:3, 3] *= s
    # new source frame: p' = R p + t  =>  T_target_source' = T_target_source @ inv([R | t])
    A = np.eye(4)
    A[:3, :3] = _rotation(
        np.radians(rng.uniform(-aug.yaw_deg, aug.yaw_deg)),
        np.radians(rng.uniform(-aug.tilt_deg, aug.tilt_deg)),
        np.radians(rng.uniform(-aug.tilt_deg, aug.tilt_deg)),
    )
    A[:3, 3] = rng.uniform(-aug.shift, aug.shift, 3)
    src = src @ A[:3, :3].T + A[:3, 3]
    T = T @ np.linalg.inv(A)
    return PairSample(sample.dataset, sample.id, sample.benchmark, sample.kind, src, tgt, T, sample.overlap)
