"""dipr_batch's driver and tasks without an engine (--engine inline: every task in this process):
outputs as dipr_replay / dipr_eval write them, the merged report, --resume, inputs that fail
alone, the command line's errors. The same with a real Dask cluster: test_batch_engine."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from dipr_ros.core.errors import DiprError
from dipr_ros.tools import batch
from dipr_ros.tools.batch import cpus, markers
from dipr_ros.tools.eval import evaluate_samples
from dipr_ros.tools.replay.options import ReplayOptions

from batch_fixtures import (
    CLOUD,
    REPLAY_ARGS,
    SCANS,
    assert_same_poses,
    interrupt_bag,
    record_task,
)


@pytest.fixture(autouse=True)
def own_cpu_locks(tmp_path, monkeypatch):
    monkeypatch.setenv(cpus.LOCK_DIR_VARIABLE, str(tmp_path / "cpu_locks"))


@pytest.fixture(scope="module")
def bags(batch_bags):
    return batch_bags


@pytest.fixture(scope="module")
def sequential(batch_sequential):
    return batch_sequential


@pytest.fixture(scope="module")
def first_run(bags, tmp_path_factory):
    """dipr_batch --engine inline over the 3 bags and the corrupt one: (exit code, --out, stdout)."""
    good, bad = bags
    out = tmp_path_factory.mktemp("batch") / "out"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        rc = batch.main(
            [
                *map(str, good),
                str(bad),
                *REPLAY_ARGS,
                "--engine",
                "inline",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
    return rc, out, stdout.getvalue()


def _report(out: Path) -> dict:
    return json.loads((out / "report.json").read_text())


@pytest.mark.slow
def test_outputs_equal_sequential_dipr_replay(first_run, sequential):
    rc, out, _ = first_run
    assert rc == 1  # the corrupt bag
    for name, seq in sequential.items():
        assert_same_poses(out / name, seq)
        summary, ref = (json.loads((f / "summary.json").read_text()) for f in (out / name, seq))
        assert summary["counts"] == ref["counts"] and summary["metrics"] == ref["metrics"]
        assert markers.read_done(out / name, json.loads((out / name / "done").read_text())["fingerprint"])
    assert not (out / markers.TMP).exists()


@pytest.mark.slow
def test_the_report(first_run):
    _, out, stdout = first_run
    r = _report(out)
    by_name = {e["name"]: e for e in r["inputs"]}
    assert list(by_name) == ["drive0", "drive1", "drive2", "corrupt"]
    for name in ("drive0", "drive1", "drive2"):
        e = by_name[name]
        counts = (e["status"], e["scans"], e["pairs"], e["registered"], e["failures"], e["tries"])
        assert counts == ("complete", SCANS, SCANS - 1, SCANS - 1, 0, 1)
        assert e["rr"] == 1.0 and e["ate_rmse_m"] < 0.5 and e["rpe_trans_rmse_m"] < 0.5 and e["time_s"] > 0
    bad = by_name["corrupt"]
    assert bad["status"] == "failed" and bad["out"] is None and not (out / "corrupt").exists()
    assert CLOUD in bad["error"] and "corrupt" in bad["error"] and "\n" not in bad["error"]
    t = r["totals"]
    totals = (t["inputs"], t["complete"], t["failed"], t["scans"], t["pairs"], t["rr"])
    assert totals == (4, 3, 1, 3 * SCANS, 3 * (SCANS - 1), 1.0)
    assert r["engine"] == "inline" and r["status"] == "complete"
    md = (out / "report.md").read_text()
    assert md == stdout.split("wrote ")[0] and f"- `corrupt` ({bad['given']}): {bad['error']}" in md


@pytest.mark.slow
def test_resume_skips_complete_outputs_and_redoes_half_written_ones(first_run, sequential, bags, tmp_path):
    _, first, _ = first_run
    out = tmp_path / "out"
    shutil.copytree(first, out)
    # drive1: half-written (its marker gone, a file cut short); drive2: a file cut short only
    (out / "drive1" / "done").unlink()
    (out / "drive1" / "pairs.jsonl").write_text("")
    (out / "drive2" / "poses_tum.txt").write_text("1.0 0 0")
    stale = out / markers.TMP / "drive0.1.dead"  # what a killed attempt left
    stale.mkdir(parents=True)
    (stale / "poses_tum.txt").write_text("half")
    kept = (out / "drive0" / "done").stat().st_mtime_ns
    calls = []
    opts = _options(bags, out, resume=True)
    report = batch.run_batch(
        opts, batch.InlineEngine, fn=functools.partial(record_task, calls), say=lambda s: None
    )
    assert sorted(calls) == ["corrupt", "drive1", "drive2"]  # a failed input is tried again
    assert (out / "drive0" / "done").stat().st_mtime_ns == kept
    for name, seq in sequential.items():
        assert_same_poses(out / name, seq)
    resumed = {e["name"]: e["resumed"] for e in report["inputs"]}
    assert resumed == {"drive0": True, "drive1": False, "drive2": False, "corrupt": False}
    assert report["totals"]["resumed"] == 1 and report["totals"]["complete"] == 3
    assert not (out / markers.TMP).exists()
    # all complete but the corrupt one: a second --resume runs it alone
    calls.clear()
    batch.run_batch(opts, batch.InlineEngine, fn=functools.partial(record_task, calls), say=lambda s: None)
    assert calls == ["corrupt"]


@pytest.mark.slow
def test_ctrl_c_stops_the_batch_and_resume_finishes_it(bags, sequential, tmp_path):
    """Ctrl-C in the middle of drive1: the batch stops there (exit 130 on the command line), the
    report says what finished, drive1's half-written outputs are not taken as done."""
    out = tmp_path / "out"
    opts = _options(bags, out)
    with pytest.raises(KeyboardInterrupt):
        batch.run_batch(
            opts, batch.InlineEngine, fn=functools.partial(interrupt_bag, "drive1"), say=lambda s: None
        )
    report = _report(out)
    assert report["status"] == "interrupted"
    status = {e["name"]: e["status"] for e in report["inputs"]}
    # the largest inputs run first, so which bags finished before drive1 depends on their sizes
    assert status["drive1"] == "interrupted" and status["corrupt"] == "interrupted"  # the smallest
    assert set(status.values()) == {"complete", "interrupted"}
    assert not (out / "drive1").exists()  # its attempt stayed in the working folder
    calls = []
    resumed = dataclasses.replace(opts, resume=True)
    batch.run_batch(resumed, batch.InlineEngine, fn=functools.partial(record_task, calls), say=lambda s: None)
    assert sorted(calls) == sorted(n for n, st in status.items() if st != "complete")
    for name, seq in sequential.items():
        assert_same_poses(out / name, seq)


def _options(bags, out, **kw) -> batch.BatchOptions:
    good, bad = bags
    replay = ReplayOptions(
        bag=Path("."),
        topic=CLOUD,
        out=Path("."),
        gt_topic="/ground_truth/velodyne_pose",
        plot=False,
        progress=False,
        overrides={"pipeline.threads": 1},
    )
    settings = batch.Settings(replay=replay, overrides={"pipeline.threads": 1})
    return batch.BatchOptions(
        names=[*map(str, good), str(bad)], out=out, settings=settings, progress=False, **kw
    )


@pytest.mark.slow
def test_pair_sets_in_chunks_equal_dipr_eval(bags, tmp_path, capsys):
    """A pair set in chunks of 2: eval.json holds dipr_eval's rows for every pair, in order; a
    set with a missing cloud fails alone (its other chunks stay done)."""
    from dipr_ros.io import bag as bagio
    from dipr_ros.io.pointcloud2 import decode
    from dipr_ros.io.trajectory import relative_to_first

    clouds, poses = [], []
    with bagio.BagReader(bags[0][1]) as r:
        for m in r.messages():
            msg = r.deserialize(m)
            if m.topic == CLOUD:
                clouds.append(decode(msg).points)
            else:
                poses.append(bagio.pose_of(msg, m.msgtype)[1])
    ds = tmp_path / "set"
    (ds / "clouds").mkdir(parents=True)
    for k, c in enumerate(clouds):
        np.save(ds / "clouds" / f"{k}.npy", c)
    rel = relative_to_first(poses)
    pairs = [
        {
            "id": f"p{k}",
            "source": f"clouds/{k + 1}.npy",
            "target": f"clouds/{k}.npy",
            "benchmark": "KITTI",
            "T_target_source": (np.linalg.inv(rel[k]) @ rel[k + 1]).tolist(),
        }
        for k in range(SCANS - 1)
    ]
    (ds / "pairs.json").write_text(json.dumps({"name": "drive", "kind": "lidar", "pairs": pairs}))
    broken = tmp_path / "broken"
    shutil.copytree(ds, broken)
    (broken / "clouds" / f"{SCANS - 1}.npy").unlink()
    out = tmp_path / "out"
    rc = batch.main(
        [str(ds), str(broken), "--engine", "inline", "--chunk-size", "2", "--out", str(out), "--no-progress"]
    )
    assert rc == 1
    report = json.loads((out / "set" / "eval.json").read_text())
    from dipr_ros.io.pairs import read_pairs

    ref = evaluate_samples(read_pairs(ds), None, {"pipeline.threads": 1})
    timing = {"time_s", "timings", "stages"}
    strip = lambda rows: [{k: v for k, v in r.items() if k not in timing} for r in rows]
    assert strip(report["pairs"]) == strip(json.loads(json.dumps(ref["pairs"], default=float)))
    assert report["summary"]["drive"]["n"] == SCANS - 1 and report["summary"]["drive"]["rr"] == 1.0
    by_name = {e["name"]: e for e in _report(out)["inputs"]}
    assert (
        by_name["set"]["status"],
        by_name["set"]["pairs"],
        by_name["set"]["rr"],
        by_name["set"]["tasks"],
    ) == ("complete", SCANS - 1, 1.0, 2)
    assert by_name["broken"]["status"] == "failed" and f"{SCANS - 1}.npy" in by_name["broken"]["error"]
    assert markers.read_done(out / "broken" / "chunks" / "chunk_0000", _fingerprint(out, "broken", 0))
    assert not (out / "broken" / "eval.json").exists()
    assert "broken/chunk_0001: failed" in capsys.readouterr().err


def _fingerprint(out: Path, name: str, chunk: int) -> str:
    return json.loads((out / name / "chunks" / f"chunk_{chunk:04d}" / "done").read_text())["fingerprint"]


def test_command_line_errors(tmp_path, capsys, bags):
    good, _ = bags
    cases = [
        ([str(good[0]), "--engine", "inline"], "dipr_batch: error: --topic is needed: 1 input(s) are bags"),
        ([str(good[0]), "--topic", CLOUD, "--set", "nope.key=1"], "dipr_batch: error: "),
        ([str(good[0]), "--topic", CLOUD, "--resume", "--overwrite"], "pass one"),
        ([str(tmp_path / "list.txt")], "dipr_batch: error: no inputs"),
        ([str(good[0]), "--topic", CLOUD, "--mode", "pair"], "--mode pair needs --target-topic"),
    ]
    (tmp_path / "list.txt").write_text("# nothing yet\n")
    for argv, message in cases:
        assert batch.main([*argv, "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    with pytest.raises(SystemExit):
        batch.main([str(good[0]), "--chunk-size", "0"])


@pytest.mark.slow
def test_an_existing_batch_is_not_run_over(first_run, capsys):
    _, out, _ = first_run
    assert batch.main([str(out / "drive0"), "--topic", CLOUD, "--engine", "inline", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds a batch already" in err and "--resume" in err


def test_an_engine_that_does_not_start(tmp_path, bags):
    """The run ends with the engine's error; the report says so and that nothing ran."""
    good, _ = bags

    def no_engine():
        raise DiprError("--address tcp://127.0.0.1:9: cannot connect to a Dask scheduler")

    opts = dataclasses.replace(_options(bags, tmp_path / "out"), names=[str(good[0])])
    with pytest.raises(DiprError, match="cannot connect"):
        batch.run_batch(opts, no_engine, say=lambda s: None)
    report = _report(tmp_path / "out")
    assert report["status"].startswith("failed: --address tcp://127.0.0.1:9: cannot connect")
    assert [e["status"] for e in report["inputs"]] == ["not run"]


def _fake_run(calls: list, task) -> dict:
    calls.append(task.name)
    return {
        "task": task.id,
        "name": task.name,
        "status": "complete",
        "error": "",
        "attempt": 1,
        "wall_s": 0.0,
    }


def test_the_largest_inputs_start_first(tmp_path):
    """A batch cannot end before its longest bag: it is started first, the report keeps the order."""
    for name, size in (("small", 10), ("large", 1000), ("medium", 100)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metadata.yaml").write_text("x")
        (tmp_path / name / f"{name}_0.db3").write_bytes(b"0" * size)
    opts = dataclasses.replace(
        _options(([], tmp_path / "none"), tmp_path / "out"),
        names=[str(tmp_path / n) for n in ("small", "large", "medium")],
    )
    calls = []
    report = batch.run_batch(
        opts, batch.InlineEngine, fn=functools.partial(_fake_run, calls), say=lambda s: None
    )
    assert calls == ["large", "medium", "small"]
    assert [e["name"] for e in report["inputs"]] == ["small", "large", "medium"]
