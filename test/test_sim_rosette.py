"""The Livox-Avia-like rosette scanner of dipr_ros.sim.rosette: points per frame, field of view,
coverage that grows with the integration time, a pattern that does not repeat."""

import numpy as np
import pytest

from dipr_ros.sim import RosetteScanner, livox_avia, make_indoor_scene, scan
from dipr_ros.sim.rosette import fov_coverage


def test_avia_frame_size_and_lines():
    s = livox_avia()
    rays = s.directions_and_times()
    assert len(rays) == 24_000 == s.points_per_frame
    assert rays.time.min() == 0.0 and rays.time.max() < 0.1
    assert np.all(np.diff(rays.time) > 0)
    assert set(np.unique(rays.ring)) == set(range(6))
    np.testing.assert_array_equal(np.bincount(rays.ring), 4000)


@pytest.mark.parametrize("duration", [0.02, 0.1, 1.0])
def test_rays_stay_inside_the_field_of_view(duration):
    s = livox_avia()
    az, el, _, _ = s.angles_deg(0.0, duration)
    assert np.abs(az).max() <= 0.5 * 70.4 and np.abs(el).max() <= 0.5 * 77.2
    # and fill it: out to nearly its edges
    assert np.abs(az).max() > 0.45 * 70.4 and np.abs(el).max() > 0.45 * 77.2
    rays = s.directions_and_times(0.0, duration)
    a = np.degrees(np.arctan2(rays.dirs[:, 1], rays.dirs[:, 0]))
    assert np.abs(a).max() <= 0.5 * 70.4 + 0.01 and np.all(rays.dirs[:, 0] > 0)  # all ahead


def test_coverage_grows_with_integration_time():
    s = livox_avia()
    cover = []
    for duration in (0.02, 0.05, 0.1, 0.3, 1.0):
        az, el, _, _ = s.angles_deg(0.0, duration)
        cover.append(fov_coverage(az, el, s.fov_h_deg, s.fov_v_deg, cell_deg=0.5))
    assert np.all(np.diff(cover) > 0.02), cover
    assert cover[0] < 0.35 and cover[-1] > 0.85, cover


def test_the_pattern_does_not_repeat():
    s = livox_avia()
    a, b = s.directions_and_times(0.0), s.directions_and_times(0.1)
    assert np.median(np.linalg.norm(a.dirs - b.dirs, axis=1)) > 0.01
    # and goes on where the previous frame stopped: the first ray of b follows the last of a
    both = s.directions_and_times(0.0, 0.2)
    np.testing.assert_array_equal(both.dirs[24_000:], b.dirs)


def test_rate_and_integration_time():
    assert len(livox_avia().at_rate(20.0).directions_and_times()) == 12_000
    assert len(livox_avia().with_integration(0.5).directions_and_times()) == 120_000
    assert livox_avia(0.2).rate_hz == 5.0
    with pytest.raises(ValueError, match="rate_hz"):
        livox_avia().at_rate(0.0)
    with pytest.raises(ValueError, match="field of view"):
        RosetteScanner(fov_h_deg=200.0)
    with pytest.raises(ValueError, match="spread"):
        RosetteScanner(lines=100, line_spacing_deg=1.0)


def test_a_rosette_frame_indoors_hits_the_walls():
    scene = make_indoor_scene(0)
    pose = np.eye(4)
    pose[:3, 3] = (4.0, 0.0, 0.8)
    s = livox_avia(0.02)  # 4800 rays
    out = scan(scene, pose, s, np.random.default_rng(0))
    assert len(out["points"]) > 0.85 * 4800  # a closed hall: only the dropout loses points
    assert out["ring"].max() == 5 and out["time"].max() < 0.02
    assert np.all(out["points"][:, 0] > 0)
