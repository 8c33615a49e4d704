"""dipr_replay's outputs (dipr_ros.tools.replay.outputs) under hostile and failing output folders:
links planted in --out, a disk that fills up (monkeypatched writes, and a real tiny tmpfs where
`unshare` allows one)."""

from __future__ import annotations

import errno
import json
import os
import shutil
import sqlite3
import subprocess
import sys

import numpy as np
import pytest

from dipr_ros.io import bag as bagio
from dipr_ros.io import trajectory as traj
from dipr_ros.io.output_files import LineFile
from dipr_ros.sim import lidar_drive
from dipr_ros.tools import replay

from data_paths import REPO

CLOUD, GT = "/velodyne_points", "/ground_truth/velodyne_pose"
FAST = ["--max-iterations", "0", "--no-progress", "--no-plot"]


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """4 simulated scans (300 columns) with ground truth."""
    drive = lidar_drive(seed=3, num_scans=4, speed_mps=6.0, rate_hz=2.0, azimuth_steps=300)
    return bagio.write_drive_bag(tmp_path_factory.mktemp("bag") / "b", drive).path


def _run(argv, capsys):
    rc = replay.main([str(a) for a in argv] + FAST)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.mark.slow
def test_old_temporary_names_planted_as_links_are_not_written_through(bag, tmp_path, victim, capsys):
    out = tmp_path / "o"
    out.mkdir()
    for name in ("summary.json.tmp", "pairs.jsonl.tmp"):
        os.symlink(victim, out / name)
    os.symlink(tmp_path / "created_outside.txt", out / ".summary.json.tmp")
    rc, stdout, err = _run([bag, "--topic", CLOUD, "--gt-topic", GT, "--out", out], capsys)
    assert rc == 0, stdout + err
    assert victim.read_text() == "keep me" and not (tmp_path / "created_outside.txt").exists()
    assert json.loads((out / "summary.json").read_text())["status"] == "complete"


@pytest.mark.parametrize(
    "name", ["poses_tum.txt", "pairs.jsonl", "summary.json", "bag", "gt_kitti.txt", "trajectory.png"]
)
def test_an_output_name_that_is_a_link_is_refused(bag, tmp_path, victim, capsys, name):
    out = tmp_path / "o"
    out.mkdir()
    os.symlink(victim, out / name)
    for extra in ([], ["--overwrite"]):
        rc, stdout, err = _run([bag, "--topic", CLOUD, "--out", out] + extra, capsys)
        assert rc == 2 and stdout == ""
        assert err == (
            f"dipr_replay: error: {out}/{name} is a symbolic link (to {victim}); "
            f"refusing to write through it: remove it or choose another output "
            f"folder\n"
        )
    assert victim.read_text() == "keep me" and sorted(os.listdir(out)) == [name]


def _fail_line_after(monkeypatch, file_name: str, lines: int, error: OSError) -> None:
    """LineFile.write_line of `file_name` raises `error` once it holds `lines` lines."""
    write_line = LineFile.write_line

    def full(self, text):
        if self.path.name == file_name and self.lines >= lines:
            raise error
        write_line(self, text)

    monkeypatch.setattr(LineFile, "write_line", full)


def test_disk_full_while_writing_poses(bag, tmp_path, capsys, monkeypatch):
    """The third pose cannot be written: exit 2 with one line; the outputs hold scans 0 and 1
    (2 poses, 1 pair, their diagnostics in a readable bag) and summary.json says failed."""
    _fail_line_after(monkeypatch, "poses_tum.txt", 2, OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
    out = tmp_path / "o"
    rc, stdout, err = _run([bag, "--topic", CLOUD, "--gt-topic", GT, "--out", out], capsys)
    reason = (
        f"{out}/poses_tum.txt: cannot write (No space left on device); the 2 pose(s) written before are kept"
    )
    assert rc == 2 and stdout == ""
    assert err == (
        f"dipr_replay: error: {reason}; stopped after 3 cloud(s), the outputs in {out} "
        f"keep what was written before and summary.json says failed\n"
    )
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and s["failure"] == reason
    assert s["counts"]["poses"] == 2 and s["counts"]["pairs"] == 1
    assert s["metrics"]["pairs_with_gt"] == 1  # finalised: the ground truth of what was written
    assert len(traj.read_tum(out / "poses_tum.txt")) == len(traj.read_kitti(out / "poses_kitti.txt")) == 2
    assert len(traj.read_tum(out / "gt_tum.txt")) == 2
    assert [json.loads(line)["index"] for line in (out / "pairs.jsonl").read_text().splitlines()] == [1]
    with bagio.BagReader(out / "bag") as r:  # the third pose reached the bag before its TUM line
        assert not r.damaged and r.topics["/pose"].count == 3
        assert r.topics["/diagnostics"].count == 2


def test_disk_full_in_the_bag_that_then_cannot_be_closed(bag, tmp_path, capsys, monkeypatch):
    """sqlite says the disk is full, also when closing: the bag, which then does not read back,
    is removed; the other outputs are finalised, summary.json says failed."""
    from rosbags.rosbag2 import Writer

    write = Writer.write

    def full_write(self, connection, timestamp, data):
        if sum(self.counts.values()) >= 4:
            raise sqlite3.OperationalError("database or disk is full")
        write(self, connection, timestamp, data)

    def full_close(self):
        raise sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(Writer, "write", full_write)
    monkeypatch.setattr(Writer, "close", full_close)
    out = tmp_path / "o"
    # the bag's three messages a scan (no clouds / TF): the 4th is scan 1's /pose
    rc, stdout, err = _run([bag, "--topic", CLOUD, "--out", out, "--no-clouds"], capsys)
    reason = (
        f"{out}/bag: writing the bag failed (OperationalError: database or disk is full) after 4 message(s)"
    )
    assert rc == 2 and stdout == "" and err.startswith(f"dipr_replay: error: {reason}; stopped after")
    assert err.endswith("summary.json says failed\n") and err.count("\n") == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and s["failure"] == reason
    assert (
        f"output failed: {out}/bag: closing the bag failed (OperationalError: database or "
        f"disk is full) after 4 message(s)" in s["problems"]
    )
    assert (
        f"output failed: {out}/bag: the unfinished bag did not read back complete and has "
        f"been removed" in s["problems"]
    )
    assert not (out / "bag").exists()
    # scan 1's /odometry was the message that failed: its pose is in no file, scan 0's in all
    assert len(traj.read_tum(out / "poses_tum.txt")) == s["counts"]["poses"] == 1


def test_summary_that_does_not_fit_is_written_without_its_rows(bag, tmp_path, capsys, monkeypatch):
    from dipr_ros.tools.replay import outputs

    write_summary = outputs.ReplayOutputs.write_summary

    def full(self, summary):
        if summary["status"] != "running" and summary["pairs"]:
            raise outputs.OutputError(
                f"{self.folder.root}/summary.json: cannot write (No space "
                f"left on device); its previous content is kept"
            )
        write_summary(self, summary)

    monkeypatch.setattr(outputs.ReplayOutputs, "write_summary", full)
    out = tmp_path / "o"
    rc, stdout, err = _run([bag, "--topic", CLOUD, "--out", out], capsys)
    assert rc == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete" and s["pairs"] == [] and s["counts"]["pairs"] == 3
    assert s["problems"] == [
        f"summary.json holds no pair rows (see pairs.jsonl): {out}/summary.json: "
        f"cannot write (No space left on device); its previous content is kept"
    ]
    assert len((out / "pairs.jsonl").read_text().splitlines()) == 3


def test_json_copy_that_cannot_be_written(bag, tmp_path, capsys):
    rc, stdout, err = _run(
        [bag, "--topic", CLOUD, "--out", tmp_path / "o", "--json", tmp_path / "no" / "s.json"], capsys
    )
    assert rc == 2 and "status complete" in stdout
    assert err == (
        f"dipr_replay: error: --json {tmp_path}/no/s.json: cannot write (No such file "
        f"or directory); nothing was written\n"
    )


def test_a_bad_option_writes_nothing_and_the_corrected_rerun_runs(bag, tmp_path, capsys):
    out = tmp_path / "o"
    rc, _, err = _run([bag, "--topic", CLOUD, "--out", out, "--keyframe-distance", "-1"], capsys)
    assert rc == 2 and err.startswith("dipr_replay: error: odometry.keyframe_distance: -1.0 is out of range")
    assert not out.exists()
    rc, stdout, _ = _run([bag, "--topic", CLOUD, "--out", out], capsys)
    assert rc == 0 and "status complete" in stdout


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_save_map_writes_the_registered_scans(bag, tmp_path, capsys, suffix):
    from dipr_ros.io.readers.clouds import load_cloud

    path = tmp_path / f"map{suffix}"
    rc, _, _ = _run(
        [bag, "--topic", CLOUD, "--out", tmp_path / "o", "--save-map", path, "--map-voxel", "0.5"], capsys
    )
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert rc == 0 and summary["map"] == {
        "path": str(path),
        "points": summary["map"]["points"],
        "scans": 4,
        "voxel_m": 0.5,
        "written": True,
    }
    points, _ = load_cloud(path)
    assert len(points) == summary["map"]["points"] > 100 and summary["outputs"]["map"] == str(path)
    # one point per 0.5 m voxel: no two map points share a voxel
    cells = np.floor(points.astype(np.float64) / 0.5)
    assert len(np.unique(cells, axis=0)) == len(points)


def test_save_map_options_are_checked_before_any_output(bag, tmp_path, capsys):
    for extra, message in [
        (["--save-map", tmp_path / "m.txt"], "m.txt: map format '.txt'; expected .ply or .pcd"),
        (["--save-map", tmp_path / "m.ply", "--map-voxel", "0"], "--map-voxel 0.0 / --map-max-points"),
    ]:
        rc, _, err = _run([bag, "--topic", CLOUD, "--out", tmp_path / "o", *extra], capsys)
        assert rc == 2 and message in err and not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------
# a real full disk: a tmpfs of a few pages in a user and mount namespace of its own


def _tmpfs_available(tmp_path) -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(
        ["unshare", "-r", "-m", "sh", "-c", f"mount -t tmpfs -o size=16k tmpfs {tmp_path}"],
        capture_output=True,
        timeout=30,
    )
    return probe.returncode == 0


@pytest.mark.slow
@pytest.mark.parametrize("size", ["48k", "64k"])
def test_replay_on_a_full_tmpfs(bag, tmp_path, size):
    """Whatever fills first (a pose file, the bag, a commit): exit 2 with one line naming the
    file and the reason, no traceback; every output left is complete: whole lines, a bag that
    reads back (or none), summary.json saying failed."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if not _tmpfs_available(mnt):
        pytest.skip("no tmpfs in a user namespace here (unshare -r -m not permitted)")
    out, keep = mnt / "o", tmp_path / "kept"
    cmd = (
        f"mount -t tmpfs -o size={size} tmpfs {mnt} && {sys.executable} -m dipr_ros.tools.replay "
        f"{bag} --topic {CLOUD} --gt-topic {GT} --out {out} {' '.join(FAST)}; rc=$?; "
        f"cp -a {out} {keep}; exit $rc"
    )
    proc = subprocess.run(
        ["unshare", "-r", "-m", "sh", "-c", cmd],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stdout == "" and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"dipr_replay: error: {out}/")
    assert "(No space left on device)" in proc.stderr or "database or disk is full" in proc.stderr
    s = json.loads((keep / "summary.json").read_text())
    assert s["status"] == "failed" and s["failure"] in proc.stderr
    poses = traj.read_tum(keep / "poses_tum.txt")
    assert len(poses) == s["counts"]["poses"] == len(traj.read_kitti(keep / "poses_kitti.txt"))
    for line in (keep / "pairs.jsonl").read_text().splitlines():
        json.loads(line)
    if (keep / "bag").exists():
        with bagio.BagReader(keep / "bag") as r:
            assert not r.damaged and len(list(r.messages())) == sum(t.count for t in r.topics.values())
