"""dipr_ros.tools.pipeline_args: every command line that registers declares the same pipeline
switches, with the choices, ranges and defaults of the config fields they set."""

import pytest

from dipr_ros.core.config import config_field
from dipr_ros.core.config_fields import field_default
from dipr_ros.tools import demo, train
from dipr_ros.tools import eval as dipr_eval
from dipr_ros.tools.pipeline_args import overrides_from_args
from dipr_ros.tools.replay import cli as replay_cli

PARSERS = {
    "dipr_eval": dipr_eval.build_parser,
    "dipr_replay": replay_cli.build_parser,
    "dipr_demo": demo.build_parser,
}
SWITCHES = {"--matcher": "matcher.name", "--refine": "pipeline.refine", "--device": "pipeline.device"}


def _actions(parser) -> dict:
    return {opt: a for a in parser._actions for opt in a.option_strings}


@pytest.mark.parametrize("tool", PARSERS)
def test_every_tool_has_the_pipeline_switches_of_the_config(tool):
    actions = _actions(PARSERS[tool]())
    for flag in (
        "--matcher",
        "--weights",
        "--max-iterations",
        "--no-classifier",
        "--refine",
        "--device",
        "--threads",
        "--set",
    ):
        assert flag in actions, (tool, flag)
    for flag, key in SWITCHES.items():
        assert tuple(actions[flag].choices) == tuple(config_field(key).metadata["choices"]), (tool, flag)
        assert actions[flag].default is None  # unset: the preset's value
    if tool != "dipr_eval":  # dipr_eval picks the preset by each pair's benchmark
        assert actions["--preset"].default == field_default(config_field("name"))


def test_train_device_choices_are_the_configs():
    actions = _actions(train.build_parser())
    assert tuple(actions["--device"].choices) == tuple(config_field("pipeline.device").metadata["choices"])
    assert actions["--device"].default == field_default(config_field("pipeline.device"))


def test_switches_become_dotted_overrides():
    args = dipr_eval.build_parser().parse_args(
        [
            "x.json",
            "--matcher",
            "learned",
            "--weights",
            "w.pt",
            "--max-iterations",
            "3",
            "--no-classifier",
            "--node-selection",
            "random",
            "--refine",
            "icp",
            "--device",
            "cpu",
            "--threads",
            "2",
            "--set",
            "lgr.topk=4",
        ]
    )
    assert overrides_from_args(args) == {
        "matcher.name": "learned",
        "pipeline.max_local_iterations": 3,
        "classifier.enabled": False,
        "refined_nodes.method": "random",
        "pipeline.refine": "icp",
        "pipeline.device": "cpu",
        "lgr.topk": 4,
        "matcher.weights": "w.pt",
        "pipeline.threads": 2,
    }
