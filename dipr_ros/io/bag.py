"""rosbag2 reading and writing with the `rosbags` library (no ROS install needed).

* `BagReader`: any rosbag2 (a folder with metadata.yaml of any ROS 2 distro's version, or a bare
  .db3 / .mcap file), sqlite3 or mcap. A damaged bag (corrupt or truncated storage, unreadable
  metadata) is scanned for what is still readable; every problem is kept in `problems` with a
  message that says what was wrong.
* `BagWriter`: rosbag2 output (sqlite3 or mcap), finalised on close even after an exception or
  Ctrl-C, so that what was written stays readable.
* Message builders (rosbags dataclasses of the Jazzy typestore) for PointCloud2, PoseStamped,
  nav_msgs/Odometry, DiagnosticArray and rosgraph_msgs/Clock, and pose extraction from
  PoseStamped / PoseWithCovarianceStamped / Odometry / TransformStamped.
* `write_drive_bag`: a simulated drive (dipr_ros.sim.lidar_drive) as a bag, for tests and benchmarks.
"""

from __future__ import annotations

import os
import sqlite3
import struct
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from ..core.errors import DiprError
from ..core.geometry import quaternion_to_rotation, rotation_to_quaternion
from . import pointcloud2

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK = "rosgraph_msgs/msg/Clock"
POSE_TYPES = (POSE_STAMPED, ODOMETRY, POSE_COV_STAMPED, TRANSFORM_STAMPED)
STORAGES = ("sqlite3", "mcap")
_SUFFIX = {".db3": "sqlite3", ".mcap": "mcap"}


class BagError(DiprError):
    """A bag that cannot be read or written, or a topic that is missing or of the wrong type."""


@lru_cache(maxsize=1)
def _jazzy_fielddefs():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def typestore():
    """The shared rosbags typestore of ROS 2 Jazzy (types found in bags are added to it)."""
    return _jazzy_fielddefs()


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time (sec, nanosec) as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_sec(ns: int) -> float:
    """Nanoseconds as float seconds."""
    return ns / 1e9


@dataclass
class TopicInfo:
    """One topic of a bag."""
    name: str
    msgtype: str
    count: int  # message count according to the bag's index (may be wrong for a damaged bag)
    qos: list = field(default_factory=list)  # offered QoS profiles (rosbags Qos), may be empty


@dataclass
class BagMessage:
    """One serialised message, in the order the bag yields them."""
    topic: str
    msgtype: str
    timestamp: int  # bag (receive) time, ns
    data: bytes
    connection: object = None  # rosbags Connection when read normally, None when salvaged


# ---------------------------------------------------------------------------------------------
# salvage readers for damaged storage files

def _salvage_sqlite(path: Path, problems: list, topic_names: dict | None = None,
                    expected: int = 0) -> tuple[dict, Iterator | None]:
    """(topics by id {id: (name, type)}, message iterator) from a damaged .db3, row by row.

    A truncated file is opened with writable_schema (SQLite then accepts a file shorter than its
    header says); rows are probed by id up to max(id) or, when the index is unreadable, up to
    `expected` and then until 256 ids in a row fail."""
    try:
        conn = sqlite3.connect(f"file:{path}?immutable=1&mode=ro", uri=True)
        conn.execute("PRAGMA writable_schema=ON")
    except sqlite3.Error as exc:
        problems.append(f"{path.name}: cannot open as SQLite: {exc}")
        return {}, None
    topics: dict = {}
    try:
        for tid, name, typ in conn.execute("SELECT id, name, type FROM topics"):
            topics[int(tid)] = (str(name), str(typ))
    except sqlite3.Error as exc:
        problems.append(f"{path.name}: topics table unreadable ({exc}): not a rosbag2 sqlite3 "
                        f"file, or its first pages are damaged")
        if topic_names:
            topics = dict(topic_names)
    try:
        (max_id,) = conn.execute("SELECT max(id) FROM messages").fetchone()
        max_id = int(max_id or 0)
    except sqlite3.Error:
        max_id = -1

    def rows():
        bad, i, fails = [], 1, 0
        try:
            while True:
                if max_id >= 0 and i > max_id:
                    break
                if max_id < 0 and i > expected and fails >= 256:
                    break
                try:
                    row = conn.execute("SELECT topic_id, timestamp, data FROM messages WHERE id=?",
                                       (i,)).fetchone()
                except sqlite3.Error:
                    row = False
                if row is None:  # a gap (deleted row), not damage
                    fails += 1
                elif row is False or int(row[0]) not in topics or row[2] is None:
                    bad.append(i)
                    fails += 1
                else:
                    fails = 0
                    tid, ts, data = row
                    yield topics[int(tid)][0], topics[int(tid)][1], int(ts), bytes(data)
                i += 1
        finally:
            conn.close()
            bad = [b for b in bad if max_id >= 0 or b <= max(expected, 0) or b < i - fails]
            if bad:
                problems.append(f"{path.name}: {len(bad)} message row(s) unreadable "
                                f"(ids {_ranges(bad)}): the file is corrupt or truncated")
    return topics, rows()


def _ranges(ids: list) -> str:
    out, start, prev = [], None, None
    for i in ids:
        if start is None:
            start = prev = i
        elif i == prev + 1:
            prev = i
        else:
            out.append(f"{start}-{prev}" if prev != start else str(start))
            start = prev = i
    if start is not None:
        out.append(f"{start}-{prev}" if prev != start else str(start))
    return ", ".join(out)


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _plausible_chunk(buf: bytes, pos: int, end: int) -> bool:
    """Does a chunk record (opcode 0x06) start at pos?"""
    if pos + 9 + 40 > end or buf[pos] != 0x06:
        return False
    (length,) = struct.unpack_from("<Q", buf, pos + 1)
    if length < 40 or pos + 9 + length > end:
        return False
    t0, t1, _usize, _crc, clen = struct.unpack_from("<QQQII", buf, pos + 9)
    if t0 > t1 or clen > 8 or pos + 9 + 32 + clen + 8 > end:
        return False
    comp = bytes(buf[pos + 9 + 32: pos + 9 + 32 + clen])
    if comp not in (b"", b"zstd", b"lz4"):
        return False
    (csize,) = struct.unpack_from("<Q", buf, pos + 9 + 32 + clen)
    return 32 + clen + 8 + csize == length


def _chunk_header_ok(buf: bytes, pos: int, end: int) -> bool:
    """Is there an uncompressed chunk header at pos (the records may be cut off)?"""
    if pos + 9 + 40 > end:
        return False
    t0, t1, _usize, _crc, clen = struct.unpack_from("<QQQII", buf, pos + 9)
    return t0 <= t1 and clen == 0


def _mcap_records(buf: bytes, start: int, end: int, where: str, problems: list,
                  resync: bool = False):
    """(opcode, content offset, length) of the records in buf[start:end]. A record that does not
    fit (truncation or garbage) is reported in `problems`; with resync the scan goes on at the
    next plausible chunk record, else it stops."""
    pos = start
    while pos < end:
        op = buf[pos]
        length = struct.unpack_from("<Q", buf, pos + 1)[0] if pos + 9 <= end else None
        if resync and length is not None and op == 0x06 and pos + 9 + length > end \
                and _chunk_header_ok(buf, pos, end):
            problems.append(f"{where}: the chunk at byte {pos} is cut off after {end - pos - 9} "
                            f"of {length} bytes: the file is truncated; reading what is there")
            yield op, pos + 9, end - pos - 9
            return
        if length is None or op == 0 or pos + 9 + length > end:
            what = (f"truncated record header at byte {pos}" if length is None else
                    f"record at byte {pos} (opcode 0x{op:02x}, length {length}) runs past the "
                    f"end of the data ({end} bytes)")
            nxt = -1
            if resync:
                nxt = buf.find(b"\x06", pos + 1, end)
                while nxt >= 0 and not _plausible_chunk(buf, nxt, end):
                    nxt = buf.find(b"\x06", nxt + 1, end)
            if nxt < 0:
                problems.append(f"{where}: {what}: the file is truncated or corrupt; the rest "
                                f"({end - pos} bytes) is unreadable")
                return
            problems.append(f"{where}: {what}: corrupt data; skipped {nxt - pos} bytes to the "
                            f"next chunk at byte {nxt}")
            pos = nxt
            continue
        yield op, pos + 9, length
        pos += 9 + length


def _mcap_string(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4: pos + 4 + n]).decode("utf-8"), pos + 4 + n


def _salvage_mcap(path: Path, problems: list) -> tuple[dict, Iterator | None]:
    """(channels {id: (topic, type)}, message iterator) from a damaged .mcap: a linear scan of its
    records (a first pass collects the schemas and channels, wherever they are); unreadable
    records and chunks are skipped and reported."""
    import mmap
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
    except (OSError, ValueError) as exc:
        problems.append(f"{path.name}: cannot read: {exc}")
        return {}, None
    if buf[: len(_MCAP_MAGIC)] != _MCAP_MAGIC:
        problems.append(f"{path.name}: not an MCAP file (bad magic bytes at the start)")
        return {}, None
    schemas: dict = {}
    channels: dict = {}

    def parse(data, start: int, end: int, where: str, report: list, messages: bool):
        for op, off, length in _mcap_records(data, start, end, where, report,
                                             resync=data is buf):
            try:
                if op == 0x03:  # schema
                    (sid,) = struct.unpack_from("<H", data, off)
                    name, _ = _mcap_string(data, off + 2)
                    schemas[sid] = name
                elif op == 0x04:  # channel
                    cid, sid = struct.unpack_from("<HH", data, off)
                    topic, _ = _mcap_string(data, off + 4)
                    channels[cid] = (topic, schemas.get(sid, channels.get(cid, ("", ""))[1]))
                elif op == 0x05 and messages:  # message
                    cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", data, off)
                    if cid in channels:
                        yield channels[cid][0], channels[cid][1], int(log_time), \
                            bytes(data[off + 22: off + length])
                elif op == 0x06 and data is buf:  # chunk
                    _t0, _t1, usize, crc = struct.unpack_from("<QQQI", data, off)
                    comp, p = _mcap_string(data, off + 28)
                    (csize,) = struct.unpack_from("<Q", data, p)
                    cut = p + 8 + csize > off + length
                    if cut and comp:
                        raise ValueError("compressed chunk data exceeds the chunk record")
                    raw = bytes(data[p + 8: min(p + 8 + csize, off + length)])
                    if cut:  # uncompressed and truncated: parse the records that are complete
                        yield from parse(raw, 0, len(raw), f"{where}: cut-off chunk at byte "
                                                            f"{off - 9}", report, messages)
                        continue
                    if comp:
                        from rosbags.rosbag2.storage_mcap import decompress
                        inner = decompress(raw, comp, usize, crc)
                    else:
                        inner = raw
                        if len(inner) != usize:
                            raise ValueError(f"chunk size {len(inner)} != {usize}")
                        if crc and zlib.crc32(inner) != crc:
                            raise ValueError("chunk checksum mismatch")
                    yield from parse(inner, 0, len(inner), f"{where}: chunk at byte {off - 9}",
                                     report, messages)
                elif op == 0x02:  # footer
                    return
            except Exception as exc:  # noqa: BLE001 - a garbage record, whatever the parser says
                report.append(f"{where}: record at byte {off - 9} (opcode 0x{op:02x}) is "
                              f"corrupt ({type(exc).__name__}: {exc}); skipped")

    for _ in parse(buf, len(_MCAP_MAGIC), len(buf), path.name, [], False):
        pass  # first pass: schemas and channels only

    def messages():
        try:
            yield from parse(buf, len(_MCAP_MAGIC), len(buf), path.name, problems, True)
        finally:
            if isinstance(buf, mmap.mmap):
                buf.close()
    return dict(channels), messages()


def _mcap_channels(path: Path) -> dict:
    """The channels of a damaged .mcap."""
    channels, it = _salvage_mcap(path, [])
    if it is not None:
        it.close()
    return channels


def _sqlite_topics(path: Path) -> dict:
    topics, it = _salvage_sqlite(path, [])
    if it is not None:
        it.close()
    return topics


# ---------------------------------------------------------------------------------------------
# reader

class BagReader:
    """Reads a rosbag2 bag: a folder with metadata.yaml, or a bare .db3 / .mcap storage file.

    Use as a context manager. `topics` lists what the bag holds; `messages(topics)` yields
    `BagMessage`s in time order; `deserialize(msg)` gives a rosbags dataclass. A bag that the
    normal reader refuses, or that fails part-way, is scanned for its readable messages; each
    problem is appended to `problems` (the bag is then `damaged`).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.problems: list[str] = []
        self.storage = ""
        self.files: list[Path] = []
        self.topics: dict[str, TopicInfo] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.metadata_version: int | None = None
        self.ros_distro: str | None = None
        self._reader = None
        self._salvage_topics: dict[Path, dict] = {}
        self.damaged = False
        self._expected = 0
        self._locate()

    # -- opening --------------------------------------------------------------------------------
    def _locate(self) -> None:
        p = self.path
        expect = "expected a rosbag2 folder with metadata.yaml, or a .db3 / .mcap file"
        if not p.exists():
            raise BagError(f"bag not found: {p} ({expect})")
        if p.is_file():
            if p.suffix not in _SUFFIX:
                raise BagError(f"{p}: not a rosbag2 storage file ({expect})")
            self.files, self.storage = [p], _SUFFIX[p.suffix]
            return
        files = sorted(f for f in p.iterdir() if f.suffix in _SUFFIX and f.is_file())
        meta = p / "metadata.yaml"
        if meta.is_file():
            rel = self._metadata_files(meta)
            if rel:
                listed = [p / Path(r).name for r in rel]
                files = [f for f in listed if f.exists()] or files
        if not files and not meta.is_file():
            raise BagError(f"{p}: no metadata.yaml and no .db3 / .mcap file in it ({expect})")
        if not files:
            raise BagError(f"{p}: metadata.yaml lists no storage file that exists "
                           f"(the .db3 / .mcap files are missing)")
        kinds = {_SUFFIX[f.suffix] for f in files}
        self.files, self.storage = files, "+".join(sorted(kinds))

    def _metadata_files(self, meta: Path) -> list[str]:
        try:
            from ruamel.yaml import YAML
            info = YAML(typ="safe").load(meta.read_text())["rosbag2_bagfile_information"]
            self.metadata_version = int(info.get("version"))
            self._expected = int(info.get("message_count") or 0)
            return [str(x) for x in info.get("relative_file_paths") or []]
        except Exception:  # noqa: BLE001 - reported when the normal reader fails on it
            return []

    def open(self) -> "BagReader":
        from rosbags.rosbag2 import Reader
        try:
            reader = Reader(self.path)
            reader.open()
        except Exception as exc:  # noqa: BLE001 - ReaderError, apsw / OS / YAML errors
            hint = ""
            if "end magic" in str(exc) or "footer" in str(exc).lower():
                hint = " - the mcap file is truncated (or its writer never closed it)"
            elif "malformed" in str(exc):
                hint = " - the sqlite3 file is corrupt or truncated"
            self._mark(f"the bag cannot be opened normally ({type(exc).__name__}: {exc}{hint}); "
                       f"scanning its storage file(s) for readable messages")
            self._open_salvage()
            return self
        self._reader = reader
        try:
            self.ros_distro = getattr(reader, "ros_distro", None)
        except Exception:  # noqa: BLE001
            self.ros_distro = None
        for c in reader.connections:
            info = self.topics.get(c.topic)
            if info is None:
                qos = list(getattr(c.ext, "offered_qos_profiles", None) or [])
                self.topics[c.topic] = TopicInfo(c.topic, c.msgtype, int(c.msgcount), qos)
            else:
                info.count += int(c.msgcount)
        if reader.message_count:
            self.start_ns, self.end_ns = int(reader.start_time), int(reader.end_time)
        self._register_types(reader.connections)
        return self

    def _mark(self, problem: str) -> None:
        self.damaged = True
        self.problems.append(problem)

    def _open_salvage(self) -> None:
        for f in self.files:
            chans = _sqlite_topics(f) if f.suffix == ".db3" else _mcap_channels(f)
            self._salvage_topics[f] = chans
            for name, typ in chans.values():
                if name not in self.topics:
                    self.topics[name] = TopicInfo(name, typ, 0)
        if not self.topics:
            self.problems.append("no readable topic in the storage file(s)")

    def _register_types(self, connections) -> None:
        """Add message types the Jazzy typestore lacks from the definitions stored in the bag."""
        from rosbags.interfaces import MessageDefinitionFormat
        from rosbags.typesys import get_types_from_idl, get_types_from_msg
        ts = typestore()
        for c in connections:
            if c.msgtype in ts.fielddefs or c.msgdef.format == MessageDefinitionFormat.NONE:
                continue
            try:
                if c.msgdef.format == MessageDefinitionFormat.MSG:
                    typs = get_types_from_msg(c.msgdef.data, c.msgtype)
                else:
                    sep = "=" * 80 + "\n"
                    typs = {}
                    parts = c.msgdef.data.split(sep)[1:] if c.msgdef.data.startswith(sep + "IDL: ") \
                        else [None]
                    for part in parts:
                        idl = c.msgdef.data if part is None else part.split("\n", 1)[1]
                        typs.update(get_types_from_idl(idl))
                ts.register({k: v for k, v in typs.items() if k not in ts.fielddefs})
            except Exception as exc:  # noqa: BLE001
                self.problems.append(f"topic {c.topic}: message type {c.msgtype} is not in the "
                                     f"Jazzy typestore and its definition in the bag could not "
                                     f"be used ({exc})")

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:  # noqa: BLE001
                pass
            self._reader = None

    def __enter__(self) -> "BagReader":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- queries --------------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def topic_table(self) -> str:
        """'name (type, N msgs)' lines for messages."""
        return "; ".join(f"{t.name} ({t.msgtype}, {t.count} msgs)" for t in self.topics.values()) \
            or "(no topics)"

    def require_topic(self, topic: str, types: Sequence[str], role: str) -> TopicInfo:
        """The TopicInfo of `topic`, or BagError saying it is missing / of the wrong type."""
        info = self.topics.get(topic)
        if info is None:
            matching = [t.name for t in self.topics.values() if t.msgtype in types]
            hint = f"; {' / '.join(types)} topics in this bag: {matching}" if matching else ""
            raise BagError(f"{role} topic {topic!r} is not in the bag {self.path}. Topics: "
                           f"{self.topic_table()}{hint}")
        if info.msgtype not in types:
            matching = [t.name for t in self.topics.values() if t.msgtype in types]
            raise BagError(f"{role} topic {topic!r} is {info.msgtype}, expected "
                           f"{' or '.join(types)}"
                           + (f"; topics of that type in this bag: {matching}" if matching else
                              "; the bag has no topic of that type"))
        return info

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages of `topics` (all when None) in bag order; read errors go to `problems`."""
        wanted = None if topics is None else set(topics)
        seen: set = set()
        if self._reader is not None:
            conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
            if not conns:
                return
            count = 0
            try:
                for conn, ts, data in self._reader.messages(connections=conns):
                    seen.add((conn.topic, int(ts), len(data)))
                    count += 1
                    yield BagMessage(conn.topic, conn.msgtype, int(ts), data, conn)
                return
            except (KeyboardInterrupt, GeneratorExit):
                raise
            except Exception as exc:  # noqa: BLE001 - apsw.CorruptError, ReaderError, struct...
                self._mark(f"reading stopped after {count} message(s): {type(exc).__name__}: "
                           f"{exc}; scanning the storage file(s) for the rest")
        yield from self._salvage_messages(wanted, seen)

    def _salvage_messages(self, wanted, seen) -> Iterator[BagMessage]:
        for f in self.files:
            before = len(self.problems)
            if f.suffix == ".db3":
                _, it = _salvage_sqlite(f, self.problems, self._salvage_topics.get(f),
                                        self._expected)
            else:
                _, it = _salvage_mcap(f, self.problems)
            if it is None:
                continue
            n = 0
            for topic, typ, ts, data in it:
                if wanted is not None and topic not in wanted:
                    continue
                if (topic, ts, len(data)) in seen:
                    continue
                n += 1
                yield BagMessage(topic, typ, ts, data, None)
            if len(self.problems) > before:
                self.damaged = True

    def deserialize(self, msg: BagMessage):
        """The message as a rosbags dataclass; BagError when its bytes or type are unusable."""
        ts = typestore()
        if msg.msgtype not in ts.fielddefs:
            raise BagError(f"topic {msg.topic}: unknown message type {msg.msgtype} (not in the "
                           f"ROS 2 Jazzy typestore and no usable definition in the bag)")
        try:
            return ts.deserialize_cdr(msg.data, msg.msgtype)
        except Exception as exc:  # noqa: BLE001 - SerdeError, struct.error, AssertionError...
            raise BagError(f"topic {msg.topic}: message at t={msg.timestamp} ns cannot be "
                           f"deserialised as {msg.msgtype} ({type(exc).__name__}: {exc}); "
                           f"the message is corrupt") from None


# ---------------------------------------------------------------------------------------------
# writer

class BagWriter:
    """Writes a rosbag2 bag (sqlite3 or mcap, metadata version 9) with the Jazzy types.

    `close()` (also on leaving the `with` block, whatever the exception, Ctrl-C included)
    finalises the bag so that every message written so far can be read back."""

    def __init__(self, path: str | Path, storage: str = "sqlite3", version: int = 9):
        from rosbags.rosbag2 import StoragePlugin, Writer
        if storage not in STORAGES:
            raise BagError(f"storage {storage!r}: expected one of {list(STORAGES)}")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; rosbag2 output must be a new folder")
        plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
        self._writer = Writer(self.path, version=version, storage_plugin=plugin)
        self._writer.open()
        self._conns: dict[str, object] = {}
        self.count = 0
        self.closed = False

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Declare a topic (idempotent for the same type)."""
        if topic not in self._conns:
            self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=typestore())

    def write(self, topic: str, timestamp_ns: int, msg, msgtype: str | None = None) -> None:
        """Serialise a rosbags message and write it (declaring the topic on first use)."""
        msgtype = msgtype or msg.__msgtype__
        self.add_topic(topic, msgtype)
        self.write_raw(topic, timestamp_ns, typestore().serialize_cdr(msg, msgtype))

    def write_raw(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        """Write already serialised CDR bytes to a declared topic."""
        self._writer.write(self._conns[topic], int(timestamp_ns), data)
        self.count += 1

    def flush(self) -> None:
        """Commit pending sqlite3 rows to disk (the mcap writer buffers whole chunks)."""
        conn = getattr(self._writer.storage, "conn", None)
        if conn is not None:
            try:
                conn.commit()
            except Exception:  # noqa: BLE001 - best effort
                pass

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.close()

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# message builders (rosbags dataclasses)

def _types():
    return typestore().types


def make_time(ns: int):
    """builtin_interfaces/Time of integer nanoseconds."""
    s, n = divmod(int(ns), 1_000_000_000)
    return _types()["builtin_interfaces/msg/Time"](sec=int(s), nanosec=int(n))


def make_header(stamp_ns: int, frame_id: str):
    """std_msgs/Header."""
    return _types()["std_msgs/msg/Header"](stamp=make_time(stamp_ns), frame_id=str(frame_id))


def make_pose(T: np.ndarray):
    """geometry_msgs/Pose of a 4x4 transform."""
    t = _types()
    q = rotation_to_quaternion(np.asarray(T)[:3, :3])
    p = np.asarray(T, dtype=np.float64)[:3, 3]
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]),
                                                      z=float(q[2]), w=float(q[3])))


def pose_stamped(stamp_ns: int, frame_id: str, T: np.ndarray):
    """geometry_msgs/PoseStamped."""
    return _types()[POSE_STAMPED](header=make_header(stamp_ns, frame_id), pose=make_pose(T))


def odometry(stamp_ns: int, frame_id: str, child_frame_id: str, T: np.ndarray,
             linear=(0.0, 0.0, 0.0), angular=(0.0, 0.0, 0.0)):
    """nav_msgs/Odometry: pose T of child in frame, twist in the child frame, zero covariances."""
    t = _types()
    def vec(v):
        return t["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))
    cov = np.zeros(36, dtype=np.float64)
    return t[ODOMETRY](
        header=make_header(stamp_ns, frame_id), child_frame_id=str(child_frame_id),
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=make_pose(T), covariance=cov),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=vec(linear), angular=vec(angular)),
            covariance=cov.copy()))


def diagnostic_array(stamp_ns: int, statuses: Sequence[tuple]):
    """diagnostic_msgs/DiagnosticArray of (level, name, message, hardware_id, values dict)."""
    t = _types()
    out = []
    for level, name, message, hardware_id, values in statuses:
        kv = [t["diagnostic_msgs/msg/KeyValue"](key=str(k), value=str(v)) for k, v in values.items()]
        out.append(t["diagnostic_msgs/msg/DiagnosticStatus"](
            level=int(level), name=str(name),
            message=str(message), hardware_id=str(hardware_id), values=kv))
    return t[DIAGNOSTIC_ARRAY](header=make_header(stamp_ns, ""), status=out)


def clock(ns: int):
    """rosgraph_msgs/Clock."""
    return _types()[CLOCK](clock=make_time(ns))


def pointcloud(stamp_ns: int, frame_id: str, points: np.ndarray, intensity: np.ndarray | None = None):
    """sensor_msgs/PointCloud2 (x, y, z[, intensity] float32, dense, height 1)."""
    t = _types()
    lay = pointcloud2.encode(np.asarray(points), intensity)
    fields = [t["sensor_msgs/msg/PointField"](name=f.name, offset=f.offset, datatype=f.datatype,
                                              count=f.count) for f in lay.fields]
    return t[CLOUD_TYPE](header=make_header(stamp_ns, frame_id), height=lay.height,
                         width=lay.width, fields=fields, is_bigendian=lay.is_bigendian,
                         point_step=lay.point_step, row_step=lay.row_step,
                         data=np.frombuffer(lay.data, dtype=np.uint8), is_dense=lay.is_dense)


def _pose_matrix(pose) -> np.ndarray:
    p, q = pose.position, pose.orientation
    qv = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not np.isfinite(qv).all() or np.linalg.norm(qv) < 1e-9:
        raise BagError(f"pose with an invalid quaternion {qv.tolist()}")
    T = np.eye(4)
    T[:3, :3] = quaternion_to_rotation(qv)
    T[:3, 3] = (p.x, p.y, p.z)
    return T


def pose_of(msg, msgtype: str) -> tuple[int, np.ndarray, str]:
    """(header stamp ns, 4x4 pose, frame_id) of a PoseStamped / PoseWithCovarianceStamped /
    Odometry / TransformStamped message."""
    if msgtype in (POSE_STAMPED,):
        T = _pose_matrix(msg.pose)
    elif msgtype in (POSE_COV_STAMPED, ODOMETRY):
        T = _pose_matrix(msg.pose.pose)
    elif msgtype == TRANSFORM_STAMPED:
        tr, q = msg.transform.translation, msg.transform.rotation
        T = np.eye(4)
        T[:3, :3] = quaternion_to_rotation([q.x, q.y, q.z, q.w])
        T[:3, 3] = (tr.x, tr.y, tr.z)
    else:
        raise BagError(f"{msgtype} carries no pose; expected one of {list(POSE_TYPES)}")
    return stamp_to_ns(msg.header.stamp), T, str(msg.header.frame_id)


# ---------------------------------------------------------------------------------------------
# simulated drives as bags

@dataclass
class DriveBag:
    """What write_drive_bag wrote."""
    path: Path
    stamps_ns: list
    poses: list  # world_T_sensor (4x4) per scan
    scans: list = field(default_factory=list)  # (N, 3) float32 per scan
    intensities: list = field(default_factory=list)


def write_drive_bag(path: str | Path, drive: dict, storage: str = "sqlite3",
                    cloud_topic: str = "/velodyne_points",
                    gt_topic: str | None = "/ground_truth/velodyne_pose",
                    frame_id: str = "velodyne", world_frame: str = "world",
                    start_ns: int = 1_700_000_000_000_000_000, gt_type: str = POSE_STAMPED,
                    version: int = 9) -> DriveBag:
    """Write a `dipr_ros.sim.lidar_drive` result as a bag: one PointCloud2 per scan and, with
    gt_topic, the ground-truth world_T_sensor as PoseStamped (or Odometry) at the same stamp."""
    stamps = [start_ns + int(round(s * 1e9)) for s in drive["stamps"]]
    with BagWriter(path, storage, version=version) as w:
        w.add_topic(cloud_topic, CLOUD_TYPE)
        if gt_topic:
            w.add_topic(gt_topic, gt_type)
        for k, ns in enumerate(stamps):
            w.write(cloud_topic, ns, pointcloud(ns, frame_id, drive["scans"][k],
                                                drive["intensities"][k]))
            if gt_topic:
                T = drive["poses"][k]
                msg = pose_stamped(ns, world_frame, T) if gt_type == POSE_STAMPED else \
                    odometry(ns, world_frame, frame_id, T)
                w.write(gt_topic, ns, msg)
    return DriveBag(Path(path), stamps, list(drive["poses"]), list(drive["scans"]),
                    list(drive["intensities"]))
