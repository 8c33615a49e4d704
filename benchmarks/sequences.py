"""The scan sequences of bench_realtime, as the serialised PointCloud2 messages every method gets:
the real bag (raw22), the simulated drive (sim) and the same drive with dropped runs and jumps
(sim_gaps); their descriptors, and the .npz files the worker processes read them from."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dipr_ros.io import bag as bagio
from dipr_ros.io.pointcloud2 import decode
from dipr_ros.io.trajectory import relative_to_first

from odometry import gap_plan
from realtime_variants import CLOUD_TOPIC, REAL_BAG, REFERENCE_TOPIC, SIM
from scoring import percentile

# =============================================================================================
# the sequences


def real_sequence(data: Path, max_scans: int | None, cache: Path, notes: list[str]) -> dict | None:
    """raw22: the bag's clouds as recorded, their reference poses by header stamp."""
    path = data / REAL_BAG
    if not (path / "metadata.yaml").is_file():
        notes.append(f"real sequence skipped: {path} not found")
        return None
    with bagio.BagReader(path) as r:
        refs = {}
        for m in r.messages([REFERENCE_TOPIC]):
            stamp, T, _ = bagio.pose_of(r.deserialize(m), r.topics[REFERENCE_TOPIC].msgtype)
            refs[stamp] = T
        clouds = [
            (bagio.stamp_to_ns(r.deserialize(m).header.stamp), np.frombuffer(m.data, np.uint8))
            for m in r.messages([CLOUD_TOPIC])
        ][:max_scans]
    poses = np.array([refs[s] for s, _ in clouds])
    points = [len(decode_message(c)) for _, c in clouds]
    npz = write_sequence(cache, "raw22", [c for _, c in clouds])
    return sequence(
        "raw22",
        f"KITTI-raw, {len(clouds)} real HDL-64 scans at 10 Hz (reference: ICP chain)",
        npz,
        poses,
        range(len(clouds)),
        poses,
        points=points,
    )


def sim_sequences(
    num_scans: int, seed: int, azimuth_steps, gap_lengths, jump_fractions, cache: Path
) -> list[dict]:
    """sim (the drive as simulated) and sim_gaps (dropped runs and jumps) over the same scans."""
    from dipr_ros.sim import lidar_drive

    drive = lidar_drive(seed, num_scans, azimuth_steps=azimuth_steps, **SIM)
    stamps = [int(round(s * 1e9)) for s in drive["stamps"]]
    messages = [encode_cdr(stamps[k], drive["scans"][k], drive["intensities"][k]) for k in range(num_scans)]
    poses, points = np.asarray(drive["poses"]), [len(s) for s in drive["scans"]]
    sim = sequence(
        "sim",
        f"simulated HDL-64 drive, {num_scans} scans at 10 Hz, 10 m/s (seed {seed})",
        write_sequence(cache, "sim", messages),
        poses,
        range(num_scans),
        poses,
        points=points,
    )
    gaps = gap_plan(num_scans, list(gap_lengths))
    dropped = {i for g in gaps for i in g}
    jumps = jump_plan(num_scans, jump_fractions, dropped | {0} | {g[-1] + 1 for g in gaps})
    frame_poses = poses.copy()
    for j in jumps:
        s = j["source"]
        messages[j["slot"]] = encode_cdr(stamps[j["slot"]], drive["scans"][s], drive["intensities"][s])
        frame_poses[j["slot"]] = poses[s]
    slots = [i for i in range(num_scans) if i not in dropped]
    gapped = sequence(
        "sim_gaps",
        f"the simulated drive with {len(gaps)} dropped runs ("
        + "/".join(str(len(g)) for g in gaps)
        + f" scans) and {len(jumps)} jumps (a scan from "
        f"{num_scans // 2 * SIM['speed_mps'] / SIM['rate_hz']:.0f} m away)",
        write_sequence(cache, "sim_gaps", [messages[i] for i in slots]),
        poses,
        slots,
        frame_poses[slots],
        gaps,
        jumps,
        hog=False,
        gate=True,
        points=[points[i] for i in slots],
    )
    return [sim, gapped]


def jump_plan(num_scans: int, fractions, taken: set) -> list[dict]:
    """Frames replaced by the scan from half the drive away: {'slot', 'source'} per jump."""
    out = []
    for f in fractions:
        slot = int(round(f * num_scans))
        while slot in taken and slot < num_scans - 1:
            slot += 1
        if 0 < slot < num_scans and slot not in taken:
            out.append({"slot": slot, "source": (slot + num_scans // 2) % num_scans})
            taken.add(slot)
    return out


def sequence(
    name: str,
    label: str,
    npz: str,
    slot_poses,
    slots,
    frame_poses,
    gaps=(),
    jumps=(),
    hog=True,
    gate=False,
    points=None,
) -> dict:
    """A sequence descriptor: slots = the original scan index of every frame, slot_poses the
    reference pose of every original index, frame_poses the reference of what each frame shows
    (a jump frame shows another place), gaps the dropped index runs, jumps the replaced frames."""
    gt = relative_to_first(np.asarray(slot_poses)[list(slots)])
    return {
        "name": name,
        "label": label,
        "npz": npz,
        "frames": len(slots),
        "slots": list(slots),
        "slot_poses": np.asarray(slot_poses),
        "frame_poses": np.asarray(frame_poses),
        "gaps": [list(g) for g in gaps],
        "jumps": list(jumps),
        "hog": hog,
        "gate": gate,
        "path_m": float(np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1))),
        "points_median": percentile(points or [], 50),
    }


def describe(seq: dict) -> dict:
    """The JSON part of a sequence descriptor."""
    keep = ("name", "label", "frames", "slots", "gaps", "jumps", "hog", "gate", "path_m", "points_median")
    return {k: seq[k] for k in keep}


# =============================================================================================
# messages


def encode_cdr(stamp_ns: int, points: np.ndarray, intensity: np.ndarray | None) -> np.ndarray:
    """A cloud as the CDR bytes of a sensor_msgs/PointCloud2 (frame velodyne)."""
    msg = bagio.pointcloud(stamp_ns, "velodyne", points, intensity)
    return np.frombuffer(bagio.typestore().serialize_cdr(msg, bagio.CLOUD_TYPE), np.uint8)


def write_sequence(cache: Path, name: str, messages: list[np.ndarray]) -> str:
    """The messages of a sequence as one .npz for the workers."""
    path = cache / f"{name}.npz"
    np.savez(path, count=len(messages), **{f"cdr_{i}": m for i, m in enumerate(messages)})
    return str(path)


def load_messages(npz: str) -> list[np.ndarray]:
    """The serialised clouds of a sequence, in order."""
    with np.load(npz) as z:
        return [z[f"cdr_{i}"] for i in range(int(z["count"]))]


def decode_stamped(cdr: np.ndarray) -> tuple[np.ndarray, float]:
    """The points and the header stamp (s) of one serialised sensor_msgs/PointCloud2."""
    msg = bagio.typestore().deserialize_cdr(cdr.tobytes(), bagio.CLOUD_TYPE)
    return decode(msg).points, bagio.stamp_to_ns(msg.header.stamp) * 1e-9


def decode_message(cdr: np.ndarray) -> np.ndarray:
    """(N, 3) float32 finite points of one serialised (CDR) sensor_msgs/PointCloud2."""
    return decode_stamped(cdr)[0]
