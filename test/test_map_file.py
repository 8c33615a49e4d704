"""dipr_ros.io.map_file: a map as .ply / .pcd, read back by the scan readers."""

from __future__ import annotations

import numpy as np
import pytest

from dipr_ros.io.map_file import MapFileError, write_map
from dipr_ros.io.readers.clouds import load_cloud


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_round_trip_float32(tmp_path, suffix):
    pts = np.random.default_rng(0).normal(size=(300, 3)) * 50
    path = write_map(tmp_path / f"map{suffix}", pts)
    got, intensity = load_cloud(path)
    np.testing.assert_array_equal(got, pts.astype(np.float32))  # float32 on disk, exactly
    assert intensity is None and [p.name for p in tmp_path.iterdir()] == [f"map{suffix}"]  # no temp left


def test_other_suffixes_are_refused(tmp_path):
    with pytest.raises(MapFileError, match=r"map.xyz: map format '.xyz'; expected .ply or .pcd"):
        write_map(tmp_path / "map.xyz", np.zeros((1, 3)))
