"""dipr_ros.core.acceptance and the input bounds: no confident wrong pose, any coordinate frame,
clear errors for implausible clouds (each case with the text it must show)."""

import numpy as np
import pytest

from dipr_ros.core.acceptance import check, translational_constraint
from dipr_ros.core.config import AcceptanceConfig
from dipr_ros.core.diagnostics import WARN, diagnose
from dipr_ros.core.errors import InputError
from dipr_ros.core.evaluation import evaluate
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.io.pairs import read_pairs
from dipr_ros.sim import lidar_pair

from conftest import sample_rectangle
from data_paths import shared_dataset
from numerics import gamma


@pytest.fixture(scope="module")
def pipe():
    return DiprPipeline("kitti")


@pytest.fixture(scope="module")
def pair():
    return lidar_pair(seed=11, baseline=6.0, max_yaw_deg=40.0)


def _shift(offset):
    T = np.eye(4)
    T[:3, 3] = offset
    return T


@pytest.mark.slow
def test_a_right_result_reports_its_measures(pipe, pair):
    res = pipe.register(pair["source"], pair["target"])
    acc = res.acceptance
    assert res.success and acc is not None
    cfg = pipe.cfg.acceptance
    assert acc.sc_fraction >= cfg.min_sc_fraction and acc.overlap >= cfg.min_overlap
    assert acc.sc_score == res.stages[0].score and acc.sc_fraction < 1
    assert acc.constraint >= cfg.min_constraint and 0 < acc.inlier_ratio <= 1 and acc.residual < 1.2
    values = diagnose(res).values
    assert {"acceptance.sc_score", "acceptance.overlap", "acceptance.constraint"} <= set(values)


@pytest.mark.slow
@pytest.mark.parametrize("seeds", [(21, 99), (5, 77)])
def test_scans_of_two_streets_are_not_a_success(pipe, seeds):
    a = lidar_pair(seed=seeds[0], baseline=3.0)["target"]
    b = lidar_pair(seed=seeds[1], baseline=3.0)["target"]
    res = pipe.register(a, b)
    assert not res.success and res.exit_stage == "failed"
    assert "acceptance." in res.failure_reason or "inlier" in res.failure_reason
    np.testing.assert_array_equal(res.transform, np.eye(4))


@pytest.mark.slow
def test_random_clouds_are_not_a_success(pipe):
    rng = np.random.default_rng(3)
    a, b = (rng.uniform(-40, 40, (60000, 3)) * [1, 1, 0.15] for _ in range(2))
    assert not pipe.register(a, b).success


def _corridor(rng, n=120000, length=80.0, half_width=2.0, height=3.0):
    faces = [
        ((-length / 2, -half_width, 0), (length, 0, 0), (0, 2 * half_width, 0)),
        ((-length / 2, -half_width, height), (length, 0, 0), (0, 2 * half_width, 0)),
        ((-length / 2, -half_width, 0), (length, 0, 0), (0, 0, height)),
        ((-length / 2, half_width, 0), (length, 0, 0), (0, 0, height)),
    ]
    pts = np.concatenate([sample_rectangle(rng, *f, n // 4) for f in faces])
    return pts + rng.normal(scale=0.01, size=pts.shape)


def _tunnel(rng, n=120000, length=80.0, radius=4.0, floor=-2.5):
    x, phi = rng.uniform(-length / 2, length / 2, n), rng.uniform(0, 2 * np.pi, n)
    wall = np.c_[x, radius * np.cos(phi), radius * np.sin(phi)]
    half = np.sqrt(radius**2 - floor**2)
    road = sample_rectangle(rng, (-length / 2, -half, floor), (length, 0, 0), (0, 2 * half, 0), n // 3)
    pts = np.concatenate([wall[wall[:, 2] > floor], road])
    return pts + rng.normal(scale=0.01, size=pts.shape)


@pytest.mark.slow
@pytest.mark.parametrize("scene", [_corridor, _tunnel])
def test_corridor_and_tunnel_are_degenerate_along_their_axis(pipe, scene):
    """0.25 m apart along the axis: nothing fixes that translation, so no success."""
    rng = np.random.default_rng(0)
    target, source = scene(rng), scene(rng) - [0.25, 0.0, 0.0]
    res = pipe.register(source, target)
    assert not res.success
    assert res.failure_reason.startswith(
        "degenerate geometry: the overlap barely constrains translation along (1.00, "
    )
    assert abs(res.acceptance.weak_direction[0]) > 0.99


@pytest.mark.numerics
def test_translational_constraint():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(500, 3))
    ratio, _ = translational_constraint(n / np.linalg.norm(n, axis=1, keepdims=True))
    assert ratio > 0.7  # every direction
    planar = np.c_[np.zeros(300), rng.normal(size=(300, 2))]
    ratio, weak = translational_constraint(planar)
    # sum n n^T has an exactly zero row: eigh's backward error gamma(n^2) ||.|| leaves its eigenvalue
    # within gamma(9) of the largest
    assert ratio <= gamma(9, np.float64) and abs(weak[0]) > 0.999
    assert translational_constraint(np.zeros((2, 3))) == (0.0, (0.0, 0.0, 0.0))


def test_check_names_the_failed_measure():
    from dipr_ros.core.acceptance import Acceptance

    acc = Acceptance(
        inliers=50,
        inlier_ratio=0.05,
        sc_score=90.0,
        sc_fraction=0.045,
        sc_ratio=0.09,
        overlap=0.7,
        residual=0.3,
        constraint=0.4,
        weak_direction=(0.0, 0.0, 1.0),
    )
    off = dict(
        min_inlier_ratio=0.0, min_sc_fraction=0.0, min_sc_ratio=0.0, min_overlap=0.0, min_constraint=0.0
    )
    cfg = AcceptanceConfig(**{**off, "min_sc_fraction": 0.06, "min_overlap": 0.5})
    assert check(acc, cfg) == "SC score 90 (0.045 of the fine points) < acceptance.min_sc_fraction 0.06"
    assert check(acc, AcceptanceConfig(**{**off, "min_overlap": 0.8})).startswith(
        "overlap 0.700 of the aligned"
    )
    assert check(acc, AcceptanceConfig(**{**off, "min_inlier_ratio": 0.1})).startswith("inlier ratio 0.050")
    assert check(acc, AcceptanceConfig(**{**off, "min_sc_ratio": 0.1})) == (
        "SC score 90 (0.090 of the correspondences scored) < acceptance.min_sc_ratio 0.1"
    )
    assert check(acc, AcceptanceConfig(**off)) == ""


# -- coordinates, units, size -------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("offset", [0.0, 5e5, 4e6])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_georeferenced_coordinates(offset, dtype):
    s = read_pairs(shared_dataset("lidar_kitti00_f0_f1"))[0]
    o = np.array([offset, -0.7 * offset, 30.0])
    src = (s.source.astype(np.float64) + o).astype(dtype)
    tgt = (s.target.astype(np.float64) + o).astype(dtype)
    res = DiprPipeline("kitti").register(src, tgt)
    local = _shift(-o) @ res.transform @ _shift(o)  # back in the sensor frame
    m = evaluate(local, s.T_target_source, s.benchmark)
    assert res.success and m["rre_deg"] < 1.0 and m["rte_m"] < 0.5, m
    far32 = dtype == np.float32 and offset > 1e5
    assert bool(res.warnings) == far32
    if far32:
        assert "float32 coordinates up to" in res.warnings[0] and "pass float64" in res.warnings[0]
        assert diagnose(res).level == WARN


@pytest.mark.parametrize("cast", [np.float64, np.int64])
def test_millimetres_are_a_clear_input_error(pipe, cast):
    s = read_pairs(shared_dataset("lidar_kitti00_f0_f1"))[0]
    src, tgt = (s.source * 1000).astype(cast), (s.target * 1000).astype(cast)
    with pytest.raises(
        InputError,
        match=r"target: the cloud spans .* m, more than pipeline.max_extent "
        r"= 2000 m for preset 'kitti'; are the points in metres "
        r"\(millimetres\? divide by 1000\)\?",
    ):
        pipe.register(src, tgt)


def test_the_memory_bound_is_a_clear_input_error(pair):
    small = DiprPipeline("kitti", {"pipeline.max_memory_mb": 20.0})
    with pytest.raises(InputError, match=r"would need about \d+ MiB, more than pipeline.max_memory_mb = 20"):
        small.register(pair["source"], pair["target"])


def test_the_indoor_preset_refuses_a_street_scan(pair):
    with pytest.raises(InputError, match="more than pipeline.max_extent = 100 m for preset '3dmatch'"):
        DiprPipeline("3dmatch").register(pair["source"], pair["target"])


# -- real data: the presets' thresholds on pairs they were not tuned to refuse by luck -------------
def _fragments(name: str) -> list:
    import json

    path = shared_dataset("rgbd_real_fragments").parent / name
    return json.loads(path.read_text())["pairs"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "pair_id",
    [  # all four were accepted with the SC-fraction check (a small fragment's SC fraction is large)
        "tabletop_00_to_redkitchen_13",
        "tabletop_01_to_redkitchen_03",
        "tabletop_01_to_redkitchen_00",
        "tabletop_00_to_redkitchen_04",
    ],
)
def test_a_real_fragment_of_another_scene_is_not_a_success(pair_id):
    root = shared_dataset("rgbd_real_fragments").parent
    p = next(p for p in _fragments("negatives.json") if p["id"] == pair_id)
    res = DiprPipeline("3dmatch").register(np.load(root / p["source"]), np.load(root / p["target"]))
    assert not res.success and "acceptance." in res.failure_reason, res.failure_reason


@pytest.mark.slow
def test_a_real_fragment_pair_of_one_scene_is_accepted_and_right():
    root = shared_dataset("rgbd_real_fragments").parent
    p = next(p for p in _fragments("pairs.json") if p["id"] == "redkitchen_13_to_redkitchen_12")
    src, tgt = np.load(root / p["source"]), np.load(root / p["target"])
    res = DiprPipeline("3dmatch").register(src, tgt)
    assert res.success, res.failure_reason
    m = evaluate(
        res.transform, np.array(p["T_target_source"]), "3DMatch", src.astype(float), tgt.astype(float)
    )
    assert m["success"]


@pytest.mark.slow
def test_a_real_pair_15_m_apart_is_accepted_and_right():
    # the SC fraction fell below its threshold at this separation; the SC ratio holds (issue 23)
    from dipr_ros.core.geometry import relative_rotation_error, relative_translation_error
    from dipr_ros.sim.real_variants import real_sequence

    bag = shared_dataset("lidar_kitti00_f0_f1").parents[1] / "rosbag_kitti_raw22"
    if not bag.is_dir():
        pytest.skip(f"real data not available: {bag}")
    seq = real_sequence(bag, "full")
    T = seq.T_target_source(3, 21)
    assert np.linalg.norm(T[:3, 3]) > 14.0
    res = DiprPipeline("kitti").register(seq.points[21], seq.points[3])
    assert res.success, res.failure_reason
    assert (
        relative_rotation_error(res.transform, T) < 5.0 and relative_translation_error(res.transform, T) < 2.0
    )
