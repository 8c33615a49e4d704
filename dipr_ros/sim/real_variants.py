"""Variants of a real recorded sequence that stand for other sensors: fewer rings (every k-th,
or a VLP-16-like 2 deg subset of an HDL-64), a lower frame rate (every k-th scan), a 70 deg front
wedge (a solid-state sensor's field), voxel-downsampled clouds (fixed voxel, or 3-5k points as a
SLAM system's keyframes).

The operations work on plain arrays (``points (N, 3)``, ``ring (N,)``, ``time (N,)``, any other
per-point field): masks, then :func:`select`. :func:`real_sequence` reads a bag through the
project's readers (:func:`dipr_ros.io.readers.open_source`), gives each scan its rings and
applies a :class:`Variant`, returning a :class:`.sequences.SensorSequence` (no scene, no
simulated sensor) with the bag's reference poses.

A cloud without a ring field gets one from its scan order when it is a Velodyne-ordered sweep
(:func:`rings_from_scan_order`: KITTI's HDL-64 clouds are laser by laser, each by azimuth; an
HDL-64's upper beams are 0.35 deg apart while a beam's points spread over ~1.3 deg of elevation
with range, from the lasers' vertical offsets, so the elevation alone cannot tell them apart),
else from the elevation angle by nearest beam (:func:`rings_from_elevation`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from ..core.ops import voxel_grid
from ..io.bag import pose_of, stamp_to_ns
from ..io.pointcloud2 import decode
from ..io.readers import open_source
from .keyframes import TARGET_POINTS, voxel_to_count
from .sequences import SensorSequence

CLOUD_TOPIC, POSE_TOPIC = "/velodyne_points", "/ground_truth/velodyne_pose"
WEDGE_HALF_DEG = 35.0  # a 70 deg front wedge
VLP16_SPACING_DEG = 2.0


# -- per-point operations --------------------------------------------------------------------


def azimuth_deg(points) -> np.ndarray:
    """Azimuth (N,) in degrees, 0 ahead (+x), positive to the left (+y)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return np.degrees(np.arctan2(p[:, 1], p[:, 0]))


def elevation_deg(points) -> np.ndarray:
    """Elevation (N,) in degrees above the sensor's xy plane."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))


def wedge_mask(points, half_angle_deg: float = WEDGE_HALF_DEG) -> np.ndarray:
    """(N,) bool: the points with ``|azimuth| <= half_angle_deg`` (a front wedge)."""
    if not 0 < half_angle_deg <= 180:
        raise ValueError(f"half_angle_deg: expected in (0, 180], got {half_angle_deg}")
    return np.abs(azimuth_deg(points)) <= half_angle_deg


def ring_mask(ring, keep: Union[int, Sequence[int]]) -> np.ndarray:
    """(N,) bool: the points on the kept rings: every ``keep``-th ring from ring 0 (an int) or
    the rings listed in ``keep``."""
    ring = np.asarray(ring)
    if np.ndim(keep) == 0:
        step = int(keep)
        if step < 1:
            raise ValueError(f"ring step: expected >= 1, got {keep}")
        return ring % step == 0
    kept = np.asarray(list(keep), dtype=np.int64)
    if len(kept) == 0:
        raise ValueError("ring list: expected at least one ring")
    return np.isin(ring, kept)


def frame_indices(num_frames: int, step: int, offset: int = 0) -> list[int]:
    """Every ``step``-th frame from ``offset``: a recording at 1 / step of its rate."""
    if step < 1 or not 0 <= offset < max(step, 1):
        raise ValueError(f"frame step {step} must be >= 1 and offset {offset} in [0, step)")
    return list(range(offset, num_frames, step))


def select(fields: dict, mask) -> dict:
    """The per-point arrays of ``fields`` (those with N rows, N = len(points)) at ``mask``
    (bool (N,) or indices); other entries are kept as they are."""
    n = len(fields["points"])
    return {
        k: (v[mask] if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == n else v)
        for k, v in fields.items()
    }


# -- rings -----------------------------------------------------------------------------------


def rings_from_scan_order(points, num_rings: Optional[int] = None, slack_deg: float = 0.5) -> np.ndarray:
    """Rings (N,) uint16 (0 = lowest beam) of a sweep stored laser by laser, each laser's points
    by increasing azimuth (KITTI's Velodyne clouds): the unwrapped azimuth climbs 360 deg per
    laser, so the laser of a point is ``floor((unwrapped - first + slack) / 360)``; lasers are
    then numbered by their median elevation. Raises ValueError when ``num_rings`` is given and
    the cloud holds another number (not such a sweep)."""
    az = azimuth_deg(points)
    if len(az) == 0:
        return np.zeros(0, dtype=np.uint16)
    wraps = np.concatenate([[0.0], np.cumsum(np.where(np.diff(az) < -180.0, 360.0, 0.0))])  # (N,)
    laser = np.floor((az + wraps - az[0] + slack_deg) / 360.0).astype(np.int64)
    count = int(laser.max()) + 1
    if num_rings is not None and count != num_rings:
        raise ValueError(
            f"the cloud's scan order gives {count} lasers, expected {num_rings}: not a laser-by-laser sweep "
            "(use rings_from_elevation)"
        )
    el = elevation_deg(points)
    med = np.array([np.median(el[laser == k]) if np.any(laser == k) else np.inf for k in range(count)])
    rank = np.argsort(np.argsort(med, kind="stable"), kind="stable")  # lowest elevation -> ring 0
    return rank[laser].astype(np.uint16)


def rings_from_elevation(points, beam_elevation_deg) -> np.ndarray:
    """Rings (N,) uint16 (0 = lowest beam) by the nearest of the beams' elevations."""
    beams = np.sort(np.asarray(beam_elevation_deg, dtype=np.float64))  # (B,) ascending
    if len(beams) == 0:
        raise ValueError("beam_elevation_deg: expected at least one beam")
    el = elevation_deg(points)
    i = np.searchsorted(beams, el)  # (N,) in [0, B]
    lo, hi = np.clip(i - 1, 0, len(beams) - 1), np.clip(i, 0, len(beams) - 1)
    return np.where(np.abs(el - beams[lo]) <= np.abs(beams[hi] - el), lo, hi).astype(np.uint16)


def ring_elevations(points, ring) -> np.ndarray:
    """Median elevation (deg) of each ring ``0 .. ring.max()`` (nan for an empty one)."""
    ring = np.asarray(ring, dtype=np.int64)
    el = elevation_deg(points)
    return np.array(
        [np.median(el[ring == k]) if np.any(ring == k) else np.nan for k in range(int(ring.max()) + 1)]
    )


def rings_at_spacing(
    ring_elevation_deg, spacing_deg: float = VLP16_SPACING_DEG, count: Optional[int] = None
) -> list[int]:
    """Rings whose elevations step down by ``spacing_deg`` from the top ring (each the nearest
    to ``top - k spacing``), ``count`` of them or as many as the span holds: of an HDL-64
    (+2.9 to -23.6 deg in KITTI) the 14-ring 2 deg VLP-16-like subset."""
    el = np.asarray(ring_elevation_deg, dtype=np.float64)
    ok = np.flatnonzero(np.isfinite(el))
    top, bottom = el[ok].max(), el[ok].min()
    n = int(np.floor((top - bottom) / spacing_deg + 1e-9)) + 1 if count is None else int(count)
    picked = []
    for k in range(n):
        near = ok[np.argmin(np.abs(el[ok] - (top - k * spacing_deg)))]
        if int(near) not in picked:
            picked.append(int(near))
    return sorted(picked)


# -- variants of a sequence ------------------------------------------------------------------


@dataclass(frozen=True)
class Variant:
    """What to do to each scan of a recording (in this order): keep the rings ``rings`` (an int
    step, a tuple of ring ids, or ``'vlp16'``: the 2 deg subset), the front wedge of half-angle
    ``wedge_deg``, downsample with ``voxel`` m or to ``target_points = (lo, hi)``; and keep every
    ``frame_step``-th scan."""

    name: str
    rings: Union[None, int, tuple, str] = None
    frame_step: int = 1
    wedge_deg: Optional[float] = None
    voxel: Optional[float] = None
    target_points: Optional[tuple] = None

    def __post_init__(self):
        if isinstance(self.rings, str) and self.rings != "vlp16":
            raise ValueError(
                f"variant {self.name}: rings {self.rings!r}: expected an int step, a tuple or 'vlp16'"
            )
        if self.voxel is not None and self.target_points is not None:
            raise ValueError(f"variant {self.name}: give voxel or target_points, not both")
        if self.voxel is not None and self.voxel <= 0:
            raise ValueError(f"variant {self.name}: voxel must be > 0 m, got {self.voxel}")


VARIANTS = {
    v.name: v
    for v in (
        Variant("full"),
        Variant("rings_32", rings=2),
        Variant("rings_16", rings=4),
        Variant("vlp16_like", rings="vlp16"),
        Variant("rate_half", frame_step=2),
        Variant("front_wedge_70", wedge_deg=WEDGE_HALF_DEG),
        Variant("voxel_0.5", voxel=0.5),
        Variant("keyframe", target_points=TARGET_POINTS),
    )
}


def get_variant(variant: Union[str, Variant]) -> Variant:
    if isinstance(variant, Variant):
        return variant
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose from {list(VARIANTS)}")
    return VARIANTS[variant]


def apply_variant(fields: dict, variant: Union[str, Variant]) -> dict:
    """One scan's fields (``points`` and ``ring`` at least, when the variant keeps rings) as the
    variant makes them; downsampled clouds keep only ``points`` (voxel centroids)."""
    v = get_variant(variant)
    out = dict(fields)
    if v.rings is not None:
        if out.get("ring") is None:
            raise ValueError(f"variant {v.name} keeps rings, but the scan has no ring field")
        keep = (
            rings_at_spacing(ring_elevations(out["points"], out["ring"])) if v.rings == "vlp16" else v.rings
        )
        out = select(out, ring_mask(out["ring"], keep))
    if v.wedge_deg is not None:
        out = select(out, wedge_mask(out["points"], v.wedge_deg))
    if v.voxel is not None or v.target_points is not None:
        if v.voxel is not None:
            pts, voxel = (
                voxel_grid(np.asarray(out["points"], dtype=np.float64), v.voxel).astype(np.float32),
                v.voxel,
            )
        else:
            pts, voxel = voxel_to_count(out["points"], v.target_points)
        out = dict(points=pts, intensity=None, ring=None, time=None, voxel=voxel)
    return out


# -- a recorded sequence ---------------------------------------------------------------------


def read_bag_scans(
    path, cloud_topic: str = CLOUD_TOPIC, pose_topic: str = POSE_TOPIC, num_rings: Optional[int] = 64
) -> tuple[list, np.ndarray, np.ndarray]:
    """The clouds of ``cloud_topic`` with the reference pose of the same header stamp from
    ``pose_topic``: ``(scans, poses (K, 4, 4), stamps (K,) s)``; each scan a dict ``points``,
    ``intensity``, ``ring`` (from scan order, ``num_rings`` lasers; None: no rings), ``time``
    (the cloud's own, or None). Raises ValueError for a cloud without a pose."""
    scans, cloud_stamps, refs = [], [], {}
    with open_source(Path(path)) as reader:
        for m in reader.messages([cloud_topic, pose_topic]):
            msg = reader.deserialize(m)
            if m.topic == pose_topic:
                stamp, T, _ = pose_of(msg, reader.topics[pose_topic].msgtype)
                refs[stamp] = T
                continue
            cloud = decode(msg)
            try:
                ring = None if num_rings is None else rings_from_scan_order(cloud.points, num_rings)
            except ValueError as exc:
                raise ValueError(
                    f"{path}: cloud {len(scans)} on {cloud_topic}: {exc}; "
                    "num_rings=None reads it without rings"
                ) from None
            scans.append(dict(points=cloud.points, intensity=cloud.intensity, ring=ring, time=cloud.time))
            cloud_stamps.append(stamp_to_ns(msg.header.stamp))
    missing = [s for s in cloud_stamps if s not in refs]
    if missing:
        raise ValueError(
            f"{path}: {len(missing)} clouds on {cloud_topic} have no pose on {pose_topic} "
            f"(first stamp {missing[0]} ns)"
        )
    poses = np.stack([refs[s] for s in cloud_stamps]) if scans else np.zeros((0, 4, 4))
    return scans, poses, np.asarray(cloud_stamps, dtype=np.int64) * 1e-9


def real_sequence(
    path,
    variant: Union[str, Variant] = "full",
    cloud_topic: str = CLOUD_TOPIC,
    pose_topic: str = POSE_TOPIC,
    num_rings: Optional[int] = 64,
    max_scans: Optional[int] = None,
) -> SensorSequence:
    """A recorded bag (default topics: the dev bags') as ``variant`` makes it (see VARIANTS).
    ``rate_hz`` is the recording's median rate divided by the frame step."""
    v = get_variant(variant)
    scans, poses, stamps = read_bag_scans(path, cloud_topic, pose_topic, num_rings)
    keep = frame_indices(len(scans), v.frame_step)[:max_scans]
    if not keep:
        raise ValueError(f"{path}: no clouds on {cloud_topic}")
    rate = 1.0 / float(np.median(np.diff(stamps))) if len(stamps) > 1 else float("nan")
    out = [apply_variant(scans[i], v) for i in keep]
    meta = dict(path=str(path), variant=v, source_indices=keep)
    name = f"{Path(path).name}/{v.name}"
    return SensorSequence(
        name, None, None, rate / v.frame_step, float("nan"), out, poses[keep], stamps[keep], meta
    )
