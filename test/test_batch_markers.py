"""dipr_batch's completion markers (dipr_ros.tools.batch.markers): outputs published whole with a
`done` marker, nothing half-written or stale taken as done, each task's outputs once."""

from __future__ import annotations

import json

from dipr_ros.tools.batch import markers


def _work(root, task_id="bag1", attempt=1, files=None):
    work = markers.work_folder(root, task_id, attempt)
    for name, text in (files or {"poses_tum.txt": "1 2 3\n", "bag/x.db3": "db"}).items():
        (work / name).parent.mkdir(parents=True, exist_ok=True)
        (work / name).write_text(text)
    return work


def test_publish_and_read_back(tmp_path):
    work = _work(tmp_path)
    assert work.parent == tmp_path / markers.TMP
    final = tmp_path / "bag1"
    assert markers.publish(work, final, "fp1", {"status": "complete", "scans": 5})
    assert not work.exists() and (final / "poses_tum.txt").read_text() == "1 2 3\n"
    marker = json.loads((final / markers.DONE).read_text())
    assert marker["files"] == {"bag/x.db3": 2, "poses_tum.txt": 6}
    assert markers.read_done(final, "fp1") == {"status": "complete", "scans": 5}


def test_nothing_half_written_or_stale_is_done(tmp_path):
    final = tmp_path / "bag1"
    markers.publish(_work(tmp_path), final, "fp1", {"status": "complete"})
    assert markers.read_done(final, "fp2") is None  # other input or options
    (final / "poses_tum.txt").write_text("1 2")  # cut short
    assert markers.read_done(final, "fp1") is None
    (final / "poses_tum.txt").write_text("1 2 3\n")
    assert markers.read_done(final, "fp1") is not None
    (final / "bag" / "x.db3").unlink()
    assert markers.read_done(final, "fp1") is None
    # a folder without a marker (a crash before it), a broken marker, a failed record
    half = tmp_path / "half"
    half.mkdir()
    (half / "poses_tum.txt").write_text("1 2 3\n")
    assert markers.read_done(half, "fp1") is None
    (half / markers.DONE).write_text('{"fingerprint": "fp1", "files": {}, "rec')
    assert markers.read_done(half, "fp1") is None
    markers.write_done(half, "fp1", {"status": "failed"})
    assert markers.read_done(half, "fp1") is None
    markers.write_done(half, "fp1", {"status": "partial"})
    assert markers.read_done(half, "fp1") == {"status": "partial"}


def test_an_incomplete_folder_is_replaced(tmp_path):
    final = tmp_path / "bag1"
    final.mkdir()
    (final / "poses_tum.txt").write_text("half")
    (final / "leftover.txt").write_text("from a killed run")
    assert markers.publish(_work(tmp_path), final, "fp1", {"status": "complete"})
    assert sorted(p.name for p in final.iterdir()) == ["bag", "done", "poses_tum.txt"]
    assert list((tmp_path / markers.TMP).iterdir()) == []  # the old folder is gone too


def test_a_second_attempt_does_not_duplicate(tmp_path):
    """Two attempts of one task (a worker taken for dead that was not): the first published
    stays, the second's copy is dropped."""
    final = tmp_path / "bag1"
    first, second = _work(tmp_path, attempt=1), _work(tmp_path, attempt=2, files={"poses_tum.txt": "1 2 3\n"})
    assert markers.publish(first, final, "fp1", {"status": "complete", "attempt": 1})
    assert not markers.publish(second, final, "fp1", {"status": "complete", "attempt": 2})
    assert not second.exists()
    assert markers.read_done(final, "fp1")["attempt"] == 1
    assert (final / "bag" / "x.db3").exists()


def test_attempts_are_counted(tmp_path):
    assert [markers.next_attempt(tmp_path, "set/chunk_0001") for _ in range(3)] == [1, 2, 3]
    assert markers.next_attempt(tmp_path, "set/chunk_0002") == 1
    names = sorted(p.name for p in (tmp_path / markers.TMP / markers.ATTEMPTS).iterdir())
    assert names == ["set__chunk_0001.1", "set__chunk_0001.2", "set__chunk_0001.3", "set__chunk_0002.1"]
