"""The numerics tier: the tests marked `numerics` pass on every CPU kernel path this machine can be
forced onto (what other CPUs run by themselves: benchmarks/kernel_paths.py), and the poses of the
real dev pairs and of the real 10 Hz bag agree across those paths within numerics.POSE_AGREEMENT.

Each path runs in its own process: MKL, ATen and numba read their variables when they load.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from data_paths import REPO
from kernel_paths import KERNEL_PATHS, REAL_BAG, data_root, path_env, run_on_path
from numerics import pose_difference, poses_agree

OTHER_PATHS = [name for name in KERNEL_PATHS if name != "native"]


@pytest.mark.slow
@pytest.mark.parametrize("path", OTHER_PATHS)
def test_numerics_tests_pass_on_kernel_path(path):
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-m", "numerics", "-p", "no:cacheprovider", "test"],
        cwd=REPO,
        env=path_env(path),
        capture_output=True,
        text=True,
        timeout=1800,
        stdin=subprocess.DEVNULL,
    )
    assert run.returncode == 0, f"{KERNEL_PATHS[path]}:\n{run.stdout[-6000:]}\n{run.stderr[-2000:]}"
    assert " passed" in run.stdout.splitlines()[-1]


@pytest.fixture(scope="module")
def native_poses(tmp_path_factory):
    if not (data_root() / REAL_BAG / "metadata.yaml").is_file():
        pytest.skip(f"real data not available: {data_root()} (set DIPR_SHARED_DATA)")
    return run_on_path("native", tmp_path_factory.mktemp("native") / "poses.json")


@pytest.mark.slow
@pytest.mark.parametrize("path", OTHER_PATHS)
def test_dev_poses_agree_across_kernel_paths(native_poses, path, tmp_path):
    other = run_on_path(path, tmp_path / "poses.json")
    assert other["environment"]["forced"] == KERNEL_PATHS[path]
    assert other["pairs"].keys() == native_poses["pairs"].keys()
    for key, ref in native_poses["pairs"].items():
        got = other["pairs"][key]
        assert got["success"] == ref["success"], key
        assert poses_agree(got["transform"], ref["transform"]), (
            key,
            pose_difference(got["transform"], ref["transform"]),
        )
    ref_bag, got_bag = native_poses["bag"]["poses"], other["bag"]["poses"]
    assert len(got_bag) == len(ref_bag) == 22
    for k, (a, b) in enumerate(zip(got_bag, ref_bag)):
        assert poses_agree(a, b), (k, pose_difference(a, b))
