"""Completion of a task's outputs, so that nothing half-written is ever taken as done.

A task writes into a working folder of its own under `<out>/.tmp/` (a new one per attempt), then
writes its `done` marker there, last, and renames the folder to its place in one step. A folder
counts as complete only when its `done` marker reads back, names the same fingerprint (the same
input and options) and every file it lists is there with the size it had: a folder without one
(a crash, a killed worker, an older run) or with another fingerprint is redone. An attempt that
finds its place taken by a complete folder of the same fingerprint (another attempt of the same
task got there first) drops its own copy, so a task's outputs exist once.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
from pathlib import Path

from ...io.output_files import write_atomic

DONE = "done"
TMP = ".tmp"
ATTEMPTS = "attempts"
# the statuses whose outputs are kept as done (a failed task publishes nothing)
DONE_STATUSES = ("complete", "partial", "empty")


def safe_name(task_id: str) -> str:
    """A task id as one file name."""
    return task_id.replace("/", "__")


def work_folder(out_root: Path, task_id: str, attempt: int) -> Path:
    """A new, empty working folder for one attempt of a task."""
    path = out_root / TMP / f"{safe_name(task_id)}.{attempt}.{secrets.token_hex(4)}"
    path.mkdir(parents=True)
    return path


def next_attempt(out_root: Path, task_id: str) -> int:
    """The number of this attempt of the task in this run (1 first; a retry after its worker
    died counts on), recorded by creating a file per attempt."""
    folder = out_root / TMP / ATTEMPTS
    folder.mkdir(parents=True, exist_ok=True)
    n = 1
    while True:
        try:
            os.close(os.open(folder / f"{safe_name(task_id)}.{n}", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            return n
        except FileExistsError:
            n += 1


def listing(folder: Path) -> dict:
    """{relative path: size} of every file under `folder` (the marker left out)."""
    return {
        str(p.relative_to(folder)): p.stat().st_size
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.name != DONE
    }


def write_done(folder: Path, fingerprint: str, record: dict) -> None:
    """The `done` marker of `folder`: the task's record, its fingerprint and the files there."""
    marker = {"fingerprint": fingerprint, "files": listing(folder), "record": record}
    write_atomic(folder / DONE, json.dumps(marker, indent=1))


def read_done(folder: Path, fingerprint: str) -> dict | None:
    """The record of a complete folder: its marker reads back with this fingerprint and a done
    status, and every file it lists is there with its size; None otherwise."""
    try:
        marker = json.loads((folder / DONE).read_text())
        if marker["fingerprint"] != fingerprint or marker["record"]["status"] not in DONE_STATUSES:
            return None
        for name, size in marker["files"].items():
            if (folder / name).stat().st_size != size:
                return None
        return marker["record"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def publish(work: Path, final: Path, fingerprint: str, record: dict) -> bool:
    """Mark `work` done and rename it to `final` (an incomplete folder there is replaced); False
    when a complete folder of the same fingerprint was there already (then `work` is removed)."""
    write_done(work, fingerprint, record)
    final.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(3):
        try:
            os.rename(work, final)
            return True
        except OSError:
            if not final.exists():
                raise
        if read_done(final, fingerprint) is not None:
            shutil.rmtree(work, ignore_errors=True)
            return False
        # an incomplete folder (or another fingerprint's): set aside, then removed
        aside = work.parent / f"{work.name}.replaced"
        try:
            os.rename(final, aside)
        except FileNotFoundError:
            continue
        shutil.rmtree(aside, ignore_errors=True)
    raise OSError(f"{final}: could not be replaced by {work}")


def remove_quietly(path: Path) -> None:
    """Remove a folder or file, if it is there."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            path.unlink()
        except OSError:
            pass
