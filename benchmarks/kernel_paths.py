"""The CPU kernel paths a registration can run on, and the poses of the real dev data on one of them.

Which kernels run is chosen at start from the CPU and from the environment: MKL (torch's BLAS)
by `MKL_CBWR`, ATen's vectorised kernels by `ATEN_CPU_CAPABILITY`, numba's code by
`NUMBA_CPU_NAME`, numpy's SIMD loops by `NPY_DISABLE_CPU_FEATURES`. (OpenBLAS, numpy's BLAS, picks
its kernels by core type or `OPENBLAS_CORETYPE`, which this workplace sets on some CPUs and which
tests must leave alone.) Each variable below forces on one machine a path that another machine would take
by itself (an AVX2-only CPU, MKL's vendor-neutral code, a CPU without AVX), so that tests and the
benchmark see on one machine what other CPUs would compute. `portable` sets all of them to the paths
that every x86-64 CPU runs the same way (the README's cross-machine reproducibility).

`python kernel_paths.py OUT.json` (run under one path's environment) registers the dev pairs and
runs the real 10 Hz bag through ScanOdometry, and writes the poses, wall-clock and CPU times: what
test_kernel_paths.py and bench_kernel_paths.py compare across paths. The environment is read when
the libraries load, so every path runs in its own process (`run_on_path`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from harness import repo_pythonpath

REPO = Path(__file__).resolve().parents[1]

# name -> the environment that forces the path (added to the current environment)
KERNEL_PATHS = {
    "native": {},
    "mkl_avx2": {"MKL_CBWR": "AVX2"},
    "mkl_compatible": {"MKL_CBWR": "COMPATIBLE"},
    "aten_avx2": {"ATEN_CPU_CAPABILITY": "avx2"},
    "aten_default": {"ATEN_CPU_CAPABILITY": "default"},
    "numba_generic": {"NUMBA_CPU_NAME": "generic"},
    "numpy_avx2": {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"},
    "portable": {
        "MKL_CBWR": "COMPATIBLE",
        "ATEN_CPU_CAPABILITY": "default",
        "NUMBA_CPU_NAME": "generic",
        "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
    },
}
FORCING_VARIABLES = sorted({k for env in KERNEL_PATHS.values() for k in env})

PAIR_SETS = {"lidar_kitti00_f0_f1": "kitti", "lidar_koide_pair": "kitti", "rgbd_3dmatch_dev": "3dmatch"}
REAL_BAG = "rosbag_kitti_raw22"
CLOUD_TOPIC = "/velodyne_points"


def data_root() -> Path:
    return Path(os.environ.get("DIPR_SHARED_DATA", REPO.parent / "shared" / "data"))


def path_env(name: str) -> dict:
    """The full environment of a process on kernel path `name`."""
    env = {k: v for k, v in os.environ.items() if k not in FORCING_VARIABLES}
    env.update(KERNEL_PATHS[name], PYTHONPATH=repo_pythonpath())
    return env


def run_on_path(name: str, out: Path, timeout: float = 900.0) -> dict:
    """Run this module's worker on kernel path `name` in a fresh process; its JSON."""
    subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), str(out)],
        env=path_env(name),
        check=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
        capture_output=True,
    )
    return json.loads(out.read_text())


# =============================================================================================
# the worker: poses of the dev data on the kernel path this process runs on


def dev_poses(root: Path) -> dict:
    """Per dev pair: the transform, success and time; the bag: poses and time per frame."""
    from dipr_ros.core.pipeline import DiprPipeline
    from dipr_ros.io.pairs import read_pairs

    pairs = {}
    for name, preset in PAIR_SETS.items():
        path = root / name / "pairs.json"
        if not path.is_file():
            continue
        pipe = DiprPipeline(preset)
        for sample in read_pairs(path):
            t0, c0 = time.perf_counter(), time.process_time()
            res = pipe.register(sample.source, sample.target)
            pairs[f"{name}/{sample.id}"] = {
                "transform": res.transform.tolist(),
                "success": bool(res.success),
                "exit_stage": res.exit_stage,
                "time_s": time.perf_counter() - t0,
                "cpu_s": time.process_time() - c0,
            }
    return {"pairs": pairs, "bag": bag_odometry(root / REAL_BAG)}


def bag_odometry(path: Path) -> dict | None:
    """The real 10 Hz bag through ScanOdometry (kitti defaults): poses and time per frame."""
    if not (path / "metadata.yaml").is_file():
        return None
    from dipr_ros.core.odometry import ScanOdometry
    from dipr_ros.core.pipeline import DiprPipeline
    from dipr_ros.io import bag as bagio
    from dipr_ros.io.pointcloud2 import decode

    with bagio.BagReader(path) as r:
        clouds = []
        for m in r.messages([CLOUD_TOPIC]):
            msg = r.deserialize(m)
            clouds.append((bagio.stamp_to_ns(msg.header.stamp) * 1e-9, decode(msg).points))
    odo = ScanOdometry(DiprPipeline("kitti"))
    poses, times, cpu = [], [], []
    for stamp, xyz in clouds:
        t0, c0 = time.perf_counter(), time.process_time()
        up = odo.step(xyz, stamp=stamp)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)  # this process's CPU time: less hit by other processes
        poses.append(up.pose.tolist())
    return {"poses": poses, "frame_time_s": times, "frame_cpu_s": cpu}


def environment() -> dict:
    """What this process runs on: the forced variables and the kernels the libraries report."""
    import torch

    return {
        "forced": {k: os.environ[k] for k in FORCING_VARIABLES if k in os.environ},
        "aten_capability": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
        "numpy": np.__version__,
    }


def main(argv: list[str]) -> int:
    out = Path(argv[1])
    result = {"environment": environment(), **dev_poses(data_root())}
    out.write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
