"""The inputs of dipr_replay and dipr_eval behind one interface, chosen from the path:

  rosbag2 folder (metadata.yaml) or a .db3 / .mcap file   dipr_ros.io.bag_reader.BagReader
  ROS 1 .bag                                              Ros1Bag (rosbags' rosbag1 reader)
  folder of KITTI .bin / .pcd / .ply / .npy scans         ScanFolder (sorted; stamps from a
                                                          times.txt or a rate)
  ground truth: KITTI pose file (+ calib.txt Tr), TUM     WithGroundTruth (as topic GT_TOPIC)

Every reader is a message stream the replay engine consumes as it does a rosbag2's (`topics`,
`require_topic`, `messages`, `deserialize`, `problems`, `damaged`); `ScanFolder.scans()` and
`load_cloud` give the plain arrays. A file that cannot be used is a `ReaderError` (a DiprError):
one line naming the file and the field.
"""

from __future__ import annotations

from pathlib import Path

from ..bag_reader import SUFFIX_STORAGE, BagReader
from ..ros_types import CLOUD_TYPE, BagError
from .base import DEFAULT_FRAME, GT_TOPIC, SCAN_TOPIC, TARGET_TOPIC, ReaderError, Scan
from .clouds import CLOUD_SUFFIXES, load_cloud
from .poses import GT_FORMATS, read_calib, read_ground_truth, read_kitti_poses, read_times, read_tum
from .sources import FolderPair, Ros1Bag, ScanFolder, WithGroundTruth, cloud_message, scan_files

__all__ = [
    "CLOUD_SUFFIXES",
    "DEFAULT_FRAME",
    "FolderPair",
    "GT_FORMATS",
    "GT_TOPIC",
    "SCAN_TOPIC",
    "TARGET_TOPIC",
    "ReaderError",
    "Ros1Bag",
    "Scan",
    "ScanFolder",
    "WithGroundTruth",
    "cloud_message",
    "default_topic",
    "is_bag",
    "load_cloud",
    "open_source",
    "read_calib",
    "read_ground_truth",
    "read_kitti_poses",
    "read_times",
    "read_tum",
    "scan_files",
]

EXPECTED = (
    "expected a rosbag2 folder (metadata.yaml) or .db3 / .mcap file, a ROS 1 .bag, or a folder of "
    f"{' / '.join(CLOUD_SUFFIXES)} scans"
)


def is_bag(path: str | Path) -> bool:
    """Whether `path` is a bag (rosbag2 or ROS 1) rather than a folder of scans."""
    p = Path(path)
    if p.is_file():
        return True
    if not p.is_dir():
        return p.suffix in SUFFIX_STORAGE or p.suffix == ".bag"
    return (p / "metadata.yaml").is_file() or any(
        f.suffix in SUFFIX_STORAGE for f in p.iterdir() if f.is_file()
    )


def open_source(
    path,
    rate: float | None = None,
    times=None,
    gt=None,
    gt_format: str = "auto",
    calib=None,
    topic: str | None = None,
    frame: str = DEFAULT_FRAME,
    target=None,
):
    """The reader of `path` (use it as a context manager): a BagReader for a rosbag2 (as
    dipr_replay has always read them), Ros1Bag for a .bag, ScanFolder for a folder of scans;
    with `target` (pair mode: a second folder of scans, topic TARGET_TOPIC, stamped like the
    first: `rate` or its own times.txt) a FolderPair; with `gt` (a KITTI or TUM file) wrapped so
    that the poses are topic GT_TOPIC."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"bag not found: {p} ({EXPECTED})")
    if p.is_file() and p.suffix == ".bag":
        reader = Ros1Bag(p)
    elif is_bag(p):
        reader = BagReader(p)
    elif p.is_dir():
        reader = ScanFolder(p, rate, times, topic, frame)
    else:
        raise BagError(f"{p}: unknown input ({EXPECTED})")
    if target is not None:
        if not isinstance(reader, ScanFolder):
            raise ReaderError(
                "--target FOLDER pairs two folders of scans; pair a bag's topics with --target-topic"
            )
        reader = FolderPair(reader, ScanFolder(target, rate, None, TARGET_TOPIC, frame))
    if not isinstance(reader, (ScanFolder, FolderPair)) and (rate is not None or times is not None):
        raise ReaderError("--rate / --times give the stamps of a folder of scans; a bag has its own")
    if gt is None:
        if calib is not None:
            raise ReaderError("--calib applies to the KITTI poses of --gt")
        return reader
    stamps = reader.stamps if isinstance(reader, (ScanFolder, FolderPair)) else None
    return WithGroundTruth(reader, read_ground_truth(gt, gt_format, calib, stamps))


def default_topic(reader) -> str:
    """The cloud topic when --topic is not given: the folder's; a bag needs --topic."""
    if isinstance(reader, WithGroundTruth):
        reader = reader.inner
    if isinstance(reader, (ScanFolder, FolderPair)):
        return reader.topic
    clouds = [t.name for t in reader.topics.values() if t.msgtype == CLOUD_TYPE]
    raise BagError(f"a bag needs --topic: its {CLOUD_TYPE} topics are {clouds} ({reader.path})")
