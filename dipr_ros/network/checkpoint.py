"""Checkpoints of the learned network: weights + config + training metadata + architecture tag.

A checkpoint is a dict of tensors and plain values only (no pickled objects) and is read with
`torch.load(path, weights_only=True)`. One of another architecture or version is refused.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from ..core.errors import ConfigError, DiprError
from ..io.output_files import write_atomic_with, writing
from .config import NetworkConfig
from .kpconv import kernel_points_checksum
from .model import DIPRNetwork

FORMAT = "dipr_ros.network.checkpoint"
ARCHITECTURE = "dipr-kpconv-geotransformer"
VERSION = 1  # bump on any change that alters parameter names, shapes or their meaning


class CheckpointError(DiprError, ValueError):
    """A checkpoint file is missing, unreadable, or not for this network."""


def _check_plain(value, key: str = "metadata", state: bool = False):
    """Plain values only (str, int, float, bool, None, lists, str-keyed dicts); with `state`
    (optimizer / scheduler state) also tensors and int keys. Raises TypeError naming the key."""
    if (
        value is None
        or isinstance(value, (bool, int, float, str))
        or (state and isinstance(value, torch.Tensor))
    ):
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{key}[{i}]", state)
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, (str, int) if state else str):
                raise TypeError(f"{key}: keys must be {'str or int' if state else 'strings'}, got {k!r}")
            _check_plain(v, f"{key}.{k}", state)
        return
    raise TypeError(
        f"{key}: {type(value).__name__} is not a plain value (str, int, float, bool, None, "
        f"list, dict{', tensor' if state else ''}); checkpoints hold no pickled objects"
    )


def save_checkpoint(
    path: str | os.PathLike,
    network: DIPRNetwork,
    metadata: dict | None = None,
    training_state: dict | None = None,
    half: bool = False,
) -> Path:
    """Write weights, config and plain `metadata` (epoch, dataset, metrics, ...) to `path`;
    `training_state` (optimizer / scheduler state, tensors allowed) is kept for resuming. `half`
    stores the learned parameters as float16 (half the file; loading casts them back to float32;
    buffers such as the kernel points stay float32). The file is replaced in one step, never
    through a link; OutputError (naming it, the previous file kept) when it cannot be written."""
    metadata = dict(metadata or {})
    _check_plain(metadata)
    if training_state is not None:
        _check_plain(training_state, "training_state", state=True)
    params = {name for name, _ in network.named_parameters()}
    state = {
        k: (
            v.detach().cpu().half()
            if half and k in params and v.is_floating_point()
            else v.detach().cpu().clone()
        )
        for k, v in network.state_dict().items()
    }
    payload = {
        "format": FORMAT,
        "architecture": ARCHITECTURE,
        "version": VERSION,
        "kernel_points_sha256": kernel_points_checksum(),
        "torch_version": str(torch.__version__),
        "config": network.cfg.to_dict(),
        "metadata": metadata,
        "state_dict": state,
    }
    if training_state is not None:
        payload["training_state"] = training_state
    path = Path(path)
    with writing(path.parent):
        path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic_with(path, lambda f: torch.save(payload, f))


def read_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """The checkpoint dict after the format / architecture / version checks."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # any load failure is a bad checkpoint
        raise CheckpointError(
            f"{path}: cannot be read as a dipr_ros checkpoint with "
            f"torch.load(weights_only=True) ({type(exc).__name__}: {exc})"
        ) from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(
            f"{path}: not a dipr_ros network checkpoint (format "
            f"{data.get('format') if isinstance(data, dict) else type(data).__name__!r}, "
            f"expected '{FORMAT}')"
        )
    arch, ver = data.get("architecture"), data.get("version")
    if arch != ARCHITECTURE or ver != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint is for architecture '{arch}' version {ver}; this "
            f"dipr_ros loads '{ARCHITECTURE}' version {VERSION} only. Retrain, or use "
            f"the dipr_ros release that wrote it."
        )
    kp = data.get("kernel_points_sha256")
    if kp != kernel_points_checksum():
        raise CheckpointError(
            f"{path}: trained with another KPConv kernel disposition "
            f"(sha256 {kp}); its weights do not apply to this one"
        )
    return data


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> tuple[DIPRNetwork, dict]:
    """(network in eval mode on map_location, metadata) from a checkpoint file."""
    data = read_checkpoint(path, map_location)
    try:
        cfg = NetworkConfig.from_dict(data["config"])
    except (ConfigError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path}: its network config is invalid ({exc})") from exc
    net = DIPRNetwork(cfg)
    try:
        net.load_state_dict(data["state_dict"], strict=True)
    except (RuntimeError, KeyError) as exc:
        raise CheckpointError(f"{path}: weights do not fit the network its config describes ({exc})") from exc
    net.to(map_location).eval()
    return net, data.get("metadata", {})
