"""The simulated sensors by name: :func:`get_sensor` (``'vlp16'``, ``'hdl32'``, ``'vlp32c'``,
``'os1_64'``, ``'os0_128'``, ``'hdl64'``, ``'livox_avia'``, and each of them as keyframe clouds,
``'<name>_keyframe'``) at a frame rate."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Union

from .keyframes import KeyframeSpec
from .lidar import LidarModel, hdl32, hdl64, os0_128, os1_64, vlp16, vlp32c
from .rosette import RosetteScanner, livox_avia
from .scanner import Scanner

_BASE = {
    "vlp16": vlp16,
    "hdl32": hdl32,
    "vlp32c": vlp32c,
    "os1_64": os1_64,
    "os0_128": os0_128,
    "hdl64": hdl64,
    "livox_avia": livox_avia,
}
KEYFRAME_SUFFIX = "_keyframe"
SENSOR_NAMES = tuple(_BASE) + tuple(name + KEYFRAME_SUFFIX for name in _BASE)


@dataclass(frozen=True)
class Sensor:
    """A named sensor: its scanner at the frame rate, and how its frames become keyframe clouds
    (``keyframe`` None: the scans as the sensor gives them)."""

    name: str
    scanner: Union[LidarModel, RosetteScanner]
    keyframe: Optional[KeyframeSpec] = None

    @property
    def rate_hz(self) -> float:
        return self.scanner.rate_hz


def get_sensor(
    sensor: Union[str, Sensor, Scanner], rate_hz: float = 10.0, keyframe: Optional[KeyframeSpec] = None
) -> Sensor:
    """The sensor ``sensor`` (a name of SENSOR_NAMES, a Sensor or a Scanner) framing at
    ``rate_hz``: a spinning LiDAR turns at that rate (its columns scale), the rosette integrates
    ``1 / rate_hz`` per frame. ``keyframe`` overrides the keyframe recipe of a ``*_keyframe``
    name (or makes any sensor a keyframe one)."""
    if isinstance(sensor, Sensor):
        return Sensor(sensor.name, sensor.scanner.at_rate(rate_hz), keyframe or sensor.keyframe)
    if isinstance(sensor, Scanner):
        return Sensor(sensor.name, sensor.at_rate(rate_hz), keyframe)
    if not isinstance(sensor, str) or sensor not in SENSOR_NAMES:
        raise ValueError(f"unknown sensor {sensor!r}; choose from {list(SENSOR_NAMES)}")
    base = sensor[: -len(KEYFRAME_SUFFIX)] if sensor.endswith(KEYFRAME_SUFFIX) else sensor
    if sensor != base and keyframe is None:
        keyframe = KeyframeSpec()
    return Sensor(sensor, _BASE[base]().at_rate(rate_hz), keyframe)
