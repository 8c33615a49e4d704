"""benchmarks/bench_acceptance.py: scoring, threshold fitting and the report (on given rows), and a
tiny real run."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location(
        "bench_acceptance", REPO / "benchmarks" / "bench_acceptance.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def _row(right, sc, overlap, today=True, group="g"):
    return {
        "name": f"{group}{sc}",
        "group": group,
        "right": right,
        "today": today,
        "sc_fraction": sc,
        "inlier_ratio": 0.05,
        "overlap": overlap,
        "sc_score": 100 * sc,
        "constraint": 0.3,
    }


def test_score_and_fit(bench):
    rows = [
        _row(True, 0.2, 0.9),
        _row(True, 0.1, 0.8),
        _row(True, 0.07, 0.75),
        _row(False, 0.04, 0.5),
        _row(False, 0.03, 0.8),
        _row(False, 0.09, 0.2),
        _row(False, 0.5, 0.9, today=False),
    ]  # declined today: never a false accept
    today = bench.score(rows, {})
    assert today == {
        "wrong": 4,
        "false_accepts": 3,
        "right": 3,
        "accepted_right": 3,
        "recall": 1.0,
        "precision": 0.5,
    }
    fitted = bench.fit_thresholds(rows)
    s = bench.score(rows, fitted)
    assert s["false_accepts"] == 0 and s["accepted_right"] == 3
    assert 0.04 < fitted["sc_fraction"] <= 0.07 or 0.5 < fitted["overlap"] <= 0.75
    text = bench.table("kitti", rows, {"sc_fraction": 0.05, "inlier_ratio": 0.0, "overlap": 0.6}, fitted)
    assert "| today (inliers, collinearity, rigidity) | 4 | 3 | 3 | 3 | 100.0% | 50.0% |" in text


def test_rows_from_an_earlier_run_and_the_results_section(bench, tmp_path):
    rows = [_row(True, 0.2, 0.9), _row(False, 0.02, 0.3)]
    earlier = tmp_path / "earlier.json"
    earlier.write_text(json.dumps({"presets": {"kitti": {"rows": rows}}}))
    md = tmp_path / "RESULTS.md"
    md.write_text("# Results\n\n## Other\n\nkept\n")
    assert (
        bench.main(
            [
                "--presets",
                "kitti",
                "--rows-from",
                str(earlier),
                "--json",
                str(tmp_path / "a.json"),
                "--results-md",
                str(md),
            ]
        )
        == 0
    )
    report = json.loads((tmp_path / "a.json").read_text())["presets"]["kitti"]
    assert report["with_configured"]["false_accepts"] == 0 and report["today"]["false_accepts"] == 1
    text = md.read_text()
    assert "## Other\n\nkept" in text and "## Acceptance of results (bench_acceptance.py)" in text
    bench._update_results(md, "again", "2026-01-01")  # replaces the section, keeps the rest
    assert md.read_text().count("## Acceptance of results") == 1 and "again" in md.read_text()
