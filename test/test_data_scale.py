"""dipr_ros.core.data_scale: the point spacing, the scale it asks, the scaled configuration; and
ScanOdometry taking its lengths from the first scan (sparse keyframe clouds scaled, dense scans not)."""

from __future__ import annotations

import dataclasses
import typing

import numpy as np
import pytest

from dipr_ros.core import data_scale
from dipr_ros.core.config import DiprConfig, load_config
from dipr_ros.core.odometry import ScanOdometry
from dipr_ros.core.pipeline import DiprPipeline

from numerics import PHYSICAL_TOLERANCE


def _grid(step: float, n: int = 40) -> np.ndarray:
    """A flat square grid of n x n points `step` m apart (N, 3)."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return np.stack([i.ravel() * step, j.ravel() * step, np.zeros(n * n)], axis=1)


def test_point_spacing_of_a_grid_is_its_step():
    assert data_scale.point_spacing(_grid(0.5)) == pytest.approx(0.5, rel=PHYSICAL_TOLERANCE)
    assert data_scale.point_spacing(_grid(2.0)) == pytest.approx(2.0, rel=PHYSICAL_TOLERANCE)
    pts = _grid(1.0)
    pts[::7] = np.nan  # invalid points are left out
    assert data_scale.point_spacing(pts) == pytest.approx(1.0, rel=PHYSICAL_TOLERANCE)
    assert data_scale.point_spacing(np.zeros((1, 3))) == 0.0


def test_length_scale_only_grows_for_sparse_clouds():
    assert data_scale.length_scale(_grid(0.05), 0.3, 0.5) == 1.0  # dense: the fixed lengths
    assert data_scale.length_scale(_grid(1.2), 0.3, 0.5) == pytest.approx(2.0, rel=PHYSICAL_TOLERANCE)
    assert data_scale.length_scale(_grid(1.2), 0.3, 0.0) == 1.0  # off


def test_scaled_multiplies_the_resolution_lengths_only():
    cfg = load_config("kitti")
    big = data_scale.scaled(cfg, 2.0)
    assert data_scale.scaled(cfg, 1.0) is cfg
    assert big.pyramid.voxel_size == 2 * cfg.pyramid.voxel_size
    assert big.matcher.fpfh.feature_radius == 2 * cfg.matcher.fpfh.feature_radius
    assert big.refined_nodes.eps == [2 * e for e in cfg.refined_nodes.eps]
    assert big.odometry.local_map.voxel_size == 2 * cfg.odometry.local_map.voxel_size
    # lengths of the motion and the sensor, counts and ratios stay
    assert big.odometry.keyframe_distance == cfg.odometry.keyframe_distance
    assert big.odometry.local_map.max_range == cfg.odometry.local_map.max_range
    assert big.pipeline.max_extent == cfg.pipeline.max_extent
    assert big.classifier.global_threshold == cfg.classifier.global_threshold
    assert big.acceptance.min_overlap == cfg.acceptance.min_overlap
    assert cfg.pyramid.voxel_size == DiprConfig().pyramid.voxel_size  # the original is untouched


def _fields(cls, prefix=""):
    """(dotted key, field) of every setting of config dataclass `cls`."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _fields(hints[f.name], f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}", f


def test_every_length_is_marked_resolution_or_named_here():
    """A new length (doc says "(m)") must say whether it scales with the data."""
    not_resolution = {  # lengths of the motion, the sensor's range, the scene's size
        "odometry.keyframe_distance",
        "odometry.local_map.max_range",
        "pipeline.max_extent",
    }
    for key, f in _fields(DiprConfig):
        if "(m)" in f.metadata.get("doc", "") and key not in not_resolution:
            assert f.metadata.get("resolution"), f"{key}: a length: mark it resolution=True or name it here"


def _sparse_scans(step: float):
    """Two scans of a 16 m box room, its walls sampled on grids `step` m apart, the second moved
    0.3 m along x."""
    u = np.arange(-8.0, 8.0, step)
    a, b = (g.ravel() for g in np.meshgrid(u, u, indexing="ij"))
    faces = [np.insert(np.stack([a, b], 1), axis, side, axis=1) for axis in range(3) for side in (-8.0, 8.0)]
    room = np.concatenate(faces)
    return room, room - [0.3, 0.0, 0.0]


def test_odometry_takes_its_scale_from_the_first_scan():
    odo = ScanOdometry(DiprPipeline("kitti"))
    dense, _ = _sparse_scans(0.2)
    odo.step(dense, stamp=0.0)
    assert odo.scale == 1.0 and odo.pipeline is odo._base_pipeline
    sparse, moved = _sparse_scans(1.5)
    odo.reset()
    odo.step(sparse, stamp=0.0)
    assert odo.scale == pytest.approx(0.5 * 1.5 / 0.3, rel=PHYSICAL_TOLERANCE)
    assert odo.pipeline.cfg.pyramid.voxel_size == pytest.approx(0.3 * odo.scale, rel=PHYSICAL_TOLERANCE)
    assert odo.config.local_map.voxel_size == pytest.approx(0.6 * odo.scale, rel=PHYSICAL_TOLERANCE)
    upd = odo.step(moved, stamp=0.1)
    assert upd.scan.key == odo.pipeline.key  # prepared with the scaled lengths
    odo.reset()  # the next first scan decides again
    assert odo.scale == 1.0 and odo.pipeline is odo._base_pipeline
