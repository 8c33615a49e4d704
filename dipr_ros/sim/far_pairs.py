"""Far pairs for pair mode (relocalisation, loop closure): frames of one sequence whose sensors
stand a given distance apart (:func:`separation_pairs`), the same places seen travelling the
other way (:func:`opposite_pairs`, simulated), and pairs of places that share nothing
(:func:`negative_pairs`: their result must be refused).

Works on any :class:`~dipr_ros.sim.sequences.SensorSequence`: a simulated one or a recording read
by :func:`~dipr_ros.sim.real_variants.real_sequence`. Deterministic: the pairs of a sequence and
the seed are always the same.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from ..io.pairs import PairSample
from .pairs import derive_seed
from .scanner import scan
from .sequences import SensorSequence

SEPARATIONS_M = (5.0, 10.0, 15.0, 20.0, 30.0)  # the buckets of benchmarks/bench_far_pairs.py
TOLERANCE_M = 1.0  # a pair belongs to a bucket when its separation is this close to it
_TAG_REVERSED = 9  # noise of a reversed scan: derive_seed(seed, _TAG_REVERSED, frame)
_FLIP = np.diag([-1.0, -1.0, 1.0])  # a half turn about the sensor's z axis


def separation(seq: SensorSequence, i: int, j: int) -> float:
    """Distance (m) between the sensors of frames i and j."""
    return float(np.linalg.norm(seq.poses[j][:3, 3] - seq.poses[i][:3, 3]))


def bucket_of(distance: float, separations: Sequence[float], tolerance: float) -> Optional[float]:
    """The separation within `tolerance` of `distance`, or None."""
    for s in separations:
        if abs(distance - s) <= tolerance:
            return float(s)
    return None


def _frame_pairs(
    seq: SensorSequence, separations: Sequence[float], tolerance: float, per_bucket: Optional[int]
) -> dict:
    """{separation: [(i, j)]}: frames i < j that far apart, at most `per_bucket` of them, spread
    evenly over the candidates (in frame order)."""
    if tolerance < 0 or not np.isfinite(tolerance):
        raise ValueError(f"tolerance: expected a finite distance >= 0 m, got {tolerance}")
    found: dict = {float(s): [] for s in separations}
    for i in range(len(seq)):
        for j in range(i + 1, len(seq)):
            b = bucket_of(separation(seq, i, j), separations, tolerance)
            if b is not None:
                found[b].append((i, j))
    if per_bucket is not None:
        if per_bucket < 1:
            raise ValueError(f"per_bucket: expected >= 1 pairs or None (all), got {per_bucket}")
        for b, pairs in found.items():
            if len(pairs) > per_bucket:
                keep = np.linspace(0, len(pairs) - 1, per_bucket).round().astype(int)
                found[b] = [pairs[k] for k in keep]
    return found


def _sample(seq: SensorSequence, pair_id: str, source: np.ndarray, target: np.ndarray, T) -> PairSample:
    return PairSample(
        dataset=seq.name,
        id=pair_id,
        benchmark="KITTI",
        kind="lidar",
        source=source,
        target=target,
        T_target_source=T,
    )


def separation_pairs(
    seq: SensorSequence,
    separations: Sequence[float] = SEPARATIONS_M,
    tolerance: float = TOLERANCE_M,
    per_bucket: Optional[int] = None,
) -> dict:
    """{separation: [PairSample]}: frame j registered onto frame i (i < j) for the frames whose
    sensors are that far apart (+- `tolerance` m); ids ``<name>:<i>-<j>``."""
    return {
        b: [
            _sample(seq, f"{seq.name}:{i}-{j}", seq.points[j], seq.points[i], seq.T_target_source(i, j))
            for i, j in pairs
        ]
        for b, pairs in _frame_pairs(seq, separations, tolerance, per_bucket).items()
    }


def reversed_pose(pose: np.ndarray) -> np.ndarray:
    """world_T_sensor (4, 4) of a sensor at the same place turned by a half turn (the way back)."""
    out = np.array(pose, dtype=np.float64)
    out[:3, :3] = out[:3, :3] @ _FLIP
    return out


def reversed_scan(seq: SensorSequence, index: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3) float32 in the sensor frame, world_T_sensor (4, 4)) of the sensor of frame
    `index` turned by a half turn: the place seen travelling the other way (cast from a still
    pose, noise from ``derive_seed(seed, 9, index)``). Simulated sequences only."""
    if seq.scene is None or seq.sensor is None:
        raise ValueError(f"{seq.name}: a recording has no scene to cast a reversed scan in")
    pose = reversed_pose(seq.poses[index])
    rng = np.random.default_rng(derive_seed(seed, _TAG_REVERSED, index))
    return scan(seq.scene, pose, seq.sensor.scanner, rng)["points"], pose


def opposite_pairs(
    seq: SensorSequence,
    separations: Sequence[float] = SEPARATIONS_M,
    tolerance: float = TOLERANCE_M,
    per_bucket: Optional[int] = None,
    seed: int = 0,
) -> dict:
    """{separation: [PairSample]}: the place of frame j seen the other way (:func:`reversed_scan`)
    registered onto frame i, for frames that far apart; ids ``<name>:<i>-<j>r``. A revisit from
    the opposite direction, as a loop closure meets it."""
    out: dict = {}
    reversed_scans: dict = {}
    for b, pairs in _frame_pairs(seq, separations, tolerance, per_bucket).items():
        out[b] = []
        for i, j in pairs:
            if j not in reversed_scans:
                reversed_scans[j] = reversed_scan(seq, j, seed)
            points, pose = reversed_scans[j]
            T = np.linalg.inv(seq.poses[i]) @ pose
            out[b].append(_sample(seq, f"{seq.name}:{i}-{j}r", points, seq.points[i], T))
    return out


def negative_pairs(a: SensorSequence, b: SensorSequence, count: int) -> list:
    """`count` pairs of a frame of `a` and a frame of `b`, places that share nothing (other
    streets, other recordings): PairSamples with ``T_target_source`` None, whose registration
    must be refused. Frames are spread evenly over both sequences; ids ``<a>:<i>|<b>:<j>``."""
    if count < 1:
        raise ValueError(f"count: expected >= 1 pairs, got {count}")
    ia = np.linspace(0, len(a) - 1, count).round().astype(int)
    ib = np.linspace(len(b) - 1, 0, count).round().astype(int)
    return [
        PairSample(
            dataset=f"{a.name}|{b.name}",
            id=f"{a.name}:{i}|{b.name}:{j}",
            benchmark="KITTI",
            kind="lidar",
            source=b.points[j],
            target=a.points[i],
            T_target_source=None,
        )
        for i, j in zip(ia, ib)
    ]


__all__ = [
    "SEPARATIONS_M",
    "TOLERANCE_M",
    "bucket_of",
    "negative_pairs",
    "opposite_pairs",
    "reversed_pose",
    "reversed_scan",
    "separation",
    "separation_pairs",
]
