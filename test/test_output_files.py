"""dipr_ros.io.output_files: no write through a symbolic link or outside the folder, whole lines
and whole files only when a write fails (a file size limit stands in for a full disk)."""

from __future__ import annotations

import os
import resource
from contextlib import contextmanager

import numpy as np
import pytest

from dipr_ros.io import trajectory as traj
from dipr_ros.io.output_files import LineFile, OutputError, OutputFolder, write_atomic


@contextmanager
def file_size_limit(nbytes: int):
    """Writes beyond `nbytes` in any file fail with EFBIG (Python ignores SIGXFSZ), as on a full
    disk: a write is cut short, the next one fails."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))


def test_links_are_refused(victim, tmp_path):
    out = tmp_path / "out"
    os.symlink(victim, out / "poses_tum.txt")
    with pytest.raises(
        OutputError,
        match=f"{out}/poses_tum.txt is a symbolic link \\(to {victim}\\); "
        "refusing to write through it: remove it or choose "
        "another output folder",
    ):
        LineFile(out / "poses_tum.txt")
    with pytest.raises(OutputError, match="is a symbolic link"):
        OutputFolder(out).refuse_links(["summary.json", "poses_tum.txt"])
    assert victim.read_text() == "keep me"


def test_atomic_write_replaces_a_link_never_its_target(victim, tmp_path):
    out = tmp_path / "out"
    os.symlink(victim, out / "summary.json")
    os.symlink(victim, out / "summary.json.tmp")  # the temporary name of old
    write_atomic(out / "summary.json", '{"status": "complete"}')
    assert not (out / "summary.json").is_symlink()
    assert (out / "summary.json").read_text() == '{"status": "complete"}'
    assert victim.read_text() == "keep me"
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "summary.json.tmp"]


@pytest.mark.parametrize("name", ["../x", "a/b", "", ".", "..", "x\0y"])
def test_names_outside_the_folder_are_refused(tmp_path, name):
    with pytest.raises(OutputError, match="not a plain file name inside"):
        OutputFolder(tmp_path).path(name)


def test_line_file_keeps_whole_lines_when_a_write_fails(tmp_path):
    f = LineFile(tmp_path / "rows.jsonl")
    with file_size_limit(100), pytest.raises(OSError, match="File too large"):
        for _ in range(10):
            f.write_line("x" * 29)  # 30 bytes a line: the fourth is cut at byte 100
    f.close()
    assert f.lines == 3 and (tmp_path / "rows.jsonl").read_text() == ("x" * 29 + "\n") * 3


def test_trajectory_writer_keeps_the_poses_written_before(tmp_path):
    """A pose that fits one file but not the next is taken back from both."""
    w = traj.TrajectoryWriter(tmp_path / "t.txt", tmp_path / "k.txt")
    w.add(0, np.eye(4))  # a TUM line is 40 bytes, a KITTI line 48
    with file_size_limit(90), pytest.raises(OutputError) as err:
        w.add(1, np.eye(4))
    w.close()
    assert str(err.value) == (
        f"{tmp_path}/k.txt: cannot write (File too large); the 1 pose(s) written before are kept"
    )
    assert len(traj.read_tum(tmp_path / "t.txt")) == len(traj.read_kitti(tmp_path / "k.txt")) == 1


def test_atomic_write_that_fails_keeps_the_previous_content(tmp_path):
    path = tmp_path / "summary.json"
    path.write_text("old")
    with file_size_limit(100), pytest.raises(OutputError) as err:
        write_atomic(path, "n" * 1000)
    assert str(err.value) == f"{path}: cannot write (File too large); its previous content is kept"
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["summary.json"]
    with file_size_limit(100), pytest.raises(OutputError, match="; nothing was written$"):
        write_atomic(tmp_path / "new.json", "n" * 1000)


def test_a_file_that_cannot_be_created_is_named(tmp_path):
    with pytest.raises(
        OutputError,
        match=f"{tmp_path}/no/such.txt: cannot write "
        r"\(No such file or directory\)",
    ):
        LineFile(tmp_path / "no" / "such.txt")
