"""Motion compensation of a spinning-LiDAR sweep: each point moved into the sensor frame at the
scan stamp, the sensor moving at a constant twist during the sweep."""

from __future__ import annotations

import numpy as np


def deskew(points: np.ndarray, times: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Points (N, 3) measured at `times` (N,) s after the stamp, seen from the pose at the stamp.

    `twist` (6,) = (v, omega) per second in the sensor frame: the sensor pose at t is
    pose_0 @ exp(twist * t), so a point p measured at t is exp(twist * t) @ p in the stamp's frame
    (closed form per point: the rotation axis is the same for all of them).
    """
    pts = np.asarray(points, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)[:, None]  # (N, 1)
    v, w = np.asarray(twist[:3], dtype=np.float64), np.asarray(twist[3:], dtype=np.float64)
    rate = float(np.linalg.norm(w))
    if rate < 1e-12:
        return pts + v * t
    axis = w / rate
    theta = rate * t  # (N, 1) rotation angle of each point
    sin, cos = np.sin(theta), np.cos(theta)
    # R p = p cos + (a x p) sin + a (a . p)(1 - cos)
    rotated = pts * cos + np.cross(axis, pts) * sin + axis * (pts @ axis)[:, None] * (1.0 - cos)
    # V (v t) with V = I + (1 - cos) / theta [a]x + (theta - sin) / theta [a]x^2, [a]x^2 x = a (a.x) - x
    x = v * t  # (N, 3)
    safe = np.where(np.abs(theta) < 1e-12, 1.0, theta)
    c1 = np.where(np.abs(theta) < 1e-12, 0.0, (1.0 - cos) / safe)
    c2 = np.where(np.abs(theta) < 1e-12, 0.0, (theta - sin) / safe)
    ax = np.cross(axis, x)
    aax = axis * (x @ axis)[:, None] - x
    return rotated + x + c1 * ax + c2 * aax
