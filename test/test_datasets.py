"""dipr_ros.io.pairs.read_pairs on malformed pairs.json files: one error naming the file,
the pair, the key and what is expected."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dipr_ros.io.pairs import PairsFileError, outline_pairs, read_pairs

from numerics import elementwise_rtol

CLOUD = "an (N, 3) array of numbers in a .npy file"
MATRIX = "a 4x4 matrix: a list of 4 rows of 4 finite numbers"


@pytest.fixture
def pairs_dir(tmp_path):
    """A valid one-pair pairs.json with small clouds; `write(pairs=...)` replaces its content."""
    (tmp_path / "clouds").mkdir()
    for name in ("s", "t"):
        np.save(
            tmp_path / "clouds" / f"{name}.npy",
            np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32),
        )
    return tmp_path


def _pair(**change):
    p = {
        "id": "p0",
        "source": "clouds/s.npy",
        "target": "clouds/t.npy",
        "T_target_source": np.eye(4).tolist(),
        "benchmark": "KITTI",
    }
    for k, v in change.items():
        if v is None:
            del p[k]
        else:
            p[k] = v
    return p


def _error(root, content) -> str:
    (root / "pairs.json").write_text(json.dumps(content))
    with pytest.raises(PairsFileError) as err:
        read_pairs(root)
    assert "\n" not in str(err.value)
    return str(err.value)


def test_valid_file_reads(pairs_dir):
    (pairs_dir / "pairs.json").write_text(json.dumps({"name": "x", "pairs": [_pair()]}))
    (s,) = read_pairs(pairs_dir)
    assert (s.id, s.benchmark, s.source.shape, s.source.dtype) == ("p0", "KITTI", (50, 3), np.float32)


def test_selected_pairs_and_the_outline(pairs_dir):
    """read_pairs(select) reads those pairs only (a broken pair elsewhere is not read); the
    outline counts the pairs and names their clouds without loading one."""
    broken = _pair(id="p1", source="clouds/missing.npy")
    (pairs_dir / "pairs.json").write_text(
        json.dumps({"name": "x", "pairs": [_pair(), broken, _pair(id="p2")]})
    )
    assert [s.id for s in read_pairs(pairs_dir, range(2, 3))] == ["p2"]
    assert [s.id for s in read_pairs(pairs_dir, range(0, 1))] == ["p0"]
    with pytest.raises(PairsFileError, match="missing.npy"):
        read_pairs(pairs_dir, range(0, 2))
    with pytest.raises(PairsFileError, match="pairs 2-3 asked for, it holds 3"):
        read_pairs(pairs_dir, range(2, 4))
    outline = outline_pairs(pairs_dir)
    assert (len(outline), outline.name, outline.path) == (3, "x", pairs_dir / "pairs.json")
    assert outline.clouds[1] == [pairs_dir / "clouds/missing.npy", pairs_dir / "clouds/t.npy"]


def test_top_level_list(pairs_dir):
    assert _error(pairs_dir, [_pair()]) == (
        f"{pairs_dir}/pairs.json: expected a JSON object with a 'pairs' list at the top level, got a list"
    )


def test_no_pairs_list(pairs_dir):
    assert _error(pairs_dir, {"name": "x"}) == (
        f"{pairs_dir}/pairs.json: 'pairs': expected a list of pairs (objects with id, source, "
        f"target, T_target_source, benchmark), got nothing"
    )
    assert _error(pairs_dir, {"pairs": [3]}) == (
        f"{pairs_dir}/pairs.json: pairs[0]: expected an object with id, source, target, "
        f"T_target_source, benchmark, got a number"
    )


@pytest.mark.parametrize(
    "key, expected",
    [
        ("T_target_source", MATRIX),
        ("benchmark", "one of ['KITTI', 'LiDAR', '3DMatch', '3DLoMatch']"),
        ("source", f"the path of {CLOUD}, relative to the pairs file"),
        ("target", f"the path of {CLOUD}, relative to the pairs file"),
    ],
)
def test_missing_keys(pairs_dir, key, expected):
    assert _error(pairs_dir, {"pairs": [_pair(**{key: None})]}) == (
        f"{pairs_dir}/pairs.json: pairs[0] (id 'p0'): missing key '{key}' (expected {expected})"
    )


def test_missing_id(pairs_dir):
    assert _error(pairs_dir, {"pairs": [_pair(), _pair(id=None)]}) == (
        f"{pairs_dir}/pairs.json: pairs[1]: missing key 'id' (expected a string naming the pair)"
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (
            {"T_target_source": np.eye(4)[:3].tolist()},
            f"'T_target_source' has shape (3, 4), expected {MATRIX}",
        ),
        (
            {"T_target_source": [["a"] * 4] * 4},
            f"'T_target_source' holds values that are not numbers, expected {MATRIX}",
        ),
        ({"T_target_source": "identity"}, f"'T_target_source' is a string, expected {MATRIX}"),
        (
            {"benchmark": "Foo"},
            "'benchmark' is 'Foo', expected one of ['KITTI', 'LiDAR', '3DMatch', '3DLoMatch']",
        ),
        ({"source": 7}, f"'source' is a number, expected the path of {CLOUD}, relative to the pairs file"),
    ],
)
def test_wrong_values(pairs_dir, change, message):
    assert (
        _error(pairs_dir, {"pairs": [_pair(**change)]})
        == f"{pairs_dir}/pairs.json: pairs[0] (id 'p0'): {message}"
    )


def test_cloud_files(pairs_dir):
    where = f"{pairs_dir}/pairs.json: pairs[0] (id 'p0')"
    assert _error(pairs_dir, {"pairs": [_pair(target="clouds/nope.npy")]}) == (
        f"{where}: 'target' file {pairs_dir}/clouds/nope.npy not found (expected {CLOUD})"
    )
    (pairs_dir / "clouds" / "bad.npy").write_bytes(b"not a numpy file")
    msg = _error(pairs_dir, {"pairs": [_pair(source="clouds/bad.npy")]})
    assert msg.startswith(
        f"{where}: 'source' file {pairs_dir}/clouds/bad.npy cannot be read as a .npy array (ValueError: "
    ) and msg.endswith(f"); expected {CLOUD}")
    np.save(pairs_dir / "clouds" / "flat.npy", np.zeros(10))
    assert _error(pairs_dir, {"pairs": [_pair(source="clouds/flat.npy")]}) == (
        f"{where}: 'source' file {pairs_dir}/clouds/flat.npy holds an array of shape (10,) and type "
        f"float64, expected {CLOUD}"
    )
    assert _error(pairs_dir, {"pairs": [_pair(source="clouds")]}).startswith(
        f"{where}: 'source' file {pairs_dir}/clouds cannot be read as a .npy array (IsADirectoryError: "
    )


def test_score_is_the_benchmarks_metrics_of_a_result():
    from types import SimpleNamespace

    from dipr_ros.core.evaluation import evaluate
    from dipr_ros.sim.samples import simulated_pairs

    sample = simulated_pairs("lidar", 1, seed=3)[0]
    T = sample.T_target_source.copy()
    T[0, 3] += 0.5  # 0.5 m off along x
    m = sample.score(SimpleNamespace(transform=T, success=True, correspondences=None))
    src, tgt = sample.source.astype(np.float64), sample.target.astype(np.float64)
    assert m == evaluate(T, sample.T_target_source, sample.benchmark, src, tgt)  # the same call
    # t_x + 0.5, (t_x + 0.5) - t_x, the norm (square, sum with zeros, sqrt): 4 roundings of <= |t_x| + 0.5
    assert abs(m["rte_m"] - 0.5) <= elementwise_rtol(np.float64, 4) * (abs(T[0, 3]) + 0.5)
