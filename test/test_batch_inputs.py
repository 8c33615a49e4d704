"""dipr_batch's inputs (dipr_ros.tools.batch.inputs): paths, glob patterns, list files and sim:
specs expanded to bags and pair sets, each once; unusable names kept with their error."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dipr_ros.tools.batch.inputs import BAG, PAIRS, classify, expand


@pytest.fixture
def tree(tmp_path):
    """bags/a (metadata.yaml + .db3), bags/b.mcap (bare), bags/notes.md, sets/s1/pairs.json,
    sets/two.json, empty/."""
    (tmp_path / "bags" / "a").mkdir(parents=True)
    (tmp_path / "bags" / "a" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (tmp_path / "bags" / "a" / "a_0.db3").write_bytes(b"x")
    (tmp_path / "bags" / "b.mcap").write_bytes(b"x")
    (tmp_path / "bags" / "notes.md").write_text("not an input")
    (tmp_path / "sets" / "s1").mkdir(parents=True)
    (tmp_path / "sets" / "s1" / "pairs.json").write_text(json.dumps({"pairs": []}))
    (tmp_path / "sets" / "two.json").write_text(json.dumps({"pairs": []}))
    (tmp_path / "empty").mkdir()
    return tmp_path


def _kinds(expansion):
    return [(i.kind, Path(i.path).name if i.kind else i.path, i.error) for i in expansion.inputs]


def test_classify(tree):
    assert classify(tree / "bags" / "a") == (BAG, tree / "bags" / "a", "")
    # a storage file of a bag folder stands for the folder
    assert classify(tree / "bags" / "a" / "a_0.db3") == (BAG, tree / "bags" / "a", "")
    assert classify(tree / "bags" / "b.mcap") == (BAG, tree / "bags" / "b.mcap", "")
    assert classify(tree / "sets" / "s1") == (PAIRS, tree / "sets" / "s1" / "pairs.json", "")
    assert classify(tree / "sets" / "two.json")[0] == PAIRS
    kind, _, error = classify(tree / "empty")
    assert kind == "" and "neither metadata.yaml" in error
    assert classify(tree / "bags" / "notes.md")[2].endswith(
        "neither a bag (.db3 / .mcap, or a folder of them) nor a pairs.json"
    )
    assert classify(tree / "nope")[2] == f"{tree / 'nope'}: not found"


def test_globs_leave_out_what_is_not_an_input(tree):
    e = expand(["bags/*", "sets/*"], tree)
    assert [(k, n) for k, n, _ in _kinds(e)] == [
        (BAG, "a"),
        (BAG, "b.mcap"),
        (PAIRS, "pairs.json"),
        (PAIRS, "two.json"),
    ]
    assert len(e.notes) == 1 and "notes.md (matched by bags/*): left out" in e.notes[0]
    e = expand(["nothing*/x"], tree)
    assert _kinds(e) == [("", str(tree / "nothing*/x"), "nothing*/x: the pattern matches nothing")]


def test_each_input_once_in_the_order_named(tree):
    e = expand(["bags/a", "bags/a/a_0.db3", str(tree / "bags" / "a"), "sets/s1", "sets/s1/pairs.json"], tree)
    assert [n for _, n, _ in _kinds(e)] == ["a", "pairs.json"]
    assert len(e.notes) == 3 and all("named more than once" in n for n in e.notes)


def test_names_that_cannot_be_used_keep_their_error(tree):
    e = expand(["missing_bag", "empty", "sim:lidar:4:1"], tree)
    kinds = _kinds(e)
    assert kinds[0] == ("", str(tree / "missing_bag"), f"{tree / 'missing_bag'}: not found")
    assert kinds[1][0] == "" and "neither metadata.yaml" in kinds[1][2]
    assert kinds[2] == (PAIRS, "sim:lidar:4:1", "")


def test_list_files(tree):
    (tree / "lists").mkdir()
    (tree / "lists" / "more.list").write_text("../sets/two.json\n")
    (tree / "lists" / "inputs.txt").write_text(
        "# the fleet's bags\n\n../bags/*\n  ../sets/s1  \nmore.list\n../missing\n"
    )
    e = expand(["lists/inputs.txt"], tree)
    assert [(k, n) for k, n, _ in _kinds(e)] == [
        (BAG, "a"),
        (BAG, "b.mcap"),
        (PAIRS, "pairs.json"),
        (PAIRS, "two.json"),
        ("", str(tree / "lists" / ".." / "missing")),
    ]
    (tree / "lists" / "loop.txt").write_text("loop.txt\n")
    (err,) = expand(["lists/loop.txt"], tree).inputs
    assert "nested more than" in err.error
