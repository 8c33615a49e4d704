"""The spinning LiDAR models of dipr_ros.sim.lidar: datasheet beam layouts, columns that scale
with the rotation rate, rays of a part of a sweep."""

import numpy as np
import pytest

from dipr_ros.sim import Ground, Scene, get_model, hdl32, hdl64, os0_128, os1_64, scan, vlp16, vlp32c
from dipr_ros.sim.lidar import PRESET_NAMES, VLP32C_ELEVATION_DEG, beam_directions

from numerics import PHYSICAL_TOLERANCE


@pytest.mark.parametrize(
    "make, beams, lowest, highest, columns",
    [
        (vlp16, 16, -15.0, 15.0, 1800),
        (hdl32, 32, -30.67, 10.67, 2170),
        (vlp32c, 32, -25.0, 15.0, 1800),
        (os0_128, 128, -45.0, 45.0, 1024),
        (os1_64, 64, -16.6, 16.6, 1024),
        (hdl64, 64, -24.9, 2.0, 2000),
    ],
)
def test_presets_match_their_datasheets(make, beams, lowest, highest, columns):
    m = make()
    assert m.num_beams == beams and m.azimuth_steps == columns and m.rate_hz == 10.0
    # the table's / linspace's / arange's end points: exact
    assert min(m.elevation_deg) == lowest and max(m.elevation_deg) == highest
    assert len(set(m.elevation_deg)) == beams


def test_beam_spacings():
    v16 = np.sort(vlp16().elevation_deg)
    np.testing.assert_array_equal(np.diff(v16), 2.0)  # integers in float64: exact
    h32 = np.diff(np.sort(hdl32().elevation_deg))
    assert np.allclose(h32, 41.34 / 31, rtol=0, atol=PHYSICAL_TOLERANCE)  # 1.33 deg apart
    v32 = np.diff(np.sort(VLP32C_ELEVATION_DEG))
    assert (
        v32.min() == pytest.approx(1.0 / 3.0, abs=PHYSICAL_TOLERANCE) and v32.max() > 9.0
    )  # dense at 0, sparse at -25
    # the VLP-32C packs 0.333 deg beams between -4 and +1.667 deg (the manual's table)
    near = np.sort(VLP32C_ELEVATION_DEG)[
        (np.sort(VLP32C_ELEVATION_DEG) >= -4.0) & (np.sort(VLP32C_ELEVATION_DEG) <= 1.667)
    ]
    assert len(near) == 18
    o = np.diff(np.sort(os0_128().elevation_deg))
    assert np.allclose(o, 90.0 / 127, rtol=0, atol=PHYSICAL_TOLERANCE)


@pytest.mark.parametrize("name", ["vlp16", "hdl32", "vlp32c", "os0_128", "os1_64", "hdl64"])
def test_columns_scale_with_the_rate(name):
    m = get_model(name)
    at5, at20 = m.at_rate(5.0), m.at_rate(20.0)
    assert at5.azimuth_steps == 2 * m.azimuth_steps
    assert at20.azimuth_steps == round(m.azimuth_steps / 2)
    assert at5.rate_hz == 5.0 and at20.rate_hz == 20.0
    # the firing rate stays: the same columns per second (to one column's rounding)
    assert abs(at20.column_rate_hz - m.column_rate_hz) <= 0.5 * 20.0
    rays = at20.directions_and_times()
    assert len(rays) == at20.azimuth_steps * at20.num_beams
    assert rays.time.min() == 0.0 and rays.time.max() < 1.0 / 20.0
    assert np.all(np.diff(rays.time) >= 0)


def test_rate_must_be_positive():
    for bad in (0.0, -10.0, float("nan")):
        with pytest.raises(ValueError, match="rate_hz"):
            vlp16().at_rate(bad)


def test_unknown_model_names_the_choices():
    with pytest.raises(ValueError, match="unknown LiDAR model 'vlp64'.*vlp16"):
        get_model("vlp64")
    assert set(PRESET_NAMES) >= {"vlp16", "hdl32", "vlp32c", "os0_128", "os1_64", "hdl64"}


def test_one_sweep_is_the_beam_directions():
    m = vlp16(64)
    rays = m.directions_and_times()
    dirs, ring, column = beam_directions(m)
    np.testing.assert_array_equal(rays.dirs, dirs)
    np.testing.assert_array_equal(rays.ring, ring)
    # a sweep starting at a multiple of the period: the same rays and times
    again = m.directions_and_times(start=3 * m.frame_s)
    np.testing.assert_array_equal(again.dirs, dirs)
    np.testing.assert_array_equal(again.time, rays.time)


def test_part_of_a_sweep():
    m = vlp16(360)
    half = m.directions_and_times(duration=0.5 * m.frame_s)
    assert len(half) == 180 * 16
    full = m.directions_and_times()
    np.testing.assert_array_equal(half.dirs, full.dirs[: len(half)])
    with pytest.raises(ValueError, match="duration"):
        m.directions_and_times(duration=-1.0)


def test_rings_of_a_scan_follow_the_elevations():
    walls = [(20.0, 0.0, 3.0, 0.2, 21.0, 3.0, 0.0, 0.5), (-20.0, 0.0, 3.0, 0.2, 21.0, 3.0, 0.0, 0.5)]
    walls += [(0.0, 20.0, 3.0, 21.0, 0.2, 3.0, 0.0, 0.5), (0.0, -20.0, 3.0, 21.0, 0.2, 3.0, 0.0, 0.5)]
    ceiling = (0.0, 0.0, 6.1, 21.0, 21.0, 0.1, 0.0, 0.5)
    scene = Scene.from_primitives(Ground.flat(0.0), boxes=walls + [ceiling])
    pose = np.eye(4)
    pose[2, 3] = 1.7  # in a closed 40 x 40 x 6 m room: every beam hits
    m = vlp32c(90)
    out = scan(scene, pose, m, np.random.default_rng(0))
    assert len(np.unique(out["ring"])) == 32
    r = np.linalg.norm(out["points"].astype(np.float64), axis=1)
    el = np.degrees(np.arcsin(out["points"][:, 2] / r))
    med = [np.median(el[out["ring"] == k]) for k in range(32)]
    assert np.all(np.diff(med) > 0)  # ring 0 lowest
    assert med[0] == pytest.approx(-25.0, abs=0.5) and med[-1] == pytest.approx(15.0, abs=0.5)
