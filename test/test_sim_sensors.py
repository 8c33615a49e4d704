"""The sensor registry of dipr_ros.sim.sensors."""

import pytest

from dipr_ros.sim import SENSOR_NAMES, KeyframeSpec, LidarModel, RosetteScanner, Sensor, get_sensor, vlp16


def test_every_sensor_at_every_rate():
    expected = {"vlp16", "hdl32", "vlp32c", "os1_64", "os0_128", "hdl64", "livox_avia"}
    assert expected <= set(SENSOR_NAMES)
    assert {n + "_keyframe" for n in expected} <= set(SENSOR_NAMES)
    for name in SENSOR_NAMES:
        for rate in (5.0, 10.0, 20.0):
            s = get_sensor(name, rate)
            assert s.name == name and s.rate_hz == rate
            assert (s.keyframe is not None) == name.endswith("_keyframe")
            assert s.scanner.frame_s == 1.0 / rate  # both set it as 1 / rate


def test_rate_scales_columns_and_integration():
    assert get_sensor("vlp16", 20.0).scanner.azimuth_steps == 900
    assert get_sensor("vlp16", 5.0).scanner.azimuth_steps == 3600
    assert isinstance(get_sensor("vlp16").scanner, LidarModel)
    avia = get_sensor("livox_avia", 20.0).scanner
    assert isinstance(avia, RosetteScanner) and avia.points_per_frame == 12_000


def test_unknown_sensor_names_the_choices():
    with pytest.raises(ValueError, match="unknown sensor 'vlp64'.*livox_avia"):
        get_sensor("vlp64")
    with pytest.raises(ValueError, match="unknown sensor"):
        get_sensor(16)


def test_objects_pass_through():
    s = get_sensor(vlp16(64), 10.0)
    assert s.scanner.azimuth_steps == 64 and s.keyframe is None
    k = get_sensor(Sensor("mine", vlp16(64), KeyframeSpec(scans=3)), 20.0)
    assert k.keyframe.scans == 3 and k.scanner.azimuth_steps == 32
