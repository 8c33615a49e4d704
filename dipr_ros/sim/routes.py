"""Smooth sensor trajectories through a scene: a :class:`Route` (a dense polyline with its
heading) travelled at constant speed, the sensor resting on the ground and heading along it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lidar import sensor_pose
from .scene import Scene

ROUTE_STEP = 0.05  # (m) spacing of a route built here
ARC_SLACK = 1e-6  # (m) an arc length this far outside the route is its end (s0 + v t rounding)


@dataclass(frozen=True)
class Route:
    """A path ``xy (M, 2)`` (dense and smooth: its heading is interpolated between samples)."""

    xy: np.ndarray  # (M, 2)
    arc: np.ndarray  # (M,) cumulative length from the first sample
    heading: np.ndarray  # (M,) unwrapped tangent direction (rad)

    @staticmethod
    def from_points(xy) -> "Route":
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if len(xy) < 3:
            raise ValueError(f"route: expected >= 3 points (M, 2), got {len(xy)}")
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
        heading = np.unwrap(np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0])))
        return Route(xy, arc, heading)

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def at(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x, y and heading at arc lengths ``s`` (any shape)."""
        s = np.asarray(s, dtype=np.float64)
        if np.any(s < -ARC_SLACK) or np.any(s > self.length + ARC_SLACK):
            raise ValueError(
                f"arc length {np.min(s):.2f}..{np.max(s):.2f} m outside the route's 0..{self.length:.2f} m"
            )
        s = np.clip(s, 0.0, self.length)
        return (
            np.interp(s, self.arc, self.xy[:, 0]),
            np.interp(s, self.arc, self.xy[:, 1]),
            np.interp(s, self.arc, self.heading),
        )


def street_route(scene: Scene, rng: np.random.Generator, weave_amplitude: float = 1.2) -> Route:
    """Along the street (+x, from 40 m after its start) with a gentle sinusoidal weave
    (wavelength 80-160 m, amplitude up to ``weave_amplitude`` within the drivable band)."""
    x0, x1 = scene.meta["x_range"]
    y0, y1 = scene.meta["drive_y"]
    yc = 0.5 * (y0 + y1)
    amp = min(weave_amplitude, max(0.5 * (y1 - y0) - 0.5, 0.0))
    wavelength, phase = rng.uniform(80.0, 160.0), rng.uniform(0.0, 2.0 * np.pi)
    xs = x0 + 40.0 + ROUTE_STEP * np.arange(int((x1 - x0 - 40.0) / ROUTE_STEP))
    ys = yc + amp * np.sin(2.0 * np.pi / wavelength * xs + phase)
    return Route.from_points(np.column_stack([xs, ys]))


def scene_route(scene: Scene, rng: np.random.Generator) -> Route:
    """The route a sensor travels in ``scene``: ``meta['route']`` when the scene has one (campus,
    indoor), the street's weave for a street."""
    if "route" in scene.meta:
        return Route.from_points(scene.meta["route"])
    if scene.meta.get("kind") == "street":
        return street_route(scene, rng)
    raise ValueError(f"scene of kind {scene.meta.get('kind')!r} has no route (meta['route'] (M, 2))")


class Motion:
    """The sensor pose at time ``t`` (s since the start) travelling ``route`` at ``speed`` m/s
    from arc length ``s0``, ``height`` above the ground (:func:`.lidar.sensor_pose`)."""

    def __init__(self, scene: Scene, route: Route, speed: float, height: float, s0: float = 0.0):
        self.scene, self.route, self.speed, self.height, self.s0 = (
            scene,
            route,
            float(speed),
            float(height),
            float(s0),
        )

    def __call__(self, t: float) -> np.ndarray:
        x, y, yaw = self.route.at(self.s0 + self.speed * float(t))
        return sensor_pose(self.scene, float(x), float(y), float(yaw), self.height)
