"""Shared synthetic geometry for the core unit tests (deterministic, seeded, ROS-free), and the
fixtures several test modules use.

`structured_scene` is an outdoor-like scene (metres): a ground plane with walls, boxes and
cylinders, sampled uniformly by area with Gaussian noise. Everything takes an explicit seed.
"""

from __future__ import annotations

import numpy as np
import pytest

# ---------------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op torch thread: on a shared 2-core machine two threads run several times slower
    (modules use it with `pytestmark = pytest.mark.usefixtures("one_thread")`)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def drive():
    """Six simulated HDL-64 scans 5 m apart (10 m/s at 2 Hz) for the node tests (modules may
    define their own)."""
    from dipr_ros.sim import lidar_drive

    return lidar_drive(seed=0, num_scans=6, speed_mps=10.0, rate_hz=2.0)


@pytest.fixture(scope="module")
def ros_context():
    """A private rclpy Context for the client side of the node tests (skips without rclpy)."""
    rclpy = pytest.importorskip("rclpy")
    from dipr_ros.ros.harness import setup_ros_environ

    setup_ros_environ()
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    yield ctx
    ctx.try_shutdown()


@pytest.fixture(scope="session")
def batch_bags(tmp_path_factory):
    """([3 small bags of simulated drives], a corrupt bag) for the dipr_batch tests."""
    from batch_fixtures import write_bags, write_corrupt_bag

    root = tmp_path_factory.mktemp("batch_bags")
    good = write_bags(root, 3)
    return good, write_corrupt_bag(root, good[0])


@pytest.fixture(scope="session")
def batch_sequential(batch_bags, tmp_path_factory):
    """dipr_replay of each of the 3 bags, one after another: bag name -> its output folder."""
    from batch_fixtures import replay_sequentially

    return replay_sequentially(batch_bags[0], tmp_path_factory.mktemp("batch_sequential"))


@pytest.fixture
def victim(tmp_path):
    """A file outside the output folder that a planted link points at."""
    path = tmp_path / "outside.txt"
    path.write_text("keep me")
    (tmp_path / "out").mkdir()
    return path


# ---------------------------------------------------------------------------------------------
# rotations / transforms


def axis_angle_rotation(axis, angle_rad: float) -> np.ndarray:
    """Rodrigues' formula: (3, 3) rotation by `angle_rad` about `axis`."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1.0 - np.cos(angle_rad)) * K @ K


def random_rotation(rng: np.random.Generator, max_angle_deg: float | None = None) -> np.ndarray:
    """A random rotation: uniform over SO(3), or a random axis with angle in [0, max_angle_deg]."""
    if max_angle_deg is None:
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
    angle = np.radians(rng.uniform(0.0, max_angle_deg))
    return axis_angle_rotation(rng.normal(size=3), angle)


def random_transform(
    rng: np.random.Generator, max_angle_deg: float | None = None, max_translation: float = 5.0
) -> np.ndarray:
    """A random proper rigid 4x4 transform (float64)."""
    T = np.eye(4)
    T[:3, :3] = random_rotation(rng, max_angle_deg)
    T[:3, 3] = rng.uniform(-max_translation, max_translation, size=3)
    return T


def transform_points(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Independent reference of p' = R p + t (row vectors)."""
    return points @ T[:3, :3].T + T[:3, 3]


def perturbation(angle_deg: float, translation_m: float, seed: int = 0) -> np.ndarray:
    """A transform with rotation of exactly `angle_deg` and translation of norm `translation_m`."""
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = axis_angle_rotation(rng.normal(size=3), np.radians(angle_deg))
    d = rng.normal(size=3)
    T[:3, 3] = translation_m * d / np.linalg.norm(d)
    return T


# ---------------------------------------------------------------------------------------------
# surface samplers


def sample_rectangle(rng, origin, u, v, n: int) -> np.ndarray:
    """n points uniform on the parallelogram origin + a u + b v, a, b in [0, 1]."""
    ab = rng.uniform(0.0, 1.0, size=(n, 2))
    return np.asarray(origin) + ab[:, :1] * np.asarray(u) + ab[:, 1:] * np.asarray(v)


def sample_box(rng, center, size, yaw: float, n: int, with_bottom: bool = False) -> np.ndarray:
    """n points on the faces of a yawed box (area-proportional), bottom face optional."""
    sx, sy, sz = size
    faces = [  # (origin, u, v) in the box frame, centred at 0
        ((-sx / 2, -sy / 2, sz / 2), (sx, 0, 0), (0, sy, 0)),  # top
        ((-sx / 2, -sy / 2, -sz / 2), (sx, 0, 0), (0, 0, sz)),  # -y
        ((-sx / 2, sy / 2, -sz / 2), (sx, 0, 0), (0, 0, sz)),  # +y
        ((-sx / 2, -sy / 2, -sz / 2), (0, sy, 0), (0, 0, sz)),  # -x
        ((sx / 2, -sy / 2, -sz / 2), (0, sy, 0), (0, 0, sz)),  # +x
    ]
    if with_bottom:
        faces.append(((-sx / 2, -sy / 2, -sz / 2), (sx, 0, 0), (0, sy, 0)))
    areas = np.array([np.linalg.norm(np.cross(u, v)) for _, u, v in faces])
    counts = rng.multinomial(n, areas / areas.sum())
    pts = np.concatenate([sample_rectangle(rng, o, u, v, c) for (o, u, v), c in zip(faces, counts)])
    R = axis_angle_rotation((0, 0, 1), yaw)
    return pts @ R.T + np.asarray(center)


def sample_cylinder(rng, center_xy, radius: float, height: float, n: int) -> np.ndarray:
    """n points on the side of a vertical cylinder standing on z = 0."""
    phi = rng.uniform(0.0, 2 * np.pi, size=n)
    z = rng.uniform(0.0, height, size=n)
    return np.stack([center_xy[0] + radius * np.cos(phi), center_xy[1] + radius * np.sin(phi), z], 1)


def sample_sphere(rng, center, radius: float, n: int) -> np.ndarray:
    """n points uniform on a sphere."""
    d = rng.normal(size=(n, 3))
    return np.asarray(center) + radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def structured_scene(
    seed: int = 0,
    n_points: int = 20000,
    extent: float = 20.0,
    noise: float = 0.01,
    sample_seed: int | None = None,
) -> np.ndarray:
    """A deterministic outdoor-like scene of about `n_points` points (metres).

    Ground plane [-extent/2, extent/2]^2 at z = 0, two perpendicular walls, six yawed boxes and
    three cylinders, sampled area-proportionally with N(0, noise) jitter. The geometry (object
    placement) depends only on `seed`.
    """
    rng = np.random.default_rng(seed)
    h = extent / 2
    parts = []  # (kind, params, area)
    parts.append(("rect", ((-h, -h, 0.0), (extent, 0, 0), (0, extent, 0)), extent * extent))
    parts.append(("rect", ((-h, h, 0.0), (extent, 0, 0), (0, 0, 3.0)), extent * 3.0))  # wall +y
    parts.append(("rect", ((-h, -h, 0.0), (0, extent, 0), (0, 0, 2.5)), extent * 2.5))  # wall -x
    for _ in range(6):
        size = rng.uniform([1.0, 1.0, 0.8], [3.5, 3.0, 2.5])
        center = (rng.uniform(-h + 3, h - 3), rng.uniform(-h + 3, h - 3), size[2] / 2)
        yaw = rng.uniform(0, np.pi)
        area = 2 * (size[0] * size[2] + size[1] * size[2]) + size[0] * size[1]
        parts.append(("box", (center, size, yaw), area))
    for _ in range(3):
        r, height = rng.uniform(0.3, 0.8), rng.uniform(1.5, 4.0)
        c = (rng.uniform(-h + 2, h - 2), rng.uniform(-h + 2, h - 2))
        parts.append(("cyl", (c, r, height), 2 * np.pi * r * height))
    if sample_seed is not None:
        rng = np.random.default_rng([seed, sample_seed])
    areas = np.array([p[2] for p in parts])
    counts = rng.multinomial(n_points, areas / areas.sum())
    out = []
    for (kind, params, _), c in zip(parts, counts):
        if kind == "rect":
            out.append(sample_rectangle(rng, *params, c))
        elif kind == "box":
            out.append(sample_box(rng, *params, c))
        else:
            out.append(sample_cylinder(rng, *params, c))
    pts = np.concatenate(out)
    return pts + rng.normal(scale=noise, size=pts.shape)
