"""dipr_ros.core.config: presets, dotted overrides, validation errors that name the key."""

import dataclasses
import json
import re
from pathlib import Path

import pytest
import yaml

from dipr_ros.core.config import (
    PRESETS,
    ClassifierConfig,
    DiprConfig,
    LGRConfig,
    from_dict,
    load_config,
    preset_path,
)
from dipr_ros.core.errors import ConfigError, DiprError
from dipr_ros.core.evaluation import preset_for_benchmark


def _raises_naming(key, *args, **kwargs):
    """load_config(*args, **kwargs) raises ConfigError whose message names `key`."""
    with pytest.raises(ConfigError) as info:
        load_config(*args, **kwargs)
    assert key in str(info.value), f"{key!r} not named in: {info.value}"
    return str(info.value)


# ---------------------------------------------------------------------------------------------
# presets


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_loads_and_validates(name):
    cfg = load_config(name)
    assert isinstance(cfg, DiprConfig)
    assert cfg.name == name
    assert cfg.validate() is cfg


@pytest.mark.parametrize("name", PRESETS)
def test_preset_values_are_the_reference_values(name):
    """Every value of every preset, as it loads, equals the recorded reference exactly
    (data/preset_values.json): a change of a default or of a preset file shows up here."""
    reference = json.loads((Path(__file__).parent / "data" / "preset_values.json").read_text())
    # as JSON text: 10 and 10.0 differ there
    assert json.dumps(load_config(name).to_dict(), sort_keys=True) == json.dumps(
        reference[name], sort_keys=True
    )


def test_the_defaults_are_the_kitti_preset():
    assert DiprConfig() == load_config("kitti")
    assert set(yaml.safe_load(preset_path("kitti").read_text())) <= {"name", "benchmark"}


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v})
    return out


@pytest.mark.parametrize("name, base", [("kitti", None), ("3dmatch", None), ("3dlomatch", "3dmatch")])
def test_preset_files_hold_only_what_differs_from_their_base(name, base):
    raw = yaml.safe_load(preset_path(name).read_text())
    assert raw.pop("base", None) == base
    under = _flat((load_config(base) if base else DiprConfig()).to_dict())
    same = [k for k, v in _flat(raw).items() if k not in ("name", "benchmark") and under[k] == v]
    assert same == [], f"{name}.yaml repeats its base's values: {same}"


def test_a_preset_file_overlays_its_base(tmp_path):
    (tmp_path / "mine.yaml").write_text("base: 3dlomatch\nname: mine\nlgr:\n  topk: 5\n")
    (tmp_path / "child.yaml").write_text("base: mine.yaml\nrefined_nodes:\n  min_pts: 2\n")
    cfg = load_config(tmp_path / "child.yaml")
    expected = load_config("3dlomatch", {"name": "mine", "lgr.topk": 5, "refined_nodes.min_pts": 2})
    assert cfg == expected


def test_a_base_chain_that_loops_is_an_error(tmp_path):
    (tmp_path / "a.yaml").write_text("base: b.yaml\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\n")
    _raises_naming("loops", tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("base: 3\n")
    _raises_naming("base", tmp_path / "c.yaml")


@pytest.mark.parametrize("name", PRESETS)
def test_preset_is_self_consistent(name):
    cfg = load_config(name)
    p = cfg.pyramid
    assert len(p.neighbor_limits) == p.num_levels
    assert len(cfg.refined_nodes.eps) >= cfg.pipeline.max_local_iterations
    assert len(cfg.classifier.local_thresholds) >= cfg.pipeline.max_local_iterations
    assert cfg.benchmark == {"kitti": "KITTI", "3dmatch": "3DMatch", "3dlomatch": "3DLoMatch"}[name]
    assert preset_for_benchmark(cfg.benchmark) == name


def test_indoor_and_outdoor_presets_differ_in_scale():
    kitti, indoor = load_config("kitti"), load_config("3dmatch")
    assert kitti.pyramid.voxel_size > 5 * indoor.pyramid.voxel_size
    assert kitti.pyramid.num_levels == indoor.pyramid.num_levels + 1


def test_unknown_preset_name():
    msg = _raises_naming("nope", "nope")
    assert "kitti" in msg


def test_config_error_is_value_error():
    with pytest.raises(ValueError):
        load_config("kitti", {"lgr.topk": 0})
    with pytest.raises(DiprError):
        load_config("kitti", {"lgr.topk": 0})


# ---------------------------------------------------------------------------------------------
# overrides


def test_dotted_overrides():
    cfg = load_config(
        "kitti", {"pipeline.max_local_iterations": 0, "lgr.topk": 4, "matcher.fpfh.feature_radius": 3.5}
    )
    assert cfg.pipeline.max_local_iterations == 0
    assert cfg.lgr.topk == 4
    assert cfg.matcher.fpfh.feature_radius == 3.5
    base = load_config("kitti")
    # everything else untouched
    assert cfg.lgr.acceptance_radius == base.lgr.acceptance_radius
    assert cfg.matcher.fpfh.normal_radius == base.matcher.fpfh.normal_radius


def test_nested_overrides_merge_not_replace():
    base = load_config("3dmatch")
    cfg = load_config("3dmatch", {"classifier": {"global_threshold": 123}})
    assert cfg.classifier.global_threshold == 123.0
    assert cfg.classifier.local_thresholds == base.classifier.local_thresholds
    assert cfg.classifier.sc_distance == base.classifier.sc_distance


def test_int_given_for_float_is_converted():
    cfg = load_config("kitti", {"pyramid.voxel_size": 1})
    assert isinstance(cfg.pyramid.voxel_size, float) and cfg.pyramid.voxel_size == 1.0


def test_override_to_a_different_level_count():
    cfg = load_config("kitti", {"pyramid.num_levels": 5, "pyramid.neighbor_limits": [10, 20, 30, 40, 50]})
    assert cfg.pyramid.num_levels == 5 and cfg.pyramid.neighbor_limits == [10, 20, 30, 40, 50]


# ---------------------------------------------------------------------------------------------
# errors that name the key


@pytest.mark.parametrize(
    "override, key",
    [
        ({"lgr.topkk": 3}, "lgr.topkk"),
        ({"matcher.fpfh.radius": 1.0}, "matcher.fpfh.radius"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_unknown_keys(override, key):
    msg = _raises_naming(key, "kitti", override)
    assert f"'{key}'" in msg


def test_unknown_key_in_plain_dict():
    data = load_config("kitti").to_dict()
    data["refined_nodes"]["epsilon"] = [1.0]
    _raises_naming("refined_nodes.epsilon", data)


@pytest.mark.parametrize(
    "override, key",
    [
        ({"pyramid.voxel_size": -0.1}, "pyramid.voxel_size"),
        ({"pyramid.voxel_size": 0.0}, "pyramid.voxel_size"),  # open lower bound
        ({"lgr.topk": 0}, "lgr.topk"),
        ({"lgr.topk": 17}, "lgr.topk"),
        ({"lgr.score_threshold": 1.5}, "lgr.score_threshold"),
        ({"pyramid.num_levels": 2}, "pyramid.num_levels"),
        ({"classifier.max_correspondences": 5}, "classifier.max_correspondences"),
        ({"refined_nodes.augment_growth": 1.0}, "refined_nodes.augment_growth"),
        ({"pipeline.seed": -1}, "pipeline.seed"),
    ],
)
def test_out_of_range(override, key):
    msg = _raises_naming(key, "kitti", override)
    assert "range" in msg


@pytest.mark.parametrize(
    "override, key",
    [
        ({"lgr.topk": "2"}, "lgr.topk"),
        ({"lgr.topk": True}, "lgr.topk"),
        ({"lgr.topk": 2.0}, "lgr.topk"),
        ({"pyramid.voxel_size": "0.3"}, "pyramid.voxel_size"),
        ({"pyramid.voxel_size": False}, "pyramid.voxel_size"),
        ({"pyramid.voxel_size": float("nan")}, "pyramid.voxel_size"),
        ({"pyramid.voxel_size": float("inf")}, "pyramid.voxel_size"),
        ({"classifier.enabled": 1}, "classifier.enabled"),
        ({"classifier.enabled": "yes"}, "classifier.enabled"),
        ({"matcher.name": 3}, "matcher.name"),
        ({"refined_nodes.eps": 0.5}, "refined_nodes.eps"),
        ({"lgr": 5}, "lgr"),
    ],
)
def test_wrong_types(override, key):
    _raises_naming(key, "kitti", override)


@pytest.mark.parametrize(
    "override, key",
    [
        ({"classifier.metric": "foo"}, "classifier.metric"),
        ({"refined_nodes.method": "kmeans"}, "refined_nodes.method"),
        ({"pipeline.device": "tpu"}, "pipeline.device"),
        ({"benchmark": "ETH"}, "benchmark"),
    ],
)
def test_bad_choices(override, key):
    msg = _raises_naming(key, "kitti", override)
    assert "not one of" in msg


def test_cross_field_neighbor_limits_vs_levels():
    msg = _raises_naming(
        "pyramid.neighbor_limits", "kitti", {"pyramid.num_levels": 5, "pyramid.neighbor_limits": [30] * 6}
    )
    assert "5" in msg
    _raises_naming(
        "pyramid.neighbor_limits", "kitti", {"pyramid.num_levels": 5, "pyramid.neighbor_limits": [30] * 4}
    )


def test_cross_field_neighbor_limits_positive_ints():
    for limits in ([65, 63, 0, 74, 69, 58], [65, 63, 70.5, 74, 69, 58], [65, 63, -1, 74, 69, 58]):
        msg = _raises_naming(
            "pyramid.neighbor_limits", "kitti", {"pyramid.num_levels": 6, "pyramid.neighbor_limits": limits}
        )
        assert "positive" in msg


def test_cross_field_neighbor_limits_rejects_bools():
    _raises_naming(
        "pyramid.neighbor_limits",
        "kitti",
        {"pyramid.num_levels": 6, "pyramid.neighbor_limits": [65, 63, True, 74, 69, 58]},
    )


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_cross_field_eps_rejects_non_finite(bad):
    _raises_naming("refined_nodes.eps", "kitti", {"refined_nodes.eps": [bad] * 8})


def test_cross_field_eps_shorter_than_iterations():
    msg = _raises_naming(
        "refined_nodes.eps",
        "kitti",
        {
            "pipeline.max_local_iterations": 4,
            "refined_nodes.eps": [1.0, 2.0],
            "classifier.local_thresholds": [1, 2, 3, 4],
        },
    )
    assert "4" in msg


def test_cross_field_local_thresholds_shorter_than_iterations():
    _raises_naming(
        "classifier.local_thresholds",
        "kitti",
        {
            "pipeline.max_local_iterations": 3,
            "refined_nodes.eps": [1.0, 1.0, 1.0],
            "classifier.local_thresholds": [1.0, 2.0],
        },
    )


def test_cross_field_eps_positive():
    msg = _raises_naming("refined_nodes.eps", "kitti", {"refined_nodes.eps": [3.0, -1.0] + [3.0] * 6})
    assert "positive" in msg


def test_cross_field_fine_level_below_last():
    levels = {"pyramid.num_levels": 6, "pyramid.neighbor_limits": [30] * 6}
    _raises_naming("pyramid.fine_level", "kitti", {**levels, "pyramid.fine_level": 5})
    assert load_config("kitti", {**levels, "pyramid.fine_level": 4}).pyramid.fine_level == 4


def test_cross_field_normal_level_within_pyramid():
    levels = {"pyramid.num_levels": 5, "pyramid.neighbor_limits": [30] * 5}
    _raises_naming("matcher.fpfh.normal_level", "3dmatch", {**levels, "matcher.fpfh.normal_level": 5})


def test_zero_local_iterations_allows_empty_lists():
    cfg = load_config(
        "kitti",
        {"pipeline.max_local_iterations": 0, "refined_nodes.eps": [], "classifier.local_thresholds": []},
    )
    assert cfg.refined_nodes.eps == []


# ---------------------------------------------------------------------------------------------
# round trips and other sources


@pytest.mark.parametrize("name", PRESETS)
def test_to_dict_round_trip(name):
    cfg = load_config(name)
    d = cfg.to_dict()
    again = load_config(d)
    assert again == cfg
    assert again.to_dict() == d
    assert load_config(cfg) == cfg
    # the dict is plain (YAML-serialisable) and survives a YAML round trip
    assert load_config(yaml.safe_load(yaml.safe_dump(d))) == cfg


def test_yaml_path_and_partial_dict(tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text("name: custom\nlgr:\n  topk: 5\n")
    cfg = load_config(p)
    assert cfg.name == "custom" and cfg.lgr.topk == 5
    # unspecified fields take the dataclass defaults
    assert cfg.lgr.acceptance_radius == LGRConfig().acceptance_radius
    assert cfg.classifier == ClassifierConfig()


def test_bad_yaml_file_names_the_file(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("lgr: [unclosed\n")
    with pytest.raises(ConfigError, match=re.escape(str(p))):
        load_config(p)
    q = tmp_path / "list.yaml"
    q.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(q)
    with pytest.raises(ConfigError):
        load_config(tmp_path / "missing.yaml")


def test_config_dir_env_takes_precedence(tmp_path, monkeypatch):
    data = load_config("kitti").to_dict()
    data["lgr"]["topk"] = 7
    (tmp_path / "kitti.yaml").write_text(yaml.safe_dump(data))
    monkeypatch.setenv("DIPR_CONFIG_DIR", str(tmp_path))
    assert load_config("kitti").lgr.topk == 7


def test_from_dict_defaults_and_types():
    c = from_dict(LGRConfig, {"topk": 3, "acceptance_radius": 1})
    assert c == dataclasses.replace(LGRConfig(), topk=3, acceptance_radius=1.0)
    with pytest.raises(ConfigError, match="x.topk"):
        from_dict(LGRConfig, {"topk": -1}, prefix="x.")


def test_a_value_given_to_a_section_names_its_keys_and_choices():
    with pytest.raises(ConfigError) as err:
        load_config("kitti", overrides={"matcher": "learnd"})
    msg = str(err.value)
    assert msg.startswith("matcher: is a section, not a value (got str 'learnd')")
    assert "matcher.name is one of ['fpfh', 'learned']" in msg and "matcher.fpfh" in msg
