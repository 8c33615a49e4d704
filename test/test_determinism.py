"""Determinism of `register`: bit-identical in one process and across processes for a given
thread count; across thread counts equal within DETERMINISM_ATOL (torch's parallel reductions sum
in another order; the README's "Determinism" paragraph)."""

import subprocess
import sys

import numpy as np
import pytest

from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.sim import lidar_pair

DETERMINISM_ATOL = 1e-9  # transform entries across thread counts (seen: ~1e-15)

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
    np.testing.assert_allclose(two, here, rtol=0.0, atol=DETERMINISM_ATOL)
