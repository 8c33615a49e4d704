"""dipr_ros.core.warm_up: a throwaway run of every stage that leaves results unchanged."""

import numpy as np
import pytest

from dipr_ros.core.odometry import ScanOdometry
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.core.warm_up import synthetic_scan, warm_up
from dipr_ros.sim import lidar_drive


@pytest.mark.parametrize("preset", ["kitti", "3dmatch"])
def test_the_synthetic_drive_runs_the_global_and_the_prior_path(preset):
    """Scaled to the preset's voxels, the three scans register: keyframe, global step, prior step."""
    pipe = DiprPipeline(preset)
    scale = pipe.cfg.pyramid.voxel_size / DiprPipeline("kitti").cfg.pyramid.voxel_size
    odo = ScanOdometry(pipe)
    stages = []
    for k in range(3):
        u = odo.step(synthetic_scan() * scale - [0.5 * scale * k, 0.0, 0.0], stamp=0.1 * k)
        assert u.registered, u.result.failure_reason
        stages.append(None if u.result is None else u.result.exit_stage)
    assert stages == [None, "global", "prior"]
    np.testing.assert_array_equal(synthetic_scan(), synthetic_scan())  # seeded


def test_warm_up_leaves_the_pipeline_and_results_unchanged():
    drive = lidar_drive(seed=2, num_scans=3, speed_mps=5.0, rate_hz=10.0, azimuth_steps=600)
    pipe = DiprPipeline("kitti")

    def poses():
        odo = ScanOdometry(pipe)
        return [odo.step(s, stamp=t).pose for s, t in zip(drive["scans"], drive["stamps"])]

    cold = poses()
    assert warm_up(pipe) > 0.0
    for a, b in zip(cold, poses()):
        np.testing.assert_array_equal(a, b)
