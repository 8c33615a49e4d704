"""Readers of pair datasets in the shared pairs.json format."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class PairSample:
    """One scan pair with ground truth."""
    dataset: str
    id: str
    benchmark: str
    kind: str  # "lidar" | "rgbd"
    source: np.ndarray  # (N, 3) float32
    target: np.ndarray  # (M, 3) float32
    T_target_source: np.ndarray  # (4, 4) float64
    overlap: float | None = None


def read_pairs(pairs_json: str | Path) -> list[PairSample]:
    """All pairs of one pairs.json (clouds loaded from paths relative to its folder)."""
    path = Path(pairs_json)
    if path.is_dir():
        path = path / "pairs.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read pairs file ({exc})") from exc
    root = path.parent
    out = []
    for p in meta.get("pairs", []):
        T = np.asarray(p["T_target_source"], dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"{path}: pair {p.get('id')}: T_target_source must be 4x4")
        out.append(PairSample(dataset=meta.get("name", root.name), id=str(p["id"]),
                              benchmark=p["benchmark"], kind=meta.get("kind", "lidar"),
                              source=np.load(root / p["source"]), target=np.load(root / p["target"]),
                              T_target_source=T, overlap=p.get("overlap")))
    return out


def simulated_pairs(kind: str, n: int, seed: int = 0, **kwargs) -> list[PairSample]:
    """n deterministic simulated pairs: kind 'lidar' (KITTI rule) or 'rgbd' (3DMatch rule)."""
    from ..sim import lidar_pairs, rgbd_pairs
    if kind == "lidar":
        gen, benchmark, name = lidar_pairs(n, seed, **kwargs), "KITTI", f"sim_lidar_s{seed}"
    elif kind == "rgbd":
        gen, benchmark, name = rgbd_pairs(n, seed, **kwargs), "3DMatch", f"sim_rgbd_s{seed}"
    else:
        raise ValueError(f"unknown simulated kind '{kind}'; expected 'lidar' or 'rgbd'")
    out = []
    for i, p in enumerate(gen):
        out.append(PairSample(dataset=name, id=f"{kind}_{seed}_{i:03d}", benchmark=benchmark, kind=kind,
                              source=p["source"], target=p["target"],
                              T_target_source=np.asarray(p["T_target_source"], dtype=np.float64),
                              overlap=p.get("meta", {}).get("overlap")))
    return out


def read_samples(spec: str) -> list[PairSample]:
    """Pairs of a pairs.json path, or simulated ones from 'sim:lidar:N[:SEED]' / 'sim:rgbd:N[:SEED]'."""
    if spec.startswith("sim:"):
        parts = spec.split(":")
        if len(parts) not in (3, 4) or not all(p.isdigit() for p in parts[2:]):
            raise ValueError(f"{spec!r}: expected sim:lidar:N[:SEED] or sim:rgbd:N[:SEED]")
        return simulated_pairs(parts[1], int(parts[2]), int(parts[3]) if len(parts) == 4 else 0)
    return read_pairs(spec)
