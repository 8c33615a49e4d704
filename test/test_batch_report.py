"""dipr_batch's merged report (dipr_ros.tools.batch.report) and progress lines
(dipr_ros.tools.batch.progress), from records made up here."""

from __future__ import annotations

import io
import json

from dipr_ros.tools.batch.inputs import BAG, PAIRS, Input
from dipr_ros.tools.batch.plan import InputPlan
from dipr_ros.tools.batch.progress import BatchProgress
from dipr_ros.tools.batch.report import build_report, input_entry, markdown, write_report

BAG_RECORD = {
    "status": "complete",
    "error": "",
    "scans": 22,
    "pairs": 21,
    "registered": 21,
    "failures": 0,
    "rr": 1.0,
    "gt_pairs": 21,
    "ate_rmse_m": 0.031,
    "rpe_trans_rmse_m": 0.013,
    "rpe_rot_rmse_deg": 0.05,
    "wall_s": 3.5,
}
SET_RECORD = {
    "status": "complete",
    "error": "",
    "pairs": 10,
    "registered": 5,
    "failures": 5,
    "rr": 0.5,
    "gt_pairs": 10,
}


def _plan(name, kind, tasks=1, error=""):
    return InputPlan(
        Input(kind if not error else "", f"/data/{name}", name, error), name, [object()] * tasks, error
    )


def _entries():
    return [
        input_entry(_plan("drive1", BAG), BAG_RECORD, tries=2, resumed=False, wall_s=3.5),
        input_entry(_plan("set", PAIRS, tasks=3), SET_RECORD, tries=3, resumed=True, wall_s=7.0),
        input_entry(
            _plan("broken", BAG), {"status": "failed", "error": "bag not found: /data/broken"}, 1, False, 0.2
        ),
        input_entry(_plan("typo", "", tasks=0, error="/data/typo: not found"), None, 0, False, 0.0),
    ]


def test_entries_and_totals():
    drive, pairs, broken, typo = entries = _entries()
    assert (drive["status"], drive["out"], drive["tries"], drive["ate_rmse_m"]) == (
        "complete",
        "drive1",
        2,
        0.031,
    )
    assert (broken["status"], broken["out"], broken["error"]) == (
        "failed",
        None,
        "bag not found: /data/broken",
    )
    assert (typo["status"], typo["kind"], typo["error"]) == ("failed", "-", "/data/typo: not found")
    t = build_report(entries, wall_s=5.0, info={"engine": "inline"})["totals"]
    assert (t["inputs"], t["complete"], t["failed"], t["resumed"]) == (4, 2, 2, 1)
    assert (t["scans"], t["pairs"], t["registered"], t["failures"]) == (22, 31, 26, 5)
    assert t["rr"] == (21 * 1.0 + 10 * 0.5) / 31  # pooled over the pairs with ground truth
    assert t["retries"] == 1  # drive1 ran twice; resumed inputs did not run
    assert t["task_s"] == 3.5 + 0.2 and t["parallelism"] == (3.5 + 0.2) / 5.0
    pending = input_entry(_plan("later", BAG), None, 0, False, 0.0)
    assert pending["status"] == "not run"


def test_markdown_and_files(tmp_path):
    report = build_report(_entries(), wall_s=5.0, info={"engine": "inline"})
    md = markdown(report)
    lines = md.splitlines()
    assert lines[0].startswith(
        "| input | kind | status | scans | pairs | RR | RPE m / deg | ATE m | time s |"
    )
    assert (
        lines[2] == "| `drive1` | bag | complete | 22 | 21 | 100.0 % | 0.013 / 0.050 | 0.031 | 3.5 | 0 | 2 |"
    )
    assert lines[3] == "| `set` | pairs | complete (resumed) | - | 10 | 50.0 % | - | - | 7.0 | 5 | 3 |"
    assert lines[6].startswith("| **total** | | 2 complete, 2 failed (1 resumed) | 22 | 31 | 83.9 % |")
    assert "- `broken` (broken): bag not found: /data/broken" in lines
    assert "- `typo` (typo): /data/typo: not found" in lines
    write_report(tmp_path, report)
    assert json.loads((tmp_path / "report.json").read_text())["totals"]["inputs"] == 4
    assert (tmp_path / "report.md").read_text() == md


def test_progress_counts_and_eta():
    out = io.StringIO()
    p = BatchProgress({"a": 1, "b": 2, "c": 1, "bad": 0}, stream=out)
    p.skip("bad", failed=True)
    p.skip("c")  # complete from an earlier run
    for w in (100, 100, 200):
        p.add_weight(w)
    assert p.counts() == {"done": 1, "running": 0, "failed": 1, "pending": 2, "inputs": 4}
    assert p.eta_s() is None
    p.started("a")
    p.started("b")
    assert p.counts()["running"] == 2
    p.finished("a", 100, failed=False, note="a: complete")
    assert p.counts() == {"done": 2, "running": 1, "failed": 1, "pending": 0, "inputs": 4}
    assert p.eta_s() > 0  # 300 of 400 bytes of work left
    p.started("b")
    p.finished("b", 100, failed=True)
    p.finished("b", 200, failed=False)
    assert p.counts() == {"done": 2, "running": 0, "failed": 2, "pending": 0, "inputs": 4}
    assert p.eta_s() == 0.0
    lines = out.getvalue().splitlines()
    assert len(lines) == 3 and lines[0].startswith(
        "dipr_batch: 2/4 inputs done, 1 running, 1 failed, 0 pending"
    )
    assert lines[0].endswith("[a: complete]") and "ETA" in lines[0]
    quiet = BatchProgress({"a": 1}, stream=out, enabled=False)
    quiet.say("x")
    assert len(out.getvalue().splitlines()) == 3
