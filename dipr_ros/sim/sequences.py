"""Scan sequences with ground-truth poses for any (sensor, scene, rate): :func:`sensor_sequence`
(one) and :func:`sensor_sequences` (a grid of them), as a :class:`SensorSequence`.

A sequence travels its scene's route at the scene's speed (a car at 10 m/s on the street, 5 m/s
on the campus, walking pace 1.5 m/s indoors) and takes a frame every ``1 / rate_hz`` s. Frame
``i`` is stamped ``i / rate_hz``; its pose is ``world_T_sensor`` at the stamp, its points are in
the sensor frame with their firing time after the stamp, and by default they are skewed by the
motion during the frame as a real sensor's are (``deskewed=True``: cast from the stamp's pose).
Keyframe sensors (``*_keyframe``) integrate their last few de-skewed scans in the newest one's
frame and downsample them to 3-5k points (:mod:`.keyframes`): their frames have no time or ring.

Deterministic for a seed: the scene comes from ``derive_seed(seed, 1)``, the route's own draws
from ``derive_seed(seed, 3)``, frame ``i``'s noise from ``derive_seed(seed, 2, i)``; a longer
sequence repeats a shorter one's frames as long as the scene's size stays the same (it grows
only for sequences longer than the default scene).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Iterator, Optional, Sequence, Union

import numpy as np

from ..io.pairs import PairSample
from .campus import make_campus_scene
from .indoor import make_indoor_scene
from .keyframes import keyframe_cloud
from .pairs import derive_seed
from .routes import Motion, scene_route
from .scanner import CHUNK_S, scan
from .scene import Scene
from .sensors import SENSOR_NAMES, Sensor, get_sensor
from .street import make_street_scene

_TAG_SCENE, _TAG_SCAN, _TAG_ROUTE = 1, 2, 3
SCENE_NAMES = ("street", "campus", "indoor")
SPEED_MPS = {"street": 10.0, "campus": 5.0, "indoor": 1.5}  # a car, a small vehicle, walking
START_M = {"street": 0.0, "campus": 20.0, "indoor": 0.0}  # where on the route a sequence starts
RATES_HZ = (5.0, 10.0, 20.0)


@dataclass
class SensorSequence:
    """Frames of one sensor in one scene (or of a recording) with their ground truth."""

    name: str  # "<sensor>/<scene>/<rate>hz" (a recording: "<bag>/<variant>")
    sensor: Optional[Sensor]  # None for a recording
    scene: Optional[Scene]
    rate_hz: float
    speed_mps: float
    # per frame: dict points (N, 3) float32, intensity (N,) | None, ring (N,) uint16 | None,
    # time (N,) float32 | None (s after the stamp)
    scans: list
    poses: np.ndarray  # (K, 4, 4) world_T_sensor at each stamp
    stamps: np.ndarray  # (K,) seconds
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.scans)

    @property
    def points(self) -> list:
        """The frames' points, ``[(N_k, 3) float32]``."""
        return [s["points"] for s in self.scans]

    def T_target_source(self, target: int, source: int) -> np.ndarray:
        """``inv(pose[target]) @ pose[source]``: maps frame ``source``'s points into frame ``target``."""
        return np.linalg.inv(self.poses[target]) @ self.poses[source]

    def pair_samples(self, step: int = 1, benchmark: str = "KITTI") -> list[PairSample]:
        """Frame ``k`` registered onto frame ``k - step`` for every ``k``: the pairs as the pair
        datasets are read (:class:`dipr_ros.io.pairs.PairSample`, ids ``<name>:<target>-<source>``)."""
        if step < 1:
            raise ValueError(f"step: expected >= 1 frames between target and source, got {step}")
        return [
            PairSample(
                dataset=self.name,
                id=f"{self.name}:{k - step}-{k}",
                benchmark=benchmark,
                kind="lidar",
                source=self.scans[k]["points"],
                target=self.scans[k - step]["points"],
                T_target_source=self.T_target_source(k - step, k),
            )
            for k in range(step, len(self.scans))
        ]


def make_scene(kind: str, seed: int, distance: float = 0.0) -> Scene:
    """The scene ``kind`` (street, campus, indoor) from ``seed``, big enough to travel
    ``distance`` m from its start."""
    if kind == "street":
        return make_street_scene(seed, length=max(300.0, distance + 100.0))
    if kind == "campus":
        return make_campus_scene(seed, length=max(300.0, distance + START_M["campus"] + 60.0))
    if kind == "indoor":
        return make_indoor_scene(seed, corridor_length=max(60.0, distance + 10.0))
    raise ValueError(f"unknown scene {kind!r}; choose from {list(SCENE_NAMES)}")


def scene_for(kind: str, seed: int, distance: float = 0.0) -> Scene:
    """The scene :func:`sensor_sequence` travels for ``seed`` (``make_scene(kind,
    derive_seed(seed, 1), distance)``): build it once to reuse it across sensors (``world=``)."""
    return make_scene(kind, derive_seed(seed, _TAG_SCENE), distance)


def _frame_count(rate_hz: float, num_scans: Optional[int], seconds: Optional[float]) -> int:
    if (num_scans is None) == (seconds is None):
        raise ValueError("give exactly one of num_scans and seconds")
    n = int(num_scans) if num_scans is not None else int(np.floor(float(seconds) * rate_hz + 1e-9))
    if n < 1:
        raise ValueError(f"a sequence needs >= 1 frame; got {n} ({num_scans=}, {seconds=}, {rate_hz=} Hz)")
    return n


def sensor_sequence(
    sensor: Union[str, Sensor],
    scene: str = "street",
    rate_hz: float = 10.0,
    num_scans: Optional[int] = None,
    seconds: Optional[float] = None,
    speed: Optional[float] = None,
    seed: int = 0,
    deskewed: bool = False,
    chunk_s: float = CHUNK_S,
    world: Optional[Scene] = None,
) -> SensorSequence:
    """``num_scans`` frames (or ``seconds`` worth) of ``sensor`` (a name of SENSOR_NAMES or a
    Sensor) at ``rate_hz`` along the route of ``scene`` (street, campus, indoor) at ``speed``
    m/s (default the scene's: SPEED_MPS). ``world``: the scene itself, built beforehand (e.g. by
    :func:`scene_for` for the same seed, to reuse it across sensors); it must be of kind
    ``scene`` and long enough. See the module docstring for the conventions."""
    rate_hz = float(rate_hz)
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise ValueError(f"rate_hz: expected a positive frame rate, got {rate_hz}")
    if scene not in SCENE_NAMES:
        raise ValueError(f"unknown scene {scene!r}; choose from {list(SCENE_NAMES)}")
    sens = get_sensor(sensor, rate_hz)
    n = _frame_count(rate_hz, num_scans, seconds)
    speed = SPEED_MPS[scene] if speed is None else float(speed)
    if not np.isfinite(speed) or speed < 0:
        raise ValueError(f"speed: expected >= 0 m/s, got {speed}")
    history = sens.keyframe.scans - 1 if sens.keyframe is not None else 0
    distance = speed * (n + history) / rate_hz
    if world is None:
        world = scene_for(scene, seed, distance)
    elif world.meta.get("kind") != scene:
        raise ValueError(f"world: a {world.meta.get('kind')!r} scene given for scene {scene!r}")
    route = scene_route(world, np.random.default_rng(derive_seed(seed, _TAG_ROUTE)))
    s0 = START_M[scene] + speed * history / rate_hz  # keyframes integrate scans before the first
    if s0 + distance > route.length:
        raise ValueError(
            f"{distance:.0f} m at {speed} m/s do not fit on the {scene} route ({route.length:.0f} m)"
        )
    motion = Motion(world, route, speed, world.meta.get("sensor_height", 1.73), s0)
    stamps = np.arange(n) / rate_hz
    poses = np.stack([motion(t) for t in stamps])
    if sens.keyframe is None:
        scans = [_frame(world, motion, sens, seed, i, deskewed, chunk_s) for i in range(n)]
    else:
        scans = _keyframes(world, motion, sens, seed, n, chunk_s)
    meta = dict(
        seed=int(seed), scene=scene, route_start_m=s0, deskewed=bool(deskewed or sens.keyframe is not None)
    )
    if sens.keyframe is not None:
        meta["keyframe"] = dict(scans=sens.keyframe.scans, target=tuple(sens.keyframe.target))
    name = f"{sens.name}/{scene}/{rate_hz:g}hz"
    return SensorSequence(name, sens, world, rate_hz, speed, scans, poses, stamps, meta)


def _frame(
    world, motion: Motion, sens: Sensor, seed: int, i: int, deskewed: bool, chunk_s: float, key: int = 0
) -> dict:
    """Frame ``i`` (stamp ``i / rate``, noise ``derive_seed(seed, 2, i + key)``): from the stamp's
    pose, or along the motion."""
    t0 = i / sens.rate_hz
    pose = motion(t0) if deskewed else (lambda t: motion(t0 + t))
    rng = np.random.default_rng(derive_seed(seed, _TAG_SCAN, i + key))
    return scan(world, pose, sens.scanner, rng, start=t0, chunk_s=chunk_s)


def _keyframes(world, motion: Motion, sens: Sensor, seed: int, n: int, chunk_s: float) -> list:
    """Keyframe clouds: frame ``i`` integrates the de-skewed scans ``i - scans + 1 .. i``."""
    k = sens.keyframe.scans
    raw, out = {}, []
    for i in range(n):
        for j in range(i - k + 1, i + 1):
            if j not in raw:
                raw[j] = _frame(world, motion, sens, seed, j, True, chunk_s, key=k - 1)["points"]
        clouds = [raw[j] for j in range(i - k + 1, i + 1)]
        poses = [motion(j / sens.rate_hz) for j in range(i - k + 1, i + 1)]
        points, voxel = keyframe_cloud(clouds, poses, sens.keyframe.target)
        out.append(dict(points=points, intensity=None, ring=None, time=None, voxel=voxel))
        raw.pop(i - k + 1, None)
    return out


def sensor_sequences(
    sensors: Sequence[str] = SENSOR_NAMES,
    scenes: Sequence[str] = SCENE_NAMES,
    rates: Sequence[float] = RATES_HZ,
    **kwargs,
) -> Iterator[SensorSequence]:
    """:func:`sensor_sequence` for every (sensor, scene, rate), in that nesting order; ``kwargs``
    (num_scans or seconds, seed, ...) go to each. Names are checked before anything is cast."""
    for s in sensors:
        get_sensor(s)
    for sc in scenes:
        if sc not in SCENE_NAMES:
            raise ValueError(f"unknown scene {sc!r}; choose from {list(SCENE_NAMES)}")
    for s, sc, r in itertools.product(sensors, scenes, rates):
        yield sensor_sequence(s, sc, r, **kwargs)
