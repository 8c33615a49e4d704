"""Determinism of `register`: bit-identical in one process and across processes for a given
thread count (the same code path on the same machine); across thread counts torch's parallel
reductions sum in another order, so the pose agrees within numerics.POSE_AGREEMENT, the bound that
also holds across CPU kernel paths (test_kernel_paths.py; the README's "Threads and determinism")."""

import subprocess
import sys

import numpy as np
import pytest

from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.sim import lidar_pair

from numerics import pose_difference, poses_agree

REGISTER = """
import sys
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.sim import lidar_pair
pair = lidar_pair(seed=11, baseline=6.0, max_yaw_deg=40.0)
res = DiprPipeline("kitti", {"pipeline.threads": int(sys.argv[1])}).register(pair["source"], pair["target"])
sys.stdout.write(res.transform.tobytes().hex())
"""


def _in_fresh_process(threads: int) -> np.ndarray:
    out = subprocess.run(
        [sys.executable, "-c", REGISTER, str(threads)],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    return np.frombuffer(bytes.fromhex(out.stdout), dtype=np.float64).reshape(4, 4)


@pytest.mark.slow
def test_bit_identical_across_processes_and_close_across_thread_counts():
    pair = lidar_pair(seed=11, baseline=6.0, max_yaw_deg=40.0)
    here = DiprPipeline("kitti").register(pair["source"], pair["target"]).transform  # threads 1
    one_a, one_b, two = _in_fresh_process(1), _in_fresh_process(1), _in_fresh_process(2)
    np.testing.assert_array_equal(one_a, here)
    np.testing.assert_array_equal(one_b, here)
    assert poses_agree(two, here), pose_difference(two, here)
