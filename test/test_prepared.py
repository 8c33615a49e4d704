"""dipr_ros.core.prepared: a cloud prepared once registers exactly like the raw cloud, every time."""

import numpy as np
import pytest

from dipr_ros.core.errors import InputError
from dipr_ros.core.pipeline import DiprPipeline, PreparedCloud
from dipr_ros.sim import lidar_pair


@pytest.fixture(scope="module")
def pair():
    return lidar_pair(seed=11, baseline=6.0, max_yaw_deg=40.0)


@pytest.fixture(scope="module")
def pipe():
    return DiprPipeline("kitti", {"pipeline.refine": "icp"})


def _same(a, b):
    np.testing.assert_array_equal(a.transform, b.transform)
    assert [s.to_dict() | {"time_s": 0} for s in a.stages] == [s.to_dict() | {"time_s": 0} for s in b.stages]
    assert a.num_points == b.num_points and a.success == b.success and a.refined == b.refined
    for k in a.correspondences:
        np.testing.assert_array_equal(a.correspondences[k], b.correspondences[k])


@pytest.mark.slow
def test_prepared_clouds_give_identical_results(pipe, pair):
    raw = pipe.register(pair["source"], pair["target"])
    src, tgt = pipe.prepare(pair["source"]), pipe.prepare(pair["target"])
    assert isinstance(src, PreparedCloud) and src.counts["input"] == len(pair["source"])
    _same(raw, pipe.register(src, tgt))
    _same(raw, pipe.register(pair["source"], tgt))  # cached target, fresh source
    _same(raw, pipe.register(src, tgt))  # reused again (the ICP target is now cached)
    assert raw.success and raw.refined
    # the cached call spends no time on the target's pyramid
    again = pipe.register(src, tgt)
    assert again.timings["pyramid"] == 0.0 and again.timings["features"] == 0.0


@pytest.mark.slow
def test_a_prepared_cloud_is_both_source_and_target(pipe, pair):
    a, b = pipe.prepare(pair["source"]), pipe.prepare(pair["target"])
    fwd, bwd = pipe.register(a, b), pipe.register(b, a)
    _same(bwd, pipe.register(pair["target"], pair["source"]))
    np.testing.assert_allclose(fwd.transform @ bwd.transform, np.eye(4), atol=0.05)


def test_prepared_elsewhere_or_with_other_settings(pair):
    a = DiprPipeline("kitti")
    b = DiprPipeline("kitti", {"pipeline.max_local_iterations": 0})  # matching only: same preparation
    c = DiprPipeline("kitti", {"pyramid.voxel_size": 0.4})
    src, tgt = a.prepare(pair["source"]), a.prepare(pair["target"])
    assert b.register(src, tgt).success
    with pytest.raises(InputError, match="prepared by a pipeline with other"):
        c.register(src, tgt)


def test_prepare_rejects_bad_clouds_like_register(pipe):
    with pytest.raises(InputError, match="no finite points"):
        pipe.prepare(np.full((10, 3), np.nan), "scan")
    with pytest.raises(InputError, match="scan: .* at least"):
        pipe.prepare(np.random.default_rng(0).normal(size=(20, 3)), "scan")


def test_degenerate_prepared_cloud_fails_registration(pipe, pair):
    rng = np.random.default_rng(1)
    plane = np.c_[rng.uniform(-40, 40, (20000, 2)), rng.normal(0, 0.02, 20000)]
    prepared = pipe.prepare(plane)
    assert "plane" in prepared.degenerate and prepared.features is None
    res = pipe.register(pair["source"], prepared)
    assert not res.success and res.failure_reason.startswith("target: degenerate")
