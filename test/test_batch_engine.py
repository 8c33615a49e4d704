"""dipr_batch on a real local Dask cluster of 2 worker processes (dipr_ros.tools.batch.engine_dask):
3 small bags written here give poses bit-identical to sequential dipr_replay, a worker killed in
the middle of a bag is replaced and its task run again (0 results lost or duplicated), --resume
skips complete outputs and redoes a half-written one, a corrupt bag fails alone.

Nothing here waits on a time: the kill is a task killing its own worker at a given scan, once
(a marker file records it). Every cluster is shut down by its fixture or by the run itself,
whether the test passes or not."""

from __future__ import annotations

import contextlib
import functools
import io
import json
import shutil
from pathlib import Path

import pytest

from dipr_ros.tools import batch
from dipr_ros.tools.batch import cpus, markers
from dipr_ros.tools.replay.options import ReplayOptions

from batch_fixtures import (
    CLOUD,
    GT,
    REPLAY_ARGS,
    SCANS,
    assert_same_poses,
    kill_worker_always,
    kill_worker_once,
)

pytest.importorskip("distributed")
pytestmark = [pytest.mark.slow, pytest.mark.engine]

from dipr_ros.tools.batch.engine_dask import DaskEngine  # noqa: E402  (after the skip)


@pytest.fixture(scope="module", autouse=True)
def own_cpu_locks(tmp_path_factory):
    """CPU lock files of these tests only; worker processes inherit the variable."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(cpus.LOCK_DIR_VARIABLE, str(tmp_path_factory.mktemp("cpu_locks")))
        yield


@pytest.fixture(scope="module")
def bags(batch_bags):
    return batch_bags


@pytest.fixture(scope="module")
def sequential(batch_sequential):
    return batch_sequential


@pytest.fixture(scope="module")
def cli_run(bags, tmp_path_factory):
    """dipr_batch as a user runs it: a local cluster of 2 workers over the 3 bags and the corrupt
    one (the cluster is the run's: it is shut down when the run ends, however it ends)."""
    good, bad = bags
    out = tmp_path_factory.mktemp("batch") / "out"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        rc = batch.main([*map(str, good), str(bad), *REPLAY_ARGS, "--workers", "2", "--out", str(out)])
    return rc, out


class _Borrowed:
    """The module's cluster lent to one run (the run's close leaves it running)."""

    def __init__(self, engine):
        self.engine = engine

    def __getattr__(self, name):
        return getattr(self.engine, name)

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def cluster(own_cpu_locks):
    engine = DaskEngine(workers=2, threads=1, max_retries=2)
    try:
        yield engine
    finally:
        engine.close()


def _options(bags, out: Path, names=None, **kw) -> batch.BatchOptions:
    good, bad = bags
    ov = {"pipeline.threads": 1}
    replay = ReplayOptions(
        bag=Path("."), topic=CLOUD, out=Path("."), gt_topic=GT, plot=False, progress=False, overrides=ov
    )
    settings = batch.Settings(replay=replay, overrides=ov)
    names = names or [*map(str, good), str(bad)]
    return batch.BatchOptions(names=names, out=out, settings=settings, progress=False, **kw)


def _records(out: Path, names) -> dict:
    return {n: json.loads((out / n / "done").read_text())["record"] for n in names}


def test_poses_equal_sequential_dipr_replay(cli_run, sequential):
    rc, out = cli_run
    assert rc == 1  # the corrupt bag
    for name, seq in sequential.items():
        assert_same_poses(out / name, seq)
    report = json.loads((out / "report.json").read_text())
    cluster = (report["engine"], report["local_cluster"], report["workers"], report["slots"])
    assert cluster == ("dask", True, 2, 2)
    status = {e["name"]: e["status"] for e in report["inputs"]}
    assert status == {"drive0": "complete", "drive1": "complete", "drive2": "complete", "corrupt": "failed"}
    records = _records(out, sequential)
    machine = cpus.machine_cpus()
    for r in records.values():
        assert r["torch_threads"] == 1 and r["attempt"] == 1
        if len(machine) >= 2:  # 2 workers, each task on a CPU of its own
            assert len(r["cpus"]) == 1 and r["cpus"][0] in machine


def test_a_corrupt_bag_fails_alone(cli_run):
    _, out = cli_run
    report = json.loads((out / "report.json").read_text())
    (bad,) = [e for e in report["inputs"] if e["status"] != "complete"]
    assert bad["name"] == "corrupt" and bad["out"] is None and not (out / "corrupt").exists()
    assert CLOUD in bad["error"] and "\n" not in bad["error"]
    assert f"- `corrupt` ({bad['given']}): {bad['error']}" in (out / "report.md").read_text()
    assert not (out / markers.TMP).exists()


def test_a_killed_worker_is_recovered(cluster, bags, sequential, tmp_path):
    """drive1's worker dies after its third scan; the task runs again on the restarted worker:
    every bag once, complete and identical to the sequential replay."""
    out = tmp_path / "out"
    marker = tmp_path / "killed"
    fn = functools.partial(kill_worker_once, str(marker), "drive1")
    report = batch.run_batch(_options(bags, out), lambda: _Borrowed(cluster), fn=fn, say=lambda s: None)
    assert marker.exists()  # the kill happened
    by_name = {e["name"]: e for e in report["inputs"]}
    assert [by_name[n]["status"] for n in sequential] == ["complete"] * 3
    assert by_name["drive1"]["tries"] == 2 and by_name["drive0"]["tries"] == by_name["drive2"]["tries"] == 1
    assert report["totals"]["retries"] == 1
    for name, seq in sequential.items():
        assert_same_poses(out / name, seq)
        rows = (out / name / "pairs.jsonl").read_text().splitlines()
        assert len(rows) == SCANS - 1  # no registration lost or written twice
    folders = sorted(p.name for p in out.iterdir())
    assert folders == [".lock", "drive0", "drive1", "drive2", "report.json", "report.md"]
    assert _records(out, ["drive1"])["drive1"]["attempt"] == 2


def test_retries_are_bounded(cluster, bags, sequential, tmp_path):
    """A bag that kills every worker it runs on fails alone after 1 + max_retries attempts, its
    error in the report; the others complete."""
    out = tmp_path / "out"
    good, _ = bags
    opts = _options(bags, out, names=[str(b) for b in good])
    fn = functools.partial(kill_worker_always, "drive0")
    report = batch.run_batch(opts, lambda: _Borrowed(cluster), fn=fn, say=lambda s: None)
    by_name = {e["name"]: e for e in report["inputs"]}
    bad = by_name["drive0"]
    assert bad["status"] == "failed" and bad["tries"] == 3 and not (out / "drive0").exists()
    assert "the task ended without a result after 3 attempt(s): KilledWorker" in bad["error"]
    for name in ("drive1", "drive2"):
        assert by_name[name]["status"] == "complete"
        assert_same_poses(out / name, sequential[name])


def test_resume(cluster, cli_run, bags, sequential, tmp_path):
    """Complete outputs are skipped; drive2, half-written (marker gone, a file cut short), and the
    corrupt bag are run again."""
    _, first = cli_run
    out = tmp_path / "out"
    shutil.copytree(first, out)
    (out / "drive2" / "done").unlink()
    (out / "drive2" / "poses_kitti.txt").write_text("1 0 0")
    kept = {n: (out / n / "done").stat().st_mtime_ns for n in ("drive0", "drive1")}
    report = batch.run_batch(_options(bags, out, resume=True), lambda: _Borrowed(cluster), say=lambda s: None)
    resumed = {e["name"]: e["resumed"] for e in report["inputs"]}
    assert resumed == {"drive0": True, "drive1": True, "drive2": False, "corrupt": False}
    assert {n: (out / n / "done").stat().st_mtime_ns for n in kept} == kept
    for name, seq in sequential.items():
        assert_same_poses(out / name, seq)
    assert [e["status"] for e in report["inputs"]] == ["complete", "complete", "complete", "failed"]


def test_an_existing_cluster_at_address(bags, sequential, tmp_path):
    """--address: the tasks run on a cluster the user started (a 2-worker one); the poses are those
    of the sequential replay, the report names the cluster, and the run leaves it running."""
    import distributed

    good, _ = bags
    out = tmp_path / "out"
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as theirs:
        said = io.StringIO()
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            rc = batch.main(
                [*map(str, good), *REPLAY_ARGS, "--address", theirs.scheduler_address, "--out", str(out)]
            )
        assert rc == 0, said.getvalue()
        with distributed.Client(theirs) as client:
            assert len(client.scheduler_info()["workers"]) == 2  # still running
    for name, seq in sequential.items():
        assert_same_poses(out / name, seq)
    report = json.loads((out / "report.json").read_text())
    assert (report["engine"], report["local_cluster"], report["workers"]) == ("dask", False, 2)
    assert report["scheduler"] == theirs.scheduler_address
