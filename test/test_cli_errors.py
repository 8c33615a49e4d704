"""Every CLI on a malformed input file or an output it cannot write: one line on stderr naming
the file, what is wrong and what is expected or kept, exit 2, no traceback."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dipr_ros.tools import demo
from dipr_ros.tools import eval as dipr_eval


@pytest.fixture
def pairs_json(tmp_path):
    (tmp_path / "c").mkdir()
    cloud = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    np.save(tmp_path / "c" / "s.npy", cloud)
    path = tmp_path / "pairs.json"
    path.write_text(
        json.dumps(
            {
                "pairs": [
                    {
                        "id": "p0",
                        "source": "c/s.npy",
                        "target": "c/t.npy",
                        "T_target_source": np.eye(4).tolist(),
                        "benchmark": "KITTI",
                    }
                ]
            }
        )
    )
    return path


def _eval(argv, capsys):
    rc = dipr_eval.main([str(a) for a in argv])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    return rc, cap.out, cap.err


def test_dipr_eval_pairs_file_that_is_a_list(tmp_path, capsys):
    (tmp_path / "pairs.json").write_text("[]")
    assert _eval([tmp_path / "pairs.json"], capsys) == (
        2,
        "",
        f"dipr_eval: error: {tmp_path}/pairs.json: expected a JSON object with a 'pairs' "
        f"list at the top level, got a list\n",
    )


def test_dipr_eval_missing_cloud_file(pairs_json, capsys):
    root = pairs_json.parent
    assert _eval([pairs_json], capsys) == (
        2,
        "",
        f"dipr_eval: error: {pairs_json}: pairs[0] (id 'p0'): 'target' file "
        f"{root}/c/t.npy not found (expected an (N, 3) array of numbers in a .npy file)\n",
    )


@pytest.mark.slow
def test_dipr_eval_json_that_cannot_be_written(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    rc, out, err = _eval(
        ["sim:lidar:1:0", "--max-iterations", "0", "--json", tmp_path / "file" / "r.json"], capsys
    )
    assert rc == 2 and "sim_lidar_s0" in out  # the table was printed before
    assert err == f"dipr_eval: error: {tmp_path}/file: exists and is not a folder\n"


@pytest.mark.slow
def test_dipr_demo_json_that_cannot_be_written(tmp_path, capsys):
    target = tmp_path / "report.json"
    target.mkdir()
    assert demo.main(["--scans", "2", "--max-iterations", "0", "--json", str(target)]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"dipr_demo: error: {target}: cannot write (Is a directory); its previous content is kept\n"
    )
