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
        "sc_ratio": sc,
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
    assert 0.04 < fitted["sc_ratio"] <= 0.07 or 0.5 < fitted["overlap"] <= 0.75
    text = bench.table("kitti", rows, {"sc_ratio": 0.05, "overlap": 0.6, "constraint": 0.05}, fitted)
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


def _scene_row(right, sc_ratio, overlap, scenes, has_gt=True, group="real fragments, a, >= 30 % overlap"):
    return {
        "name": f"{'-'.join(scenes)}{sc_ratio}{overlap}{right}",
        "group": group,
        "right": right,
        "today": True,
        "has_gt": has_gt,
        "scenes": list(scenes),
        "sc_ratio": sc_ratio,
        "overlap": overlap,
        "constraint": 0.3,
        "time_s": 0.2,
    }


def test_counts_tell_wrong_results_from_negatives(bench):
    rows = [
        _scene_row(True, 0.3, 0.5, ("a",)),
        _scene_row(False, 0.2, 0.5, ("a",)),  # a wrong result of a pair that has a transform
        _scene_row(False, 0.2, 0.5, ("a", "b"), has_gt=False),  # no transform exists
        {"name": "x", "group": "g", "refused": "too few points"},
    ]
    c = bench.counts(rows, {"sc_ratio": 0.1})
    assert c == {
        "right": 1,
        "accepted_right": 1,
        "wrong": 1,
        "wrong_accepted": 1,
        "negatives": 1,
        "negatives_accepted": 1,
    }
    assert bench.counts(rows, {"sc_ratio": 0.25})["negatives_accepted"] == 0


def test_held_out_fits_without_the_scene_it_scores(bench):
    # scene b's negatives reach an SC ratio that nothing in simulation or scene a shows: thresholds
    # fitted without b accept them, thresholds fitted with b (on a's fold) do not
    sim = [_scene_row(True, 0.4, 0.6, ()), _scene_row(False, 0.1, 0.6, ())]
    a = [_scene_row(True, 0.38, 0.5, ("a",)), _scene_row(False, 0.15, 0.4, ("a",))]
    b = [_scene_row(True, 0.5, 0.7, ("b",)), _scene_row(False, 0.36, 0.6, ("a", "b"), has_gt=False)]
    folds = {f["scored_on"]: f for f in bench.held_out(sim + a + b, ("sc_ratio", "overlap"))}
    assert set(folds) == {"a", "b", "all real"}
    assert folds["b"]["fitted_on"] == "all but b"
    assert folds["b"]["fit"]["negatives"] == 0 and folds["b"]["test"]["negatives"] == 1
    assert folds["b"]["test"]["negatives_accepted"] == 1  # the fit never saw them
    assert folds["a"]["fit"]["negatives_accepted"] == 0 and folds["a"]["test"]["accepted_right"] == 1
    text = bench.held_out_table(list(folds.values()))
    assert "| all but b | b |" in text and "| simulation | all real |" in text


def test_the_bucket_table_puts_open3d_beside_the_same_pairs(bench):
    rows = [
        _scene_row(True, 0.3, 0.5, ("a",)),
        _scene_row(True, 0.1, 0.5, ("a",)),  # right but rejected by the threshold
        _scene_row(False, 0.3, 0.5, ("a", "b"), False, "unrelated: real fragments of another scene"),
        _scene_row(True, 0.4, 0.5, (), group="simulated room"),  # not in the table
    ]
    o3d = {rows[0]["name"]: {"right": True, "time_s": 3.0}, rows[1]["name"]: {"right": False, "time_s": 5.0}}
    text = bench.bucket_table(rows, {"sc_ratio": 0.2}, o3d)
    assert (
        "| real fragments, a, >= 30 % overlap | 2 | 2 | 50% | 1 | 0 | 50% (2) | 50% | 0.20 | 4.00 |" in text
    )
    assert "| unrelated: real fragments of another scene | 1 | 0 | - | 0 | 1 | - | - | 0.20 | - |" in text
    # Open3D on one of the two: its RR and DIPR's on that pair
    one = bench.bucket_table(rows, {"sc_ratio": 0.2}, {rows[1]["name"]: {"right": True, "time_s": 5.0}})
    assert "| 2 | 2 | 50% | 1 | 0 | 100% (1) | 0% | 0.20 | 5.00 |" in one
    assert bench.bucket_table(rows[3:], {}, {}) == ""


def test_every_nth_of_each_group_keeps_every_group(bench):
    cases = [bench.Case(f"{g}{k}", g, None, None, None) for g in "ab" for k in range(5)]
    picked = [c.name for c in bench.every_nth_of_each_group(cases, 2)]
    assert picked == ["a0", "a2", "a4", "b0", "b2", "b4"]
    assert len(bench.every_nth_of_each_group(cases, 1)) == 10


def test_open3d_is_skipped_with_a_note_where_no_interpreter_has_it(bench, monkeypatch):
    import harness

    monkeypatch.setattr(
        harness, "find_interpreters", lambda needs, notes: notes.append("no open3d") or {"o3d_ransac": None}
    )
    notes = []
    assert bench.open3d_rows([object()], notes, 10.0) == {} and notes == ["no open3d"]
