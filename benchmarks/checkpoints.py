"""The learned checkpoints a benchmark runs DIPR with: what each is and the overrides that fit it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness import ROOT
from methods import VOXEL


def checkpoint_info(path: Path, preset: str | None = None) -> dict:
    """What a checkpoint is (voxel, preset, shared encoder, Deeper Sampling) and the pipeline
    overrides that fit it (network.config.pipeline_overrides); {'error': ...} when unreadable."""
    try:
        from dipr_ros.core.config import load_config
        from dipr_ros.network.checkpoint import read_checkpoint
        from dipr_ros.network.config import NetworkConfig, pipeline_overrides

        net = NetworkConfig.from_dict(read_checkpoint(path)["config"])
        base = preset or ("kitti" if np.isclose(net.backbone.voxel_size, VOXEL["lidar"]) else "3dmatch")
        ov = pipeline_overrides(net, load_config(base))
    except Exception as exc:  # CheckpointError, ImportError, ConfigError, ...: reported
        return {"path": str(path), "error": f"{type(exc).__name__}: {exc}"}
    ov.update({"matcher.name": "learned", "matcher.weights": str(path)})
    return {
        "path": str(path),
        "network": net.name,
        "voxel": float(net.backbone.voxel_size),
        "shared_encoder": bool(net.encoder.shared_encoder),
        "deeper_sampling": bool(net.backbone.deeper_sampling),
        "local_stages": bool(net.encoder.local_stages),
        "overrides": ov,
    }


def find_checkpoints(paths: list[str] | None, notes: list[str]) -> list[dict]:
    """Readable checkpoints of --weights, else dipr_ros/weights/*.pt; notes say what was skipped."""
    cands = [Path(p) for p in paths] if paths else sorted((ROOT / "dipr_ros" / "weights").glob("*.pt"))
    if not cands:
        notes.append(
            "dipr_learned skipped: no checkpoint (pass --weights PATH or put one in dipr_ros/weights/*.pt)"
        )
    out = []
    for p in cands:
        info = checkpoint_info(p)
        if "error" in info:
            notes.append(f"dipr_learned: checkpoint {p} skipped ({info['error']})")
        else:
            out.append(info)
    return out
