"""Reading rosbag2 bags: a folder with metadata.yaml of any ROS 2 distro's version, or a bare
.db3 / .mcap file, sqlite3 or mcap. A damaged bag (corrupt or truncated storage, unreadable
metadata) is scanned for what is still readable (`bag_salvage`); every problem is kept in
`problems` with a message that says what was wrong."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Sequence

from .bag_salvage import mcap_channels, salvage_mcap, salvage_sqlite, sqlite_topics
from .ros_types import BagError, register_bag_types, typestore

SUFFIX_STORAGE = {".db3": "sqlite3", ".mcap": "mcap"}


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
            if p.suffix not in SUFFIX_STORAGE:
                raise BagError(f"{p}: not a rosbag2 storage file ({expect})")
            self.files, self.storage = [p], SUFFIX_STORAGE[p.suffix]
            return
        files = sorted(f for f in p.iterdir() if f.suffix in SUFFIX_STORAGE and f.is_file())
        meta = p / "metadata.yaml"
        if meta.is_file():
            rel = self._metadata_files(meta)
            if rel:
                listed = [p / Path(r).name for r in rel]
                files = [f for f in listed if f.exists()] or files
        if not files and not meta.is_file():
            raise BagError(f"{p}: no metadata.yaml and no .db3 / .mcap file in it ({expect})")
        if not files:
            raise BagError(
                f"{p}: metadata.yaml lists no storage file that exists (the .db3 / .mcap files are missing)"
            )
        kinds = {SUFFIX_STORAGE[f.suffix] for f in files}
        self.files, self.storage = files, "+".join(sorted(kinds))

    def _metadata_files(self, meta: Path) -> list[str]:
        try:
            from ruamel.yaml import YAML

            info = YAML(typ="safe").load(meta.read_text())["rosbag2_bagfile_information"]
            self.metadata_version = int(info.get("version"))
            self._expected = int(info.get("message_count") or 0)
            return [str(x) for x in info.get("relative_file_paths") or []]
        except Exception:  # reported when the normal reader fails on it
            return []

    def open(self) -> "BagReader":
        from rosbags.rosbag2 import Reader

        try:
            reader = Reader(self.path)
            reader.open()
        except Exception as exc:  # ReaderError, apsw / OS / YAML errors
            hint = ""
            if "end magic" in str(exc) or "footer" in str(exc).lower():
                hint = " - the mcap file is truncated (or its writer never closed it)"
            elif "malformed" in str(exc):
                hint = " - the sqlite3 file is corrupt or truncated"
            self._mark(
                f"the bag cannot be opened normally ({type(exc).__name__}: {exc}{hint}); "
                f"scanning its storage file(s) for readable messages"
            )
            self._open_salvage()
            return self
        self._reader = reader
        try:
            self.ros_distro = getattr(reader, "ros_distro", None)
        except Exception:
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
        register_bag_types(reader.connections, self.problems)
        return self

    def _mark(self, problem: str) -> None:
        self.damaged = True
        self.problems.append(problem)

    def _open_salvage(self) -> None:
        for f in self.files:
            chans = sqlite_topics(f) if f.suffix == ".db3" else mcap_channels(f)
            self._salvage_topics[f] = chans
            for name, typ in chans.values():
                if name not in self.topics:
                    self.topics[name] = TopicInfo(name, typ, 0)
        if not self.topics:
            self.problems.append("no readable topic in the storage file(s)")

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:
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
        return (
            "; ".join(f"{t.name} ({t.msgtype}, {t.count} msgs)" for t in self.topics.values())
            or "(no topics)"
        )

    def require_topic(self, topic: str, types: Sequence[str], role: str) -> TopicInfo:
        """The TopicInfo of `topic`, or BagError saying it is missing / of the wrong type."""
        info = self.topics.get(topic)
        if info is None:
            matching = [t.name for t in self.topics.values() if t.msgtype in types]
            hint = f"; {' / '.join(types)} topics in this bag: {matching}" if matching else ""
            raise BagError(
                f"{role} topic {topic!r} is not in the bag {self.path}. Topics: {self.topic_table()}{hint}"
            )
        if info.msgtype not in types:
            matching = [t.name for t in self.topics.values() if t.msgtype in types]
            raise BagError(
                f"{role} topic {topic!r} is {info.msgtype}, expected "
                f"{' or '.join(types)}"
                + (
                    f"; topics of that type in this bag: {matching}"
                    if matching
                    else "; the bag has no topic of that type"
                )
            )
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
            except Exception as exc:  # apsw.CorruptError, ReaderError, struct...
                self._mark(
                    f"reading stopped after {count} message(s): {type(exc).__name__}: "
                    f"{exc}; scanning the storage file(s) for the rest"
                )
        yield from self._salvage_messages(wanted, seen)

    def _salvage_messages(self, wanted, seen) -> Iterator[BagMessage]:
        for f in self.files:
            before = len(self.problems)
            if f.suffix == ".db3":
                _, it = salvage_sqlite(f, self.problems, self._salvage_topics.get(f), self._expected)
            else:
                _, it = salvage_mcap(f, self.problems)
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
            raise BagError(
                f"topic {msg.topic}: unknown message type {msg.msgtype} (not in the "
                f"ROS 2 Jazzy typestore and no usable definition in the bag)"
            )
        try:
            return ts.deserialize_cdr(msg.data, msg.msgtype)
        except Exception as exc:  # SerdeError, struct.error, AssertionError...
            raise BagError(
                f"topic {msg.topic}: message at t={msg.timestamp} ns cannot be "
                f"deserialised as {msg.msgtype} ({type(exc).__name__}: {exc}); "
                f"the message is corrupt"
            ) from None
