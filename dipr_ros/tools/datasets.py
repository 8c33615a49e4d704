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
