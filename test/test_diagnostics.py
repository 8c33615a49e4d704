"""diagnose(): levels and values for OK / WARN / ERROR results."""

import numpy as np
import pytest

from dipr_ros.core.diagnostics import ERROR, OK, WARN, diagnose
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.sim import lidar_pair


@pytest.fixture(scope="module")
def pair():
    return lidar_pair(seed=11, baseline=6.0, max_yaw_deg=40.0)


def test_ok_result_values(pair):
    res = DiprPipeline("kitti").register(pair["source"], pair["target"])
    d = diagnose(res, extra={"preset": "kitti"})
    assert d.level == OK and "global" in d.message
    v = d.values
    assert v["exit_stage"] == res.exit_stage and v["stages_run"] == str(res.stages_run)
    assert float(v["global.sc_score"]) == res.stages[0].score
    assert int(v["global.inliers"]) == res.stages[0].num_inliers
    assert v["preset"] == "kitti" and "time.total_s" in v and "points.source_fine" in v
    assert all(isinstance(x, str) for x in v.values())


def test_warn_when_late_or_few_inliers(pair):
    res = DiprPipeline("kitti", {"classifier.enabled": False}).register(pair["source"], pair["target"])
    d = diagnose(res, late_stage_warn=2)
    assert res.stages_run == 3 and d.level == WARN and "exited late" in d.message
    d = diagnose(DiprPipeline("kitti").register(pair["source"], pair["target"]), min_inliers_warn=10**6)
    assert d.level == WARN and "few inliers" in d.message


def test_error_for_failure_and_bad_input():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-30, 30, (20000, 2)), np.zeros(20000)]
    res = DiprPipeline("kitti").register(plane, plane)
    d = diagnose(res)
    assert d.level == ERROR and "degenerate" in d.message and d.values["exit_stage"] == "failed"
    d = diagnose(None, error="missing field(s) ['x']", extra={"drops": 3})
    assert d.level == ERROR and "missing field" in d.message and d.values["drops"] == "3"
