"""The pair sets of the acceptance calibration (benchmarks/bench_acceptance.py): simulated and real
LiDAR pairs for the kitti preset, simulated rooms, the 3DMatch dev pairs and the real indoor
fragments for the indoor presets, and unrelated clouds (any success on them is a false accept).
Each `Case` names its group, its real scenes (the held-out folds) and, for a fragment pair, its
measured overlap (its bucket)."""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dipr_ros.io.pairs import PairSample, read_pairs
from dipr_ros.sim.samples import simulated_pairs

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
FRAGMENTS = "rgbd_real_fragments"
OVERLAP_BUCKETS = ((0.3, ">= 30 %"), (0.05, "5-30 %"), (0.0, "< 5 %"))  # (lower bound, name)


@dataclass
class Case:
    """One registration to run: a pair and, when it has one, its ground truth."""

    name: str
    group: str  # what kind of pair (for the report)
    source: np.ndarray
    target: np.ndarray
    T: np.ndarray | None  # None: unrelated clouds, any success is a false accept
    benchmark: str = "KITTI"
    scenes: tuple = ()  # the real scenes its clouds show (the held-out folds); () simulated
    overlap: float | None = None  # measured overlap of a right pair (its bucket)

    @property
    def id(self) -> str:  # as a PairSample (pair_sets.write_pairs_npz)
        return self.name


# -- the sets -----------------------------------------------------------------------------------
def _real(name: str) -> list[PairSample]:
    path = DATA / name / "pairs.json"
    return read_pairs(path) if path.is_file() else []


def _raw22_pairs(steps=(1, 3, 5)) -> list[Case]:
    """Pairs of the real 10 Hz KITTI-raw sequence with the reference poses (k, k + step)."""
    bag = DATA / "rosbag_kitti_raw22"
    if not bag.is_dir():
        return []
    from dipr_ros.io.bag import BagReader, pose_of
    from dipr_ros.io.pointcloud2 import decode

    scans, poses = [], []
    with BagReader(bag) as r:
        for m in r.messages(["/velodyne_points", "/ground_truth/velodyne_pose"]):
            msg = r.deserialize(m)
            if m.topic == "/velodyne_points":
                scans.append(decode(msg).points)
            else:
                poses.append(pose_of(msg, m.msgtype)[1])
    out = []
    for step in steps:
        for k in range(0, len(scans) - step, step):
            T = np.linalg.inv(poses[k]) @ poses[k + step]
            out.append(
                Case(
                    f"raw22_{k}_{k + step}",
                    f"real KITTI-raw, {step} scan(s) apart",
                    scans[k + step],
                    scans[k],
                    T,
                )
            )
    return out


def _random_cloud(seed: int, extent: float, n: int = 60000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-extent / 2, extent / 2, size=(n, 3)) * [1.0, 1.0, 0.15]


def _cross(samples: list, per_block: int, limit: int, group: str, benchmark: str) -> list[Case]:
    """Source of one pair against the target of a pair from another scene / room."""
    out = []
    for i, j in itertools.permutations(range(len(samples)), 2):
        if i // per_block == j // per_block:
            continue
        if len(out) >= limit:
            break
        out.append(
            Case(
                f"{samples[i].id}~{samples[j].id}",
                group,
                samples[i].source,
                samples[j].target,
                None,
                benchmark,
            )
        )
    return out


def lidar_cases(n_sim: int, n_cross: int) -> list[Case]:
    """Right-candidate and wrong LiDAR pairs for the kitti preset."""
    sim = simulated_pairs("lidar", n_sim, 0)
    real = _real("lidar_kitti00_f0_f1") + _real("lidar_koide_pair")
    cases = [
        Case(s.id, "simulated street, 2-10 m", s.source, s.target, s.T_target_source, s.benchmark)
        for s in sim
    ]
    cases += [Case(s.id, "real dev pair", s.source, s.target, s.T_target_source, s.benchmark) for s in real]
    raw22 = _raw22_pairs()
    cases += raw22
    # wrong: other streets, real scans of other places, random clouds
    cases += _cross(sim, 4, n_cross, "unrelated: other simulated street", "KITTI")
    # one scan per place: a KITTI-raw scan every 4, the dev pairs' scans (each pair is one place)
    places = [[c.target] for c in raw22[: len(raw22) // 3 : 4]] + [[s.target, s.source] for s in real]
    for (a, pa), (b, pb) in itertools.combinations(enumerate(places), 2):
        if a < len(places) - len(real) and b < len(places) - len(real):
            continue  # two scans of the same KITTI-raw drive may overlap
        for i, sa in enumerate(pa):
            for j, sb in enumerate(pb):
                cases.append(
                    Case(f"place{a}.{i}~place{b}.{j}", "unrelated: real scans of other places", sa, sb, None)
                )
    for k, s in enumerate(sim[:20]):
        cases.append(
            Case(f"random~{s.id}", "unrelated: random cloud", _random_cloud(k, 80.0), s.target, None)
        )
    return cases


def rgbd_cases(
    n_sim: int, n_low: int, n_cross: int, overlap=(0.3, 0.7), fragments: int | None = None
) -> list[Case]:
    """Right-candidate and wrong RGB-D pairs for the 3dmatch presets (`fragments`: this many of the
    real fragment pairs, evenly spread; None: all)."""
    sim = simulated_pairs("rgbd", n_sim, 0, overlap=overlap)
    low = simulated_pairs("rgbd", n_low, 1, overlap=(0.05, 0.3))
    real = _real("rgbd_3dmatch_dev")
    cases = [
        Case(
            s.id,
            f"simulated room, {overlap[0]:.0%}-{overlap[1]:.0%} overlap",
            s.source,
            s.target,
            s.T_target_source,
            "3DMatch",
        )
        for s in sim
    ]
    cases += [
        Case(s.id, "simulated room, 5-30 % overlap", s.source, s.target, s.T_target_source, "3DMatch")
        for s in low
    ]
    cases += [  # 3DMatch's fragments of 7-scenes-redkitchen: the kitchen of the real fragments
        Case(s.id, "real dev pair", s.source, s.target, s.T_target_source, "3DMatch", ("redkitchen",))
        for s in real
    ]
    real_fragments = fragment_cases()
    if fragments is not None:
        real_fragments = real_fragments[:: max(1, len(real_fragments) // max(1, fragments))]
    cases += real_fragments
    cases += _cross(sim + low, 3, n_cross, "unrelated: other simulated room", "3DMatch")
    for k, s in enumerate((sim + real)[:20]):
        cases.append(
            Case(
                f"random~{s.id}",
                "unrelated: random cloud",
                _random_cloud(k, 5.0, 40000),
                s.target,
                None,
                "3DMatch",
            )
        )
    return cases


def bucket_of(overlap: float) -> str:
    return next(name for lo, name in OVERLAP_BUCKETS if overlap >= lo)


def _scenes(pair_id: str) -> tuple:
    """The scenes of a fragment pair id ('redkitchen_01_to_tabletop_00': redkitchen, tabletop)."""
    return tuple(sorted({part.rsplit("_", 1)[0] for part in pair_id.split("_to_")}))


def fragment_cases() -> list[Case]:
    """The real indoor fragments (../shared/data/rgbd_real_fragments): the right-candidate pairs of
    each scene, grouped by scene and overlap bucket, and the negatives (other scene, or no
    overlap: any success is a false accept, whatever transform the file gives)."""
    root = DATA / FRAGMENTS
    if not (root / "negatives.json").is_file():
        return []
    cases = []
    for s in read_pairs(root / "pairs.json"):
        scenes = _scenes(s.id)
        group = f"real fragments, {scenes[0]}, {bucket_of(s.overlap)} overlap"
        cases.append(Case(s.id, group, s.source, s.target, s.T_target_source, s.benchmark, scenes, s.overlap))
    clouds: dict = {}  # negatives.json has no transforms (read_pairs wants one): its clouds as they are
    group = "unrelated: real fragments of another scene or without overlap"
    for p in json.loads((root / "negatives.json").read_text())["pairs"]:
        for k in ("source", "target"):
            if p[k] not in clouds:
                clouds[p[k]] = np.load(root / p[k])
        src, tgt = clouds[p["source"]], clouds[p["target"]]
        cases.append(Case(p["id"], group, src, tgt, None, "3DMatch", _scenes(p["id"]), 0.0))
    return cases
