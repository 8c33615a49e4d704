"""dipr_batch's tasks (dipr_ros.tools.batch.plan): one per bag, one per chunk of a pair set, each
with its folder, a fingerprint that changes with the input or the options, and its weight."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest

from dipr_ros.tools.batch.inputs import BAG, PAIRS, Input, expand
from dipr_ros.tools.batch.plan import Settings, plan, unique_names
from dipr_ros.tools.replay.options import ReplayOptions


def _settings(**change) -> Settings:
    replay = ReplayOptions(bag=Path("."), topic="/velodyne_points", out=Path("."), progress=False)
    return dataclasses.replace(Settings(replay=replay, overrides={"pipeline.threads": 1}), **change)


@pytest.fixture
def inputs(tmp_path):
    for folder in ("fleet/a/run1", "fleet/b/run1"):
        (tmp_path / folder).mkdir(parents=True)
        (tmp_path / folder / "metadata.yaml").write_text("x: 1\n")
        (tmp_path / folder / "run1_0.db3").write_bytes(b"0" * 1000)
    (tmp_path / "set" / "clouds").mkdir(parents=True)
    pairs = []
    for k in range(5):
        (tmp_path / "set" / "clouds" / f"{k}.npy").write_bytes(b"0" * (100 + k))
        pairs.append({"id": f"p{k}", "source": f"clouds/{k}.npy", "target": "clouds/0.npy"})
    (tmp_path / "set" / "pairs.json").write_text(json.dumps({"name": "myset", "pairs": pairs}))
    return tmp_path


def test_one_task_per_bag_and_names_told_apart(inputs):
    exp = expand(["fleet/*/run1", "set"], inputs)
    out = inputs / "out"
    a, b, s = plan(exp.inputs, _settings(), out, chunk_size=2)
    assert a.name != b.name and a.name.startswith("run1_") and b.name.startswith("run1_")
    assert s.name == "set" and s.dataset == "myset"
    (t,) = a.tasks
    assert (t.kind, t.id, t.final, t.input, t.weight) == (
        BAG,
        a.name,
        str(out / a.name),
        a.input.path,
        1000 + 5,
    )
    # the same names every run, whatever the order
    assert unique_names([b.input, a.input]) == [b.name, a.name]


def test_chunks_of_a_pair_set(inputs):
    (p,) = plan(expand(["set/pairs.json"], inputs).inputs, _settings(), inputs / "out", chunk_size=2)
    assert [t.pairs for t in p.tasks] == [(0, 2), (2, 4), (4, 5)]
    assert [t.id for t in p.tasks] == ["set/chunk_0000", "set/chunk_0001", "set/chunk_0002"]
    assert p.tasks[2].final == str(inputs / "out" / "set" / "chunks" / "chunk_0002")
    assert p.tasks[0].weight == (100 + 100) + (101 + 100)  # the clouds it loads
    assert len({t.fingerprint for t in p.tasks} | {p.fingerprint}) == 4


def test_fingerprints_follow_the_input_and_the_options(inputs):
    names = ["fleet/a/run1", "set"]
    exp = expand(names, inputs).inputs
    base = [x.fingerprint for x in plan(exp, _settings(), inputs, 2)]
    assert base == [x.fingerprint for x in plan(exp, _settings(), inputs, 2)]
    ov = {"pipeline.threads": 1, "pipeline.max_local_iterations": 0}
    replay = dataclasses.replace(_settings().replay, overrides=ov)
    changed = [x.fingerprint for x in plan(exp, _settings(replay=replay, overrides=ov), inputs, 2)]
    assert changed[0] != base[0] and changed[1] != base[1]
    # what does not change the results does not change the fingerprint
    same = dataclasses.replace(_settings().replay, out=Path("elsewhere"), progress=True)
    assert plan(exp, _settings(replay=same), inputs, 2)[0].fingerprint == base[0]
    # a bag rewritten (another size or time) is another input
    db3 = inputs / "fleet/a/run1/run1_0.db3"
    db3.write_bytes(b"1" * 1000)
    os.utime(db3, ns=(1, 1))
    assert plan(exp, _settings(), inputs, 2)[0].fingerprint != base[0]


def test_inputs_that_cannot_be_planned(inputs):
    (inputs / "bad.json").write_text("{not json")
    (inputs / "none.json").write_text(json.dumps({"pairs": []}))
    exp = expand(["bad.json", "none.json", "missing", "sim:lidar:x", "sim:lidar:3:7"], inputs).inputs
    bad, none, missing, sim_bad, sim = plan(exp, _settings(), inputs / "out", 2)
    assert "cannot read pairs file" in bad.error and not bad.tasks
    assert none.error.endswith("none.json: holds no pairs")
    assert missing.error.endswith("missing: not found")
    assert "expected sim:lidar:N[:SEED]" in sim_bad.error
    assert (sim.name, [t.pairs for t in sim.tasks], sim.error) == ("sim_lidar_3_7", [(0, 2), (2, 3)], "")
    assert all(t.kind == PAIRS and t.weight > 0 for t in sim.tasks)


def test_settings_of_a_kind():
    s = _settings(preset="3dmatch", repeat=3)
    assert s.options_of(PAIRS) == {"preset": "3dmatch", "overrides": {"pipeline.threads": 1}, "repeat": 3}
    bag = s.options_of(BAG)
    assert bag["topic"] == "/velodyne_points" and not {"bag", "out", "progress", "overwrite"} & set(bag)
    assert Input(BAG, "/x", "x").error == ""
