"""dipr_ros.core.threads: the CPU thread policy (torch intra-op threads, KD-tree workers, OpenMP)."""

import os
import subprocess
import sys

import pytest
import torch

from dipr_ros.core import threads
from dipr_ros.core.errors import ConfigError
from dipr_ros.core.pipeline import DiprPipeline


@pytest.fixture
def restore_threads():
    before = torch.get_num_threads()
    yield
    threads.apply(before)


def test_apply_sets_torch_and_kdtree_threads(restore_threads):
    assert threads.apply(1) == 1 and torch.get_num_threads() == 1 and threads.workers() == 1
    assert threads.apply(2) == 2 and torch.get_num_threads() == 2 and threads.workers() == 2
    n = threads.apply(0)  # every core
    assert n == (os.cpu_count() or 1) == torch.get_num_threads() == threads.workers()


def test_pipeline_applies_its_setting(restore_threads):
    DiprPipeline("kitti", {"pipeline.threads": 2})
    assert torch.get_num_threads() == 2
    DiprPipeline("kitti")  # the default policy: one thread
    assert torch.get_num_threads() == 1 and threads.workers() == 1
    with pytest.raises(ConfigError, match="pipeline.threads"):
        DiprPipeline("kitti", {"pipeline.threads": -1})


def test_importing_the_package_makes_openmp_wait_passively():
    code = "import os, dipr_ros; print(os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "PASSIVE"
    env["OMP_WAIT_POLICY"] = "ACTIVE"  # a user's choice is kept
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ACTIVE"
