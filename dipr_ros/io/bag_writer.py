"""Writing rosbag2 bags (sqlite3 or mcap) with the Jazzy types, finalised on close even after an
exception or Ctrl-C, so that what was written stays readable; storage errors (a full disk) are
raised as OutputError naming the bag."""

from __future__ import annotations

import sqlite3
from contextlib import contextmanager
from pathlib import Path

from .output_files import OutputError
from .ros_types import BagError, typestore

STORAGES = ("sqlite3", "mcap")


class BagWriter:
    """Writes a rosbag2 bag (sqlite3 or mcap, metadata version 9) with the Jazzy types.

    `close()` (also on leaving the `with` block, whatever the exception, Ctrl-C included)
    finalises the bag so that every message written so far can be read back. A storage that
    cannot be written (full disk, no permission) raises OutputError."""

    def __init__(self, path: str | Path, storage: str = "sqlite3", version: int = 9):
        from rosbags.rosbag2 import StoragePlugin, Writer

        if storage not in STORAGES:
            raise BagError(f"storage {storage!r}: expected one of {list(STORAGES)}")
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            raise BagError(f"{self.path} exists already; rosbag2 output must be a new folder")
        plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
        self._conns: dict[str, object] = {}
        self.count = 0
        self.closed = True
        self._writer = Writer(self.path, version=version, storage_plugin=plugin)
        with self._storage("creating"):
            self._writer.open()
        self.closed = False

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Declare a topic (idempotent for the same type)."""
        if topic not in self._conns:
            with self._storage("declaring a topic in"):
                self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=typestore())

    def write(self, topic: str, timestamp_ns: int, msg, msgtype: str | None = None) -> None:
        """Serialise a rosbags message and write it (declaring the topic on first use)."""
        msgtype = msgtype or msg.__msgtype__
        self.add_topic(topic, msgtype)
        self.write_raw(topic, timestamp_ns, typestore().serialize_cdr(msg, msgtype))

    def write_raw(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        """Write already serialised CDR bytes to a declared topic."""
        connection = self._conns[topic]
        with self._storage("writing"):
            self._writer.write(connection, int(timestamp_ns), data)
        self.count += 1

    def flush(self) -> None:
        """Commit pending sqlite3 rows to disk (the mcap writer buffers whole chunks)."""
        conn = getattr(self._writer.storage, "conn", None)
        if conn is not None:
            with self._storage("committing"):
                conn.commit()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            with self._storage("closing"):
                self._writer.close()

    @contextmanager
    def _storage(self, doing: str):
        """Storage errors (sqlite3, OS) as OutputError naming the bag."""
        try:
            yield
        except (OSError, sqlite3.Error) as exc:
            raise OutputError(
                f"{self.path}: {doing} the bag failed ({type(exc).__name__}: "
                f"{exc}) after {self.count} message(s)"
            ) from None

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
