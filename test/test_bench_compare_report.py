"""benchmarks/compare_report.py: a new RESULTS.md keeps the sections other scripts own."""

from __future__ import annotations

from compare_report import FOREIGN_SECTIONS, foreign_sections
from data_paths import REPO


def test_the_sections_of_other_scripts_in_results_md_are_kept():
    headings = [
        line
        for line in (REPO / "benchmarks" / "RESULTS.md").read_text().splitlines()
        if line.startswith("## ")
    ]
    kept = [line for line in foreign_sections(REPO / "benchmarks" / "RESULTS.md") if line.startswith("## ")]
    assert set(FOREIGN_SECTIONS) <= set(headings)  # the names still match the file's
    assert kept == list(FOREIGN_SECTIONS)
