"""dipr_ros.app.settings as the one source of register_node's parameters: the README table and
config/register_node.yaml agree with it, `register_node --help` prints it without torch, and the
parameters added for REP 105, stamps and shutdown are validated with a reason."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys

import pytest
import yaml

from dipr_ros.app import settings
from dipr_ros.core.config import DiprConfig, config_field
from dipr_ros.core.config_fields import field_default
from dipr_ros.core.diagnostics import LATE_STAGE_WARN, MIN_INLIERS_WARN
from dipr_ros.io.sync import SYNC_BUFFER, SYNC_SLOP_S

from data_paths import REPO

NOT_OURS = {"use_sim_time"}  # declared by rclpy itself


def _normalise(name: str, value):
    """A value as the node sees it (empty strings in a string list are ignored)."""
    if settings.BY_NAME[name].item_type is str and isinstance(value, list):
        return [v for v in value if v]
    return value


def _readme_table() -> dict:
    """name -> default of the README's register_node parameter table."""
    text = (REPO / "README.md").read_text()
    start = text.index("| parameter | default | meaning |")
    rows = {}
    for line in text[start:].splitlines()[2:]:
        if not line.startswith("|"):
            break
        names, defaults = line.split("|")[1:3]
        names = re.findall(r"`([^`]+)`", names)
        values = re.findall(r"`([^`]*)`", defaults)
        assert len(names) == len(values), line
        for n, v in zip(names, values):
            assert n not in rows, f"{n} twice in the README table"
            rows[n] = yaml.safe_load(v) if v != '""' else ""
    return rows


def test_readme_table_agrees_with_the_parameter_table():
    rows = _readme_table()
    assert set(rows) == set(settings.BY_NAME), set(rows) ^ set(settings.BY_NAME)
    for name, value in rows.items():
        assert value == settings.DEFAULTS[name], (name, value, settings.DEFAULTS[name])


def test_params_file_agrees_with_the_parameter_table():
    doc = yaml.safe_load((REPO / "config" / "register_node.yaml").read_text())
    values = doc["/**"]["ros__parameters"]
    assert set(values) - NOT_OURS == set(settings.BY_NAME), set(values) ^ set(settings.BY_NAME)
    for name in settings.BY_NAME:
        assert _normalise(name, values[name]) == settings.DEFAULTS[name], name
        p = settings.BY_NAME[name]
        if isinstance(p.default, float):  # rcl rejects an integer for a double parameter
            assert isinstance(values[name], float), f"{name}: write {values[name]} with a '.'"


def test_help_does_not_import_torch():
    code = (
        "import sys; from dipr_ros.ros.node_main import main; rc = main(['register_node', "
        "'--help']); print('torch' in sys.modules, rc)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.rstrip().endswith("False 0"), proc.stdout[-300:]
    for p in settings.PARAMS:
        assert f"  {p.name} = " in proc.stdout, p.name


@pytest.mark.parametrize(
    "name,value,words",
    [
        ("base_to_sensor", [0.0, 0.0, 1.0], "3 values given, expected 6 values"),
        ("base_to_sensor", ["0", "0", "1", "0", "0", "0"], "expected a list of numbers"),
        ("tf_timeout", -1.0, "out of range"),
        ("max_stamp_gap", "1", "expected a number"),
        ("shutdown_timeout", 0.0, "out of range [0.1, 600.0]"),
    ],
)
def test_new_parameters_rejected_with_a_reason(name, value, words):
    assert words in settings.check_value(name, value)


def test_base_frame_must_differ_from_odom_frame():
    values = dict(settings.DEFAULTS, base_frame="odom")
    assert "base_frame: 'odom' is also odom_frame" in settings.validate(values)
    assert (
        settings.validate(
            dict(settings.DEFAULTS, base_frame="base_link", base_to_sensor=[0.5, 0, 1.8, 0, 0, 0])
        )
        == ""
    )


def test_parameters_of_config_fields_have_their_default_range_and_choices():
    """The node's parameters that set a config value take it from the config (one source)."""
    mirrored = {p.name: p for p in settings.PARAMS if p.config}
    assert {
        "matcher",
        "device",
        "refine",
        "classifier_enabled",
        "threads",
        "keyframe_policy",
        "keyframe_distance",
        "keyframe_angle_deg",
    } <= set(mirrored)
    for p in mirrored.values():
        f = config_field(p.config)
        assert p.default == field_default(f) and type(p.default) is type(field_default(f)), p.name
        assert (p.lo, p.hi, p.choices) == (f.metadata["lo"], f.metadata["hi"], f.metadata["choices"]), p.name
    assert settings.DEFAULTS["preset"] == DiprConfig().name
    iterations = config_field("pipeline.max_local_iterations").metadata
    assert settings.BY_NAME["max_local_iterations"].hi == iterations["hi"]
    assert (settings.DEFAULTS["sync_slop"], settings.DEFAULTS["sync_buffer"]) == (SYNC_SLOP_S, SYNC_BUFFER)
    assert (settings.DEFAULTS["min_inliers_warn"], settings.DEFAULTS["late_stage_warn"]) == (
        MIN_INLIERS_WARN,
        LATE_STAGE_WARN,
    )


def test_replay_defaults_are_the_nodes():
    """dipr_replay's options (and its command line) default to register_node's parameters."""
    from dipr_ros.tools.replay.cli import build_parser
    from dipr_ros.tools.replay.options import ReplayOptions

    opts = {f.name: f.default for f in dataclasses.fields(ReplayOptions)}
    shared = set(opts) & set(settings.DEFAULTS) - {"overrides"}  # replay: a dict from --set and switches
    assert {
        "keyframe_policy",
        "keyframe_distance",
        "keyframe_angle_deg",
        "sync_slop",
        "pair_policy",
        "sync_buffer",
        "odom_frame",
        "sensor_frame",
        "min_inliers_warn",
        "late_stage_warn",
        "prefetch",
        "mode",
        "preset",
    } <= shared
    for name in shared:
        assert opts[name] == settings.DEFAULTS[name], name
    args = vars(build_parser().parse_args(["bag", "--topic", "/points"]))
    for name in shared - {"prefetch"}:
        assert args[name] == settings.DEFAULTS[name], name


# -- parameters ----------------------------------------------------------------------------------
def test_parameter_table_covers_the_issue_list():
    required = {
        "mode",
        "preset",
        "matcher",
        "device",
        "max_local_iterations",
        "classifier_enabled",
        "refine",
        "queue_size",
        "sync_slop",
        "pair_policy",
        "keyframe_policy",
        "keyframe_distance",
        "keyframe_angle_deg",
        "odom_frame",
        "path_max_length",
        "publish_tf",
    }
    assert required <= set(settings.BY_NAME)
    for p in settings.PARAMS:
        assert p.description and settings.check_value(p.name, p.default) == "", p.name
    assert {p.name for p in settings.PARAMS if p.read_only} >= {
        "mode",
        "preset",
        "matcher",
        "device",
        "queue_size",
    }


@pytest.mark.parametrize(
    "name,value,words",
    [
        ("mode", "bogus", "is not one of ['consecutive', 'pair']"),
        ("keyframe_policy", "sometimes", "keyframe_policy: 'sometimes' is not one of"),
        ("pair_policy", "nearest", "pair_policy"),
        ("refine", "gicp", "refine"),
        ("device", "tpu", "device"),
        ("queue_size", 0, "out of range"),
        ("keyframe_distance", -1.0, "out of range"),
        ("keyframe_angle_deg", 200.0, "out of range"),
        ("sync_slop", float("nan"), "expected a number"),
        ("path_max_length", 1.5, "expected an integer"),
        ("publish_tf", 1, "expected true/false"),
        ("odom_frame", "  ", "must not be empty"),
        ("preset", "kitty", "neither one of"),
        ("overrides", ["a=1", 2], "list of strings"),
    ],
)
def test_check_value_rejects_with_a_reason(name, value, words):
    assert words in settings.check_value(name, value)


def test_validate_builds_the_pipeline_for_cross_field_rules():
    from dipr_ros.core.pipeline import DiprPipeline

    values = dict(settings.DEFAULTS)
    assert settings.validate(values, DiprPipeline) == ""
    bad = dict(values, max_local_iterations=6)  # the kitti preset lists thresholds for 4 stages
    assert "max_local_iterations = 6" in settings.validate(bad, DiprPipeline)
    assert "unknown key" in settings.validate(dict(values, overrides=["lgr.bogus=1"]), DiprPipeline)
    assert "KEY=VALUE" in settings.validate(dict(values, overrides=["novalue"]), DiprPipeline)
    assert (
        "no CUDA" in settings.validate(dict(values, device="cuda"), DiprPipeline)
        or __import__("torch").cuda.is_available()
    )
    ov = settings.pipeline_overrides(
        dict(
            values,
            max_local_iterations=0,
            classifier_enabled=False,
            refine="icp",
            overrides=["", "lgr.topk=3"],
        )
    )
    assert ov == {
        "matcher.name": "fpfh",
        "pipeline.max_local_iterations": 0,
        "classifier.enabled": False,
        "pipeline.refine": "icp",
        "pipeline.device": "cpu",
        "pipeline.threads": 1,
        "lgr.topk": 3,
    }
    assert "pipeline.max_local_iterations" not in settings.pipeline_overrides(values)


# -- the console script ----------------------------------------------------------------------------
def test_help_and_bad_arguments(capsys):
    from dipr_ros.ros.node_main import main

    assert main(["register_node", "--help"]) == 0
    text = capsys.readouterr().out
    assert "usage: register_node" in text and "keyframe_policy" in text and "--params-file" in text
    assert main(["register_node", "--bogus"]) == 2
    assert "unexpected arguments" in capsys.readouterr().err
