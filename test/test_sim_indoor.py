"""The indoor hall and corridor of dipr_ros.sim.indoor."""

import numpy as np
import pytest

from dipr_ros.sim import make_indoor_scene, raycast

from numerics import PHYSICAL_TOLERANCE


@pytest.fixture(scope="module")
def indoor():
    return make_indoor_scene(0)


def test_indoor_is_deterministic():
    a, b, c = make_indoor_scene(2), make_indoor_scene(2), make_indoor_scene(3)
    for key, value in a.boxes.__dict__.items():
        np.testing.assert_array_equal(value, b.boxes.__dict__[key])
    assert a.meta["hall"] == b.meta["hall"] != c.meta["hall"]
    with pytest.raises(ValueError, match="corridor_length"):
        make_indoor_scene(0, corridor_length=5.0)


def _rays(n, seed):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("where", [0.1, 0.5, 0.9])
def test_closed_everywhere_on_the_route(indoor, where):
    route = indoor.meta["route"]
    x, y = route[int(where * (len(route) - 1))]
    origin = np.array([x, y, indoor.meta["sensor_height"]])
    hits = raycast(indoor, origin, _rays(3000, 1), t_max=200.0)
    assert np.all(np.isfinite(hits.t))  # walls, floor and ceiling close it off
    assert hits.t.max() < 150.0  # the hall's far wall from the corridor's end at most


def test_the_corridor_is_narrow_and_long(indoor):
    x0, x1, width, height = indoor.meta["corridor"]
    assert x1 - x0 == pytest.approx(60.0, abs=PHYSICAL_TOLERANCE) and 2.0 <= width <= 3.0
    origin = np.array([0.5 * (x0 + x1), 0.0, indoor.meta["sensor_height"]])
    d = _rays(3000, 2)
    hits = raycast(indoor, origin, d, t_max=200.0)
    along = np.abs(d[:, 0]) > 0.99  # nearly along the corridor: far
    across = np.abs(d[:, 0]) < 0.5  # across it: the walls, floor or ceiling within a few metres
    assert np.median(hits.t[along]) > 6.0  # >= ~1 m off-axis clearance / 0.14 of the ray across
    assert hits.t[across].max() < 2.0 * np.hypot(width, height) + 1.0
    # the route runs along the corridor's axis
    route = indoor.meta["route"]
    inside = route[:, 0] > x0
    np.testing.assert_array_equal(route[inside, 1], 0.0)
