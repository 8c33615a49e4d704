"""Every integer of the configuration within its real range (dipr_ros.core.config): seeds in
[0, 2^63), no integer beyond int64 (numpy / torch), counts that can be met."""

from __future__ import annotations

import dataclasses
import typing

import pytest

from dipr_ros.core.config import INT64_MAX, DiprConfig, load_config
from dipr_ros.core.errors import ConfigError


def _int_fields(cls=DiprConfig, prefix=""):
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _int_fields(hints[f.name], prefix + f.name + ".")
        elif hints[f.name] is int:
            yield prefix + f.name, f.metadata


def test_seed_range():
    assert load_config("kitti", {"pipeline.seed": INT64_MAX}).pipeline.seed == 2**63 - 1
    with pytest.raises(ConfigError) as err:
        load_config("kitti", {"pipeline.seed": 2**63})
    assert str(err.value) == (
        "pipeline.seed: 9223372036854775808 is out of range, expected <= 9223372036854775807"
    )
    with pytest.raises(ConfigError, match=r"pipeline.seed: -1 is out of range, expected >= 0"):
        load_config("kitti", {"pipeline.seed": -1})


@pytest.mark.parametrize("key, meta", list(_int_fields()))
def test_no_integer_beyond_int64(key, meta):
    hi = meta["hi"] if meta["hi"] is not None else INT64_MAX
    with pytest.raises(ConfigError, match=f"{key}: {hi + 1} is out of range, expected <= {hi}$"):
        load_config("kitti", {key: hi + 1})
    assert hi <= INT64_MAX


@pytest.mark.parametrize(
    "key, value", [("lgr.min_local_correspondences", 8193), ("refined_nodes.min_nodes", 4097)]
)
def test_counts_that_could_never_be_met(key, value):
    with pytest.raises(ConfigError, match=f"{key}: {value} is out of range, expected <= {value - 1}$"):
        load_config("kitti", {key: value})


@pytest.mark.slow
def test_largest_seed_registers():
    from dipr_ros.core.pipeline import DiprPipeline
    from dipr_ros.sim import lidar_pair

    p = lidar_pair(seed=3, baseline=5.0, max_yaw_deg=30.0)
    res = DiprPipeline("kitti", {"pipeline.seed": INT64_MAX}).register(p["source"], p["target"])
    assert res.success


def test_training_seed_range():
    from dipr_ros.network.train import TrainConfig

    with pytest.raises(ConfigError, match="seed: 9223372036854775808 is out of range"):
        TrainConfig.from_dict({"seed": 2**63})
