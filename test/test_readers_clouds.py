"""dipr_ros.io.readers.clouds / ScanFolder: scan files of each format written here (KITTI .bin,
.pcd by pypcd4, .ply by plyfile, .npy) read back bit-exact; a malformed file is one line naming the
file and the field; pairs.json clouds of these formats (dipr_eval)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from plyfile import PlyData, PlyElement
from pypcd4 import PointCloud

from dipr_ros.io.pairs import PairsFileError, read_pairs
from dipr_ros.io.readers import ReaderError, ScanFolder, load_cloud, open_source, scan_files


def _cloud(n=200, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 10, (n, 3)).astype(np.float32), rng.uniform(0, 1, n).astype(np.float32)


def write_bin(path, xyz, inten):
    np.column_stack([xyz, inten]).astype("<f4").tofile(path)


def write_pcd(path, xyz, inten, fields=("x", "y", "z", "intensity")):
    data = np.column_stack([xyz, inten])[:, : len(fields)]
    PointCloud.from_points(data, fields, (np.float32,) * len(fields)).save(path)


def write_ply(path, xyz, inten, names=("x", "y", "z", "intensity")):
    v = np.zeros(len(xyz), dtype=[(n, "f4") for n in names])
    cols = np.column_stack([xyz, inten])
    for i, n in enumerate(names):
        v[n] = cols[:, i]
    PlyData([PlyElement.describe(v, "vertex")]).write(str(path))


def write_npy(path, xyz, inten):
    np.save(path, np.column_stack([xyz, inten]))


WRITERS = {".bin": write_bin, ".pcd": write_pcd, ".ply": write_ply, ".npy": write_npy}


@pytest.mark.parametrize("suffix", sorted(WRITERS))
def test_each_format_round_trips_bit_exact(tmp_path, suffix):
    xyz, inten = _cloud()
    f = tmp_path / f"scan{suffix}"
    WRITERS[suffix](f, xyz, inten)
    pts, got = load_cloud(f)
    assert pts.dtype == np.float32 and pts.shape == xyz.shape
    np.testing.assert_array_equal(pts, xyz)
    np.testing.assert_array_equal(got, inten)


def test_npy_xyz_with_intensity_beside_it(tmp_path):
    xyz, inten = _cloud()
    np.save(tmp_path / "a.npy", xyz)
    assert load_cloud(tmp_path / "a.npy")[1] is None
    np.save(tmp_path / "a_intensity.npy", inten)
    np.testing.assert_array_equal(load_cloud(tmp_path / "a.npy")[1], inten)
    assert [f.name for f in scan_files(tmp_path)] == ["a.npy"]  # the side file is no scan


@pytest.mark.parametrize(
    "name, write, message",
    [
        (
            "s.pcd",
            lambda f, x, i: write_pcd(f, x, i, ("x", "y")),
            "s.pcd: field 'z' missing; expected x, y, z",
        ),
        (
            "s.ply",
            lambda f, x, i: write_ply(f, x, i, ("x", "z", "w", "intensity")),
            "s.ply: field 'y' missing; expected x, y, z",
        ),
        (
            "s.bin",
            lambda f, x, i: f.write_bytes(b"\0" * 17),
            "s.bin: 17 bytes is not a whole number of points",
        ),
        ("s.npy", lambda f, x, i: np.save(f, np.zeros((4, 5))), "s.npy: array of shape (4, 5)"),
        ("s.pcd", lambda f, x, i: f.write_text("garbage\n"), "s.pcd: cannot be read as .pcd"),
        ("s.ply", lambda f, x, i: f.write_bytes(b"ply\nformat nonsense\n"), "s.ply: cannot be read as .ply"),
    ],
)
def test_malformed_file_is_one_line_naming_file_and_field(tmp_path, name, write, message):
    xyz, inten = _cloud(20)
    write(tmp_path / name, xyz, inten)
    with pytest.raises(ReaderError) as err:
        load_cloud(tmp_path / name)
    text = str(err.value)
    assert text.startswith(message) and "\n" not in text, text


def test_folder_sorted_naturally_with_stamps(tmp_path):
    xyz, inten = _cloud(30)
    for i in (10, 2, 1):
        write_bin(tmp_path / f"scan_{i}.bin", xyz + i, inten)
    folder = ScanFolder(tmp_path, rate=10)
    assert [f.name for f in folder.files] == ["scan_1.bin", "scan_2.bin", "scan_10.bin"]
    assert folder.stamps == [1, 100_000_000, 200_000_000]  # 0 is an unset header: 1 ns
    scans = list(folder.scans())
    np.testing.assert_array_equal(scans[2].points, xyz + 10)
    (tmp_path / "times.txt").write_text("1317646000.1\n1317646000.2\n1317646000.3\n")
    assert ScanFolder(tmp_path).stamps == [
        1317646000_100_000_000,
        1317646000_200_000_000,
        1317646000_300_000_000,
    ]
    with pytest.raises(ReaderError, match="--rate and --times both"):
        ScanFolder(tmp_path, rate=10, times=tmp_path / "times.txt")
    (tmp_path / "times.txt").write_text("0.0\n0.1\n")
    with pytest.raises(ReaderError, match=r"times.txt: 2 stamps for 3 scans"):
        ScanFolder(tmp_path)


def test_folder_errors(tmp_path):
    with pytest.raises(ReaderError, match="no scan files in it"):
        open_source(tmp_path)
    xyz, inten = _cloud(30)
    write_bin(tmp_path / "a.bin", xyz, inten)
    with pytest.raises(ReaderError, match="give the scans' stamps with --rate HZ or --times FILE"):
        open_source(tmp_path)
    write_npy(tmp_path / "b.npy", xyz, inten)
    with pytest.raises(ReaderError, match="holds .bin, .npy files; expected scans of one kind"):
        open_source(tmp_path, rate=10)


def test_bad_file_in_a_folder_fails_that_cloud_only(tmp_path):
    xyz, inten = _cloud(30)
    for i in range(3):
        write_pcd(tmp_path / f"s{i}.pcd", xyz, inten, ("x", "y", "z", "intensity") if i != 1 else ("x", "y"))
    with open_source(tmp_path, rate=5) as reader:
        msgs = list(reader.messages())
        assert len(msgs) == 3 and reader.topics["/points"].count == 3
        assert reader.deserialize(msgs[0]).width == 30
        with pytest.raises(ReaderError, match="s1.pcd: field 'z' missing"):
            reader.deserialize(msgs[1])
        assert reader.deserialize(msgs[2]).header.stamp.nanosec == 400_000_000


@pytest.mark.parametrize("suffix", [".pcd", ".ply", ".bin"])
def test_pairs_json_clouds_by_extension(tmp_path, suffix):
    xyz, inten = _cloud()
    WRITERS[suffix](tmp_path / f"t{suffix}", xyz, inten)
    WRITERS[suffix](tmp_path / f"s{suffix}", xyz[::-1].copy(), inten)
    pair = {"id": "0", "target": f"t{suffix}", "source": f"s{suffix}", "T_target_source": np.eye(4).tolist()}
    (tmp_path / "pairs.json").write_text(json.dumps({"name": "d", "pairs": [dict(pair, benchmark="LiDAR")]}))
    (sample,) = read_pairs(tmp_path / "pairs.json")
    np.testing.assert_array_equal(sample.target, xyz)
    np.testing.assert_array_equal(sample.source, xyz[::-1])
    (tmp_path / f"s{suffix}").write_bytes(b"\0" * 5)
    with pytest.raises(PairsFileError, match=rf"pairs\[0\] \(id '0'\): 'source' s{suffix}: "):
        read_pairs(tmp_path / "pairs.json")


def test_dipr_eval_folder_of_scans_with_poses(tmp_path, capsys):
    """A folder of scans + KITTI poses.txt (+ calib.txt) is a dipr_eval spec: consecutive pairs."""
    from dipr_ros.tools import eval as dipr_eval

    xyz, inten = _cloud(300)
    for i in range(3):
        write_ply(tmp_path / f"{i:06d}.ply", xyz + np.float32(i), inten)
    poses = [np.eye(4) for _ in range(3)]
    for i, T in enumerate(poses):
        T[:3, 3] = (i, 0, 0)
    (tmp_path / "poses.txt").write_text(
        "".join(" ".join(str(float(v)) for v in T[:3].reshape(-1)) + "\n" for T in poses)
    )
    samples = read_pairs(tmp_path)
    assert [s.id for s in samples] == ["000000<-000001", "000001<-000002"]
    np.testing.assert_array_equal(samples[1].target, xyz + np.float32(1))
    np.testing.assert_array_equal(samples[0].T_target_source, np.linalg.inv(poses[0]) @ poses[1])
    (tmp_path / "calib.txt").write_text(
        "Tr: " + " ".join(str(float(v)) for v in poses[2][:3].reshape(-1)) + "\n"
    )
    assert len(read_pairs(tmp_path)) == 2
    (tmp_path / "poses.txt").write_text("1 0 0\n")
    assert dipr_eval.main([str(tmp_path)]) == 2
    assert "poses.txt: line 1: 3 numbers; expected 12" in capsys.readouterr().err
