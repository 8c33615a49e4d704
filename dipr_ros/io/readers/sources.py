"""The inputs dipr_replay reads besides a rosbag2, each presented as the message stream of a bag
(`topics`, `require_topic`, `messages`, `deserialize`, `problems`, `damaged`) so that the replay
engine consumes them exactly as it consumes a BagReader: a folder of scan files (`ScanFolder`), a
ROS 1 .bag (`Ros1Bag`), and ground truth from a KITTI / TUM file merged into any of them
(`WithGroundTruth`)."""

from __future__ import annotations

import heapq
import re
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from ..bag_messages import pointcloud, pose_stamped
from ..bag_reader import BagMessage, BagReader, TopicInfo
from ..ros_types import CLOUD_TYPE, POSE_STAMPED, BagError
from .base import DEFAULT_FRAME, GT_TOPIC, SCAN_TOPIC, ReaderError, Scan
from .clouds import CLOUD_SUFFIXES, load_cloud
from .poses import read_times


class _StreamMixin:
    """What a BagReader offers the engine, for the readers below."""

    require_topic = BagReader.require_topic
    topic_table = BagReader.topic_table

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self):
        return self

    def close(self) -> None:
        pass


def cloud_message(scan: Scan):
    """A (rosbags) PointCloud2 of a scan: x, y, z[, intensity] float32, as a driver writes it."""
    return pointcloud(scan.stamp_ns, scan.frame_id, scan.points, scan.intensity)


def pose_message(stamp_ns: int, T: np.ndarray, frame: str = "world"):
    """A (rosbags) PoseStamped of a 4x4 pose."""
    return pose_stamped(stamp_ns, frame, T)


def _natural(path: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def scan_files(folder: Path) -> list[Path]:
    """The scan files of a folder, naturally sorted (scan_2 before scan_10); ReaderError when it
    holds none or several kinds."""
    files = [
        f
        for f in folder.iterdir()
        if f.is_file() and f.suffix.lower() in CLOUD_SUFFIXES and not f.name.endswith("_intensity.npy")
    ]
    kinds = sorted({f.suffix.lower() for f in files})
    if not files:
        raise ReaderError(
            f"{folder}: no scan files in it (nor metadata.yaml / .db3 / .mcap); expected a folder of "
            f"{' / '.join(CLOUD_SUFFIXES)} scans or a bag"
        )
    if len(kinds) > 1:
        raise ReaderError(f"{folder}: holds {', '.join(kinds)} files; expected scans of one kind")
    return sorted(files, key=_natural)


def default_times(folder: Path) -> Path | None:
    """A times.txt in the folder, or beside it (KITTI: sequences/NN/times.txt, NN/velodyne/)."""
    for cand in (folder / "times.txt", folder.parent / "times.txt"):
        if cand.is_file():
            return cand
    return None


ZERO_STAMP_NS = 1  # what a stamp of 0 becomes (see ScanFolder._stamps)


class ScanFolder(_StreamMixin):
    """A folder of .bin / .pcd / .ply / .npy scans as one cloud topic (SCAN_TOPIC unless named):
    stamps from a times.txt (given, or found in / beside the folder) or from `rate` (Hz, the first
    scan at 0, i.e. 1 ns). A file is read when its message is deserialised: a bad one is a ReaderError for
    that cloud only."""

    def __init__(
        self, folder, rate: float | None = None, times=None, topic: str | None = None, frame=DEFAULT_FRAME
    ):
        self.path = Path(folder)
        self.problems: list[str] = []
        self.damaged = False
        self.frame = frame
        self.topic = topic or SCAN_TOPIC
        self.files = scan_files(self.path)
        self.stamps = self._stamps(rate, times)
        self.topics = {self.topic: TopicInfo(self.topic, CLOUD_TYPE, len(self.files))}
        self.storage = f"folder of {self.files[0].suffix.lower()} scans"

    def _stamps(self, rate, times) -> list[int]:
        """The scans' stamps; one at exactly 0 (the first of --rate, of a KITTI times.txt) is
        moved to 1 ns: a zero stamp is an unset header to the node, which skips that scan."""
        return [s or ZERO_STAMP_NS for s in self._given_stamps(rate, times)]

    def _given_stamps(self, rate, times) -> list[int]:
        n = len(self.files)
        if rate is not None:
            if times is not None:
                raise ReaderError("--rate and --times both give the stamps: use one")
            if not rate > 0:
                raise ReaderError(f"--rate {rate}: expected a positive rate in Hz")
            return [int(round(i * 1e9 / rate)) for i in range(n)]
        times = times or default_times(self.path)
        if times is None:
            raise ReaderError(
                f"{self.path}: no times.txt in or beside it; give the scans' stamps with --rate HZ "
                f"or --times FILE"
            )
        stamps = read_times(times)
        if len(stamps) < n:
            raise ReaderError(f"{Path(times).name}: {len(stamps)} stamps for {n} scans in {self.path}")
        return stamps[:n]

    def scans(self) -> Iterator[Scan]:
        """Every scan, read (ReaderError at the first bad file)."""
        for f, ns in zip(self.files, self.stamps):
            pts, inten = load_cloud(f)
            yield Scan(ns, pts, inten, self.frame, f)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        if topics is not None and self.topic not in set(topics):
            return
        for f, ns in zip(self.files, self.stamps):
            yield BagMessage(self.topic, CLOUD_TYPE, ns, b"", f)

    def deserialize(self, msg: BagMessage):
        pts, inten = load_cloud(msg.connection)
        return cloud_message(Scan(msg.timestamp, pts, inten, self.frame, msg.connection))


class FolderPair(_StreamMixin):
    """Pair mode on folders: a source ScanFolder and a target ScanFolder (topic TARGET_TOPIC) as
    one stream, merged by stamp."""

    def __init__(self, source: ScanFolder, target: ScanFolder):
        self.path, self.storage, self.stamps = source.path, source.storage, source.stamps
        self.problems: list[str] = []
        self.damaged = False
        self.parts = {source.topic: source, target.topic: target}
        self.topics = {**source.topics, **target.topics}
        self.topic = source.topic

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        yield from heapq.merge(*(f.messages(topics) for f in self.parts.values()), key=lambda m: m.timestamp)

    def deserialize(self, msg: BagMessage):
        return self.parts[msg.topic].deserialize(msg)


@lru_cache(maxsize=1)
def ros1_typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC)


class Ros1Bag(_StreamMixin):
    """A ROS 1 .bag (rosbags' rosbag1 reader), its messages deserialised with the Noetic types."""

    def __init__(self, path):
        self.path = Path(path)
        self.problems: list[str] = []
        self.damaged = False
        self.topics: dict[str, TopicInfo] = {}
        self.storage = "rosbag1"
        self._reader = None
        if not self.path.is_file():
            raise BagError(f"bag not found: {self.path} (expected a ROS 1 .bag file)")

    def open(self):
        from rosbags.rosbag1 import Reader

        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:  # ReaderError, struct, OS errors
            raise BagError(
                f"{self.path.name}: cannot be opened as a ROS 1 bag ({type(exc).__name__}: {exc})"
            ) from None
        for c in self._reader.connections:
            info = self.topics.setdefault(c.topic, TopicInfo(c.topic, c.msgtype, 0))
            info.count += int(c.msgcount)
        return self

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        wanted = None if topics is None else set(topics)
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        count = 0
        try:
            for conn, ts, data in self._reader.messages(connections=conns):
                count += 1
                yield BagMessage(conn.topic, conn.msgtype, int(ts), data, conn)
        except (KeyboardInterrupt, GeneratorExit):
            raise
        except Exception as exc:
            self.damaged = True
            self.problems.append(f"reading stopped after {count} message(s): {type(exc).__name__}: {exc}")

    def deserialize(self, msg: BagMessage):
        ts = ros1_typestore()
        if msg.msgtype not in ts.fielddefs:
            raise BagError(
                f"topic {msg.topic}: unknown message type {msg.msgtype} (not in the ROS 1 Noetic types)"
            )
        try:
            return ts.deserialize_ros1(msg.data, msg.msgtype)
        except Exception as exc:
            raise BagError(
                f"topic {msg.topic}: message at t={msg.timestamp} ns cannot be deserialised as "
                f"{msg.msgtype} ({type(exc).__name__}: {exc}); the message is corrupt"
            ) from None


class WithGroundTruth:
    """A reader with ground-truth poses [(stamp ns, 4x4)] from a file added as GT_TOPIC
    (PoseStamped), merged into its messages by time."""

    def __init__(self, reader, gt: list[tuple[int, np.ndarray]]):
        self.inner = reader
        self.gt = sorted(gt, key=lambda p: p[0])

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __enter__(self):
        self.inner.__enter__()
        self.inner.topics[GT_TOPIC] = TopicInfo(GT_TOPIC, POSE_STAMPED, len(self.gt))
        return self

    def __exit__(self, *exc) -> None:
        self.inner.__exit__(*exc)

    def require_topic(self, *args, **kw):
        return self.inner.require_topic(*args, **kw)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        wanted = None if topics is None else set(topics)
        rest = None if wanted is None else wanted - {GT_TOPIC}
        inner = self.inner.messages(rest) if rest is None or rest else iter(())
        if wanted is not None and GT_TOPIC not in wanted:
            yield from inner
            return
        gt = (BagMessage(GT_TOPIC, POSE_STAMPED, ns, b"", i) for i, (ns, _) in enumerate(self.gt))
        yield from heapq.merge(gt, inner, key=lambda m: m.timestamp)

    def deserialize(self, msg: BagMessage):
        if msg.topic == GT_TOPIC:
            ns, T = self.gt[msg.connection]
            return pose_message(ns, T)
        return self.inner.deserialize(msg)
