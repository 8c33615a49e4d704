"""dipr_ros.core.overrides: KEY=VALUE items with YAML values and the shared pipeline switches;
every error one line that quotes the item."""

from __future__ import annotations

import pytest

from dipr_ros.core.errors import ConfigError
from dipr_ros.core.overrides import overrides_from_switches, parse_override, parse_overrides
from dipr_ros.tools import eval as dipr_eval


def test_items_and_switches():
    assert parse_overrides(
        [
            "lgr.topk=3",
            "classifier.enabled=false",
            "refined_nodes.eps=[1, 2]",
            " pipeline.refine = icp",
            "lgr.topk=4",
        ]
    ) == {"lgr.topk": 4, "classifier.enabled": False, "refined_nodes.eps": [1, 2], "pipeline.refine": "icp"}
    assert overrides_from_switches("fpfh", 0, True, "random", "icp", "cpu", ["lgr.topk=1"]) == {
        "matcher.name": "fpfh",
        "pipeline.max_local_iterations": 0,
        "classifier.enabled": False,
        "refined_nodes.method": "random",
        "pipeline.refine": "icp",
        "pipeline.device": "cpu",
        "lgr.topk": 1,
    }
    assert dipr_eval.ablation_overrides is overrides_from_switches  # the former name


@pytest.mark.parametrize(
    "item, source, message",
    [
        (
            "lgr.topk=[1",
            "--set",
            "--set 'lgr.topk=[1': the value '[1' is not valid YAML (while parsing a flow sequence, "
            "expected ',' or ']', but got '<stream end>'); expected KEY=VALUE with a YAML value, "
            "e.g. lgr.topk=3",
        ),
        (
            "a={b: 1",
            "override",
            "override 'a={b: 1': the value '{b: 1' is not valid YAML (while parsing a flow mapping, "
            "expected ',' or '}', but got '<stream end>'); expected KEY=VALUE with a YAML value, "
            "e.g. lgr.topk=3",
        ),
        (
            "x=!!python/object/apply:os.system ['true']",
            "--set",
            "--set \"x=!!python/object/apply:os.system ['true']\": the value "
            "\"!!python/object/apply:os.system ['true']\" is not valid YAML (could not determine a "
            "constructor for the tag 'tag:yaml.org,2002:python/object/apply:os.system'); expected "
            "KEY=VALUE with a YAML value, e.g. lgr.topk=3",
        ),
        (
            "a=\"unterminated",
            "--set",
            "--set 'a=\"unterminated': the value '\"unterminated' is not valid YAML (while scanning a "
            "quoted scalar, found unexpected end of stream); expected KEY=VALUE with a YAML value, "
            "e.g. lgr.topk=3",
        ),
        ("nokey", "--set", "--set 'nokey': expected KEY=VALUE, e.g. lgr.topk=3"),
        ("=3", "--set", "--set '=3': nothing before '='; expected KEY=VALUE, e.g. lgr.topk=3"),
    ],
)
def test_bad_items_give_one_line(item, source, message):
    with pytest.raises(ConfigError) as err:
        parse_override(item, source)
    assert str(err.value) == message and "\n" not in str(err.value)


def test_cli_prints_the_yaml_error_in_one_line(capsys, tmp_path):
    assert dipr_eval.main(["sim:lidar:1:0", "--set", "lgr.topk=[1"]) == 2
    err = capsys.readouterr().err
    assert err == (
        "dipr_eval: error: --set 'lgr.topk=[1': the value '[1' is not valid YAML (while "
        "parsing a flow sequence, expected ',' or ']', but got '<stream end>'); expected "
        "KEY=VALUE with a YAML value, e.g. lgr.topk=3\n"
    )
