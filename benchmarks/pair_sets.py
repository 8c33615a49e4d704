"""The pair sets of bench_compare: the real pairs.json sets, the simulated LiDAR pairs and RGB-D
fragments, their descriptors, and the .npz files the worker processes read them from."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from methods import VOXEL, anchor_params

SIM_LIDAR = {"baseline": (1.0, 12.0), "max_yaw_deg": 90.0}
SIM_RGBD = {"overlap": (0.1, 0.7)}


def real_samples(data: Path, names: list[str] | None, notes: list[str]) -> dict:
    """{dataset name: [PairSample]} of data/*/pairs.json (optionally only `names`)."""
    from dipr_ros.tools.datasets import read_pairs

    if not data.is_dir():
        notes.append(f"real data skipped: {data} not found")
        return {}
    out = {}
    for path in sorted(data.glob("*/pairs.json")):
        if names and path.parent.name not in names:
            continue
        samples = read_pairs(path)
        if samples:
            out[path.parent.name] = samples
    if not out:
        notes.append(f"real data skipped: no pairs.json under {data}")
    return out


def sim_samples(n_lidar: int, n_rgbd: int, seed: int) -> dict:
    """{'sim_lidar': [...], 'sim_rgbd': [...]}: the simulated sets (deterministic in `seed`)."""
    from dipr_ros.tools.datasets import simulated_pairs

    out = {}
    if n_lidar > 0:
        out["sim_lidar"] = simulated_pairs("lidar", n_lidar, seed, **SIM_LIDAR)
    if n_rgbd > 0:
        out["sim_rgbd"] = simulated_pairs("rgbd", n_rgbd, seed, **SIM_RGBD)
    return out


def describe_datasets(sets: dict, cache: Path) -> list[dict]:
    """One descriptor per dataset (kind, benchmark, preset, voxel, anchor parameters, npz)."""
    from dipr_ros.core.config import load_config
    from dipr_ros.core.evaluation import preset_for_benchmark

    out = []
    for name, samples in sets.items():
        benchmark, kind = samples[0].benchmark, samples[0].kind
        preset = preset_for_benchmark(benchmark)
        icp_d = load_config(preset).icp.max_correspondence_distance
        npz = write_pairs_npz(cache / f"{name}.npz", samples)
        out.append(
            {
                "name": name,
                "kind": kind,
                "benchmark": benchmark,
                "preset": preset,
                "voxel": VOXEL[kind],
                "n": len(samples),
                "npz": str(npz),
                "params": anchor_params(kind, icp_d),
                "simulated": name.startswith("sim_"),
            }
        )
    return out


def write_pairs_npz(path: Path, samples) -> Path:
    """Cache the clouds of PairSamples for the worker processes (one .npz per dataset)."""
    arrays = {"ids": np.array([s.id for s in samples])}
    for i, s in enumerate(samples):
        arrays[f"source_{i}"] = np.asarray(s.source, dtype=np.float32)
        arrays[f"target_{i}"] = np.asarray(s.target, dtype=np.float32)
    np.savez(path, **arrays)
    return path


def load_pairs_npz(path: str) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(id, source, target) of every pair cached by write_pairs_npz, loaded into memory."""
    with np.load(path) as z:
        ids = [str(x) for x in z["ids"]]
        return [(pid, z[f"source_{i}"], z[f"target_{i}"]) for i, pid in enumerate(ids)]
