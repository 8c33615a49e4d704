"""The dynamic-iteration pipeline on simulated and real scans: accuracy, ablations, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from dipr_ros.core.errors import ConfigError, InputError
from dipr_ros.core.evaluation import evaluate
from dipr_ros.core.geometry import is_rigid
from dipr_ros.core.pipeline import DiprPipeline, register
from dipr_ros.io.pairs import read_pairs
from dipr_ros.sim import lidar_pair, rgbd_pair

from data_paths import shared_dataset
from numerics import PHYSICAL_TOLERANCE


@pytest.fixture(scope="module")
def sim_pair():
    return lidar_pair(seed=11, baseline=6.0, max_yaw_deg=40.0)


@pytest.fixture(scope="module")
def kitti_pipe():
    return DiprPipeline("kitti")


def _ok(res, pair, benchmark="KITTI"):
    m = evaluate(res.transform, pair["T_target_source"], benchmark)
    return m["rre_deg"] < 5.0 and m["rte_m"] < 2.0, m


def test_sim_pair_registers_with_records(kitti_pipe, sim_pair):
    res = kitti_pipe.register(sim_pair["source"], sim_pair["target"])
    ok, m = _ok(res, sim_pair)
    assert res.success and ok, m
    assert m["rre_deg"] < 1.5 and m["rte_m"] < 0.5
    assert is_rigid(res.transform)
    assert res.exit_stage == next(s.name for s in res.stages if s.accepted)
    assert res.stages[0].name == "global"
    for s in res.stages:
        assert s.num_correspondences >= s.num_inliers > 0
        assert s.time_s > 0 and s.num_hypotheses > 0
    assert set(res.correspondences) == {"target", "source", "scores", "inliers"}
    kept = res.stages[[s.accepted for s in res.stages].index(True)]
    assert len(res.correspondences["source"]) == kept.num_correspondences
    for key in ("pyramid", "features", "global", "total"):
        assert res.timings[key] > 0


@pytest.mark.numerics
def test_deterministic(kitti_pipe, sim_pair):
    a = kitti_pipe.register(sim_pair["source"], sim_pair["target"])
    b = DiprPipeline("kitti").register(sim_pair["source"], sim_pair["target"])
    np.testing.assert_array_equal(a.transform, b.transform)
    assert [s.score for s in a.stages] == [s.score for s in b.stages]


def test_register_leaves_the_global_random_state_alone(kitti_pipe, sim_pair):
    """The pipeline draws from its own seeded generators only: torch's and numpy's global state
    are the caller's."""
    import torch

    torch_state, np_state = torch.get_rng_state(), np.random.get_state()
    kitti_pipe.register(sim_pair["source"], sim_pair["target"], prior=sim_pair["T_target_source"])
    DiprPipeline("kitti", {"classifier.enabled": False, "refined_nodes.method": "random"}).register(
        sim_pair["source"], sim_pair["target"]
    )
    assert torch.equal(torch_state, torch.get_rng_state())
    assert all(np.array_equal(a, b) for a, b in zip(np_state, np.random.get_state()))


def test_swapped_pair_gives_inverse(kitti_pipe, sim_pair):
    fwd = kitti_pipe.register(sim_pair["source"], sim_pair["target"])
    bwd = kitti_pipe.register(sim_pair["target"], sim_pair["source"])
    m = evaluate(bwd.transform, np.linalg.inv(sim_pair["T_target_source"]), "KITTI")
    assert fwd.success and bwd.success and m["rre_deg"] < 2 and m["rte_m"] < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("iterations", [0, 1, 2, 3, 4])
def test_max_local_iterations_without_classifier(sim_pair, iterations):
    pipe = DiprPipeline("kitti", {"pipeline.max_local_iterations": iterations, "classifier.enabled": False})
    res = pipe.register(sim_pair["source"], sim_pair["target"])
    assert [s.name for s in res.stages] == ["global"] + [f"local_{i}" for i in range(1, iterations + 1)]
    assert res.exit_stage == res.stages[-1].name  # nothing stops early without the classifier
    assert _ok(res, sim_pair)[0]
    for s in res.stages[1:]:
        assert s.num_nodes[0] <= 256 and s.info["clusters"][0] >= 0


def test_classifier_exits_after_global_when_score_is_high(sim_pair):
    low = DiprPipeline("kitti", {"classifier.global_threshold": 1.0})
    res = low.register(sim_pair["source"], sim_pair["target"])
    assert res.exit_stage == "global" and res.stages_run == 1 and res.stop_reason == "global_threshold"
    high = DiprPipeline("kitti", {"classifier.global_threshold": 1e9})
    res = high.register(sim_pair["source"], sim_pair["target"])
    assert res.stages_run >= 2 and res.stages[0].score < 1e9


def test_local_stop_keeps_previous_stage(sim_pair):
    # a drop of more than -1e9 always counts: the first local stage is run, then rejected
    pipe = DiprPipeline(
        "kitti", {"classifier.global_threshold": 1e9, "classifier.local_thresholds": [-1e9, -1e9, -1e9, -1e9]}
    )
    res = pipe.register(sim_pair["source"], sim_pair["target"])
    assert [s.name for s in res.stages] == ["global", "local_1"]
    assert res.exit_stage == "global" and res.stages[0].accepted and not res.stages[1].accepted
    assert res.stop_reason == "local_threshold"


@pytest.mark.parametrize("method", ["dbscan", "random", "average"])
def test_node_selection_ablation(sim_pair, method):
    pipe = DiprPipeline(
        "kitti",
        {"refined_nodes.method": method, "classifier.enabled": False, "pipeline.max_local_iterations": 1},
    )
    res = pipe.register(sim_pair["source"], sim_pair["target"])
    assert [s.name for s in res.stages] == ["global", "local_1"]
    n_global_nodes = res.stages[0].num_nodes
    assert res.stages[1].num_nodes == tuple(min(256, n) for n in n_global_nodes)
    if method == "dbscan":
        assert _ok(res, sim_pair)[0]


def test_inlier_ratio_metric(sim_pair):
    pipe = DiprPipeline("kitti", {"classifier.metric": "inlier_ratio", "classifier.global_threshold": 5.0})
    res = pipe.register(sim_pair["source"], sim_pair["target"])
    assert 0 < res.stages[0].score <= 100 and _ok(res, sim_pair)[0]


def test_icp_refinement_improves_sim_pair(sim_pair):
    plain = DiprPipeline("kitti", {"pipeline.refine": "none"}).register(
        sim_pair["source"], sim_pair["target"]
    )
    icp = DiprPipeline("kitti").register(sim_pair["source"], sim_pair["target"])  # the default
    m0, m1 = _ok(plain, sim_pair)[1], _ok(icp, sim_pair)[1]
    assert icp.refined and "refine" in icp.timings and not plain.refined
    assert m1["rte_m"] < 0.1 and m1["rre_deg"] < 0.3
    assert m1["rte_m"] <= m0["rte_m"] + PHYSICAL_TOLERANCE  # not worse than without ICP (by > 1 mm)


def _shifted(T: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """T_target_source between clouds shifted by `offset`, back in the unshifted frames."""
    S = np.eye(4)
    S[:3, 3] = offset
    return np.linalg.inv(S) @ T @ S


def test_the_default_pair_pose_does_not_depend_on_where_the_frame_puts_the_grids(kitti_pipe, sim_pair):
    """The same clouds shifted by up to 150 m (the voxel grids fall elsewhere): the refined pose
    is the same to 1 cm / 0.05 deg (the unrefined one moves by several cm)."""
    rng = np.random.default_rng(5)
    offsets = [np.array([123.0, 0.0, 0.0])] + [rng.uniform(-150.0, 150.0, 3) * [1, 1, 0.1] for _ in range(3)]
    src, tgt = sim_pair["source"].astype(np.float64), sim_pair["target"].astype(np.float64)
    base = kitti_pipe.register(src, tgt)
    assert base.success and base.refined
    for o in offsets:
        res = kitti_pipe.register(src + o, tgt + o)
        assert res.success, (o, res.failure_reason)
        T = _shifted(res.transform, o)
        m = evaluate(T, base.transform, "KITTI")
        assert m["rte_m"] <= 0.01 and m["rre_deg"] <= 0.05, (o, m)


def test_a_call_names_its_own_refinement(kitti_pipe, sim_pair):
    res = kitti_pipe.register(sim_pair["source"], sim_pair["target"], refine="none")
    assert res.success and not res.refined and "refine" not in res.timings
    with pytest.raises(ConfigError, match="refine"):
        kitti_pipe.register(sim_pair["source"], sim_pair["target"], refine="gicp")


def test_sim_rgbd_pair_3dmatch_preset():
    pair = rgbd_pair(seed=3, overlap=(0.5, 0.7))
    res = register(pair["source"], pair["target"], "3dmatch")
    m = evaluate(
        res.transform,
        pair["T_target_source"],
        "3DMatch",
        pair["source"].astype(float),
        pair["target"].astype(float),
    )
    assert res.success and m["success"], m


@pytest.mark.slow
def test_simulated_lidar_recall():
    """A small slice of the 100-pair evaluation (2-10 m, up to 60 deg yaw): at most one failure."""
    from dipr_ros.sim.samples import simulated_pairs

    pipe = DiprPipeline("kitti")
    samples = simulated_pairs("lidar", 8, seed=5)
    ok = [
        evaluate(pipe.register(s.source, s.target).transform, s.T_target_source, "KITTI")["success"]
        for s in samples
    ]
    assert sum(ok) >= 7, ok


# -- bad inputs ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((0, 3)), "no finite points"),
        (np.full((50, 3), np.nan), "no finite points"),
        (np.full((50, 3), np.inf), "no finite points"),
        (np.ones((5000, 3)), "at least"),
        (np.zeros((10, 2)), "shape (N, 3)"),
        (np.array([["a", "b", "c"]]), "numeric"),
        (np.random.default_rng(0).normal(size=(20, 3)), "at least"),
        ([[0.0, 1.0]], "shape (N, 3)"),
    ],
)
def test_bad_inputs_raise_input_error(kitti_pipe, sim_pair, bad, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        kitti_pipe.register(bad, sim_pair["target"])
    with pytest.raises(InputError):
        kitti_pipe.register(sim_pair["source"], bad)


def test_nan_points_are_dropped_and_counted(kitti_pipe, sim_pair):
    src = sim_pair["source"].copy()
    src[::4] = np.nan
    src[1::4, 2] = np.inf
    res = kitti_pipe.register(src, sim_pair["target"])
    assert res.num_points["source_input"] == len(src)
    assert res.num_points["source_finite"] == len(src) - len(src[::4]) - len(src[1::4])
    assert res.success and _ok(res, sim_pair)[0]


@pytest.mark.parametrize("shape", ["plane", "line"])
def test_degenerate_geometry_is_flagged_failed(kitti_pipe, shape):
    rng = np.random.default_rng(1)
    n = 40000
    if shape == "plane":
        a = np.c_[rng.uniform(-40, 40, (n, 2)), rng.normal(0, 0.02, n)]
        b = np.c_[rng.uniform(-40, 40, (n, 2)), rng.normal(0, 0.02, n)]
    else:
        a = np.c_[rng.uniform(-40, 40, n), rng.normal(0, 0.02, (n, 2))]
        b = a + [1.0, 0.0, 0.0]
    res = kitti_pipe.register(a, b)
    assert not res.success and res.exit_stage == "failed"
    assert "degenerate" in res.failure_reason and shape in res.failure_reason
    np.testing.assert_array_equal(res.transform, np.eye(4))


@pytest.mark.slow
@pytest.mark.parametrize("seeds", [(21, 99), (5, 77)])
def test_unrelated_clouds_do_not_pass_the_global_exit(kitti_pipe, seeds):
    """Scans of two different streets: the SC Classifier must not accept them at the global stage."""
    a = lidar_pair(seed=seeds[0], baseline=3.0)["target"]
    b = lidar_pair(seed=seeds[1], baseline=3.0)["target"]
    res = kitti_pipe.register(a, b)
    assert res.stages[0].score < kitti_pipe.cfg.classifier.global_threshold
    assert res.stages_run >= 2 and res.stop_reason != "global_threshold"


def test_cuda_requested_without_cuda_is_a_clear_error():
    import torch

    if torch.cuda.is_available():
        pytest.skip("CUDA present")
    with pytest.raises(ConfigError, match="device 'cuda' requested but torch sees no CUDA device"):
        DiprPipeline("kitti", {"pipeline.device": "cuda"})


# -- real data (skipped without ../shared/data) ---------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("dataset", ["lidar_kitti00_f0_f1", "lidar_koide_pair", "rgbd_3dmatch_dev"])
def test_real_dev_pairs(dataset):
    path = shared_dataset(dataset)
    for s in read_pairs(path):
        preset = "kitti" if s.kind == "lidar" else "3dmatch"
        res = register(s.source, s.target, preset)
        m = evaluate(
            res.transform, s.T_target_source, s.benchmark, s.source.astype(float), s.target.astype(float)
        )
        assert res.success and m["success"], (s.id, m)
        if s.kind == "lidar":
            assert m["rre_deg"] < 1.0 and m["rte_m"] < 0.5, (s.id, m)
        else:
            assert m["rmse_m"] < 0.2, (s.id, m)


# -- motion prior and cancellation ----------------------------------------------------------------


def _offset(T, angle_deg, translation_m, seed=0):
    from conftest import perturbation

    return T @ perturbation(angle_deg, translation_m, seed)


def test_prior_near_the_truth_is_accepted(kitti_pipe, sim_pair):
    T = sim_pair["T_target_source"]
    res = kitti_pipe.register(sim_pair["source"], sim_pair["target"], prior=_offset(T, 0.5, 0.2))
    assert res.success and res.exit_stage == "prior" and res.prior == "accepted"
    assert res.stop_reason == "prior_accepted" and res.stages_run == 0
    assert [s.name for s in res.stages] == ["prior"] and res.stages[0].accepted
    assert res.stages[0].num_node_correspondences <= kitti_pipe.cfg.prior.num_correspondences
    m = evaluate(res.transform, T, "KITTI")
    assert m["rre_deg"] < 1.5 and m["rte_m"] < 0.5, m


@pytest.mark.numerics
def test_wrong_prior_falls_back_to_the_full_pipeline(kitti_pipe, sim_pair):
    T = sim_pair["T_target_source"]
    plain = kitti_pipe.register(sim_pair["source"], sim_pair["target"])
    res = kitti_pipe.register(sim_pair["source"], sim_pair["target"], prior=_offset(T, 20.0, 5.0))
    assert res.prior.startswith("rejected: ") and res.stages[0].name == "prior"
    assert not res.stages[0].accepted and res.exit_stage == plain.exit_stage
    np.testing.assert_array_equal(res.transform, plain.transform)  # the same global pipeline ran
    assert res.stages_run == plain.stages_run and "prior" in res.timings


def test_cancel_between_stages(kitti_pipe, sim_pair):
    from dipr_ros.core.errors import Cancelled

    class SetAfter:
        def __init__(self, n):
            self.calls, self.n = 0, n

        def is_set(self):
            self.calls += 1
            return self.calls > self.n

    with pytest.raises(Cancelled):
        kitti_pipe.register(sim_pair["source"], sim_pair["target"], cancel=SetAfter(0))
    late = SetAfter(2)  # passes the checks before the global stage, stops before a local one
    with pytest.raises(Cancelled):
        DiprPipeline("kitti", {"classifier.enabled": False}).register(
            sim_pair["source"], sim_pair["target"], cancel=late
        )
    assert late.calls == 3
    never = SetAfter(10**6)
    assert kitti_pipe.register(sim_pair["source"], sim_pair["target"], cancel=never).success
