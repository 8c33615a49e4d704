"""What the dipr_batch tests share: small bags written here, a corrupt one, the sequential
dipr_replay of each, the comparison of poses, and a task that kills its own worker once."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

from dipr_ros.io import bag as bagio
from dipr_ros.sim import lidar_drive
from dipr_ros.tools import replay
from dipr_ros.tools.batch.task import run_task

CLOUD, GT = "/velodyne_points", "/ground_truth/velodyne_pose"
# the switches of every replay here, sequential and batch alike
REPLAY_ARGS = ["--topic", CLOUD, "--gt-topic", GT, "--no-plot"]


SCANS = 4  # per bag (3 registrations)


def write_bags(root: Path, n: int = 3, scans: int = SCANS) -> list[Path]:
    """n bags of simulated drives (4 small HDL-64 sweeps each, 3 m apart), each its own drive."""
    paths = []
    for k in range(n):
        drive = lidar_drive(seed=10 + k, num_scans=scans, speed_mps=6.0, rate_hz=2.0, azimuth_steps=500)
        paths.append(bagio.write_drive_bag(root / f"drive{k}", drive).path)
    return paths


def write_corrupt_bag(root: Path, like: Path) -> Path:
    """A bag folder whose metadata is that of `like` and whose storage file is garbage."""
    bad = root / "corrupt"
    bad.mkdir()
    (db3,) = like.glob("*.db3")
    (bad / db3.name).write_bytes(os.urandom(4096))
    (bad / "metadata.yaml").write_text((like / "metadata.yaml").read_text())
    return bad


def replay_sequentially(bags: list[Path], root: Path) -> dict:
    """dipr_replay of each bag, one after another in this process: bag name -> output folder."""
    outs = {}
    for b in bags:
        out = root / b.name
        rc = replay.main([str(b), *REPLAY_ARGS, "--out", str(out), "--no-progress"])
        assert rc == 0, f"dipr_replay {b}: exit {rc}"
        outs[b.name] = out
    return outs


def _bag_poses(folder: Path) -> list:
    with bagio.BagReader(folder / "bag") as r:
        out = []
        for m in r.messages(["/pose"]):
            p = r.deserialize(m).pose
            out.append(
                (m.timestamp, p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.w)
            )
        return out


def assert_same_poses(batch: Path, sequential: Path) -> None:
    """The poses of two replays of one bag are bit-identical: the TUM / KITTI files, every
    registration's transform in pairs.jsonl and the /pose messages of the output bag."""
    for name in ("poses_tum.txt", "poses_kitti.txt", "poses_times.txt"):
        assert (batch / name).read_bytes() == (sequential / name).read_bytes(), name
    rows = lambda f: [json.loads(line) for line in (f / "pairs.jsonl").read_text().splitlines()]
    a, b = rows(batch), rows(sequential)
    assert [r["index"] for r in a] == [r["index"] for r in b]
    assert [r["transform"] for r in a] == [r["transform"] for r in b]
    assert _bag_poses(batch) == _bag_poses(sequential)


def kill_worker_once(marker: str, victim: str, task):
    """run_task, except that the first time the bag `victim` has registered its third scan,
    the process running it (a worker) is killed: the marker file records that it happened."""

    def after_scan(index, row):
        if task.name != victim or index != 2:
            return
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return  # killed once already: this is the retry
        os.close(fd)
        os.kill(os.getpid(), signal.SIGKILL)

    return run_task(task, hooks={"after_scan": after_scan})


def record_task(calls: list, task):
    """run_task, noting which task ran (InlineEngine: the same process)."""
    calls.append(task.id)
    return run_task(task)


def kill_worker_always(victim: str, task):
    """run_task, except that the bag `victim` kills the worker running it, every time, once its
    first scan is through."""

    def after_scan(index, row):
        if task.name == victim:
            os.kill(os.getpid(), signal.SIGKILL)

    return run_task(task, hooks={"after_scan": after_scan})


def interrupt_bag(victim: str, task):
    """run_task, except that Ctrl-C arrives while the bag `victim` is replayed (after its second
    scan; --engine inline: the replay in this process sees it)."""

    def after_scan(index, row):
        if task.name == victim and index == 1:
            raise KeyboardInterrupt

    return run_task(task, hooks={"after_scan": after_scan})
