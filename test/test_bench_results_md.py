"""benchmarks/results_md.py: replacing one section of RESULTS.md and keeping the rest."""

from __future__ import annotations

from results_md import markdown_section, replace_section

PREVIOUS = "# Registration benchmark\n\n## Pair registration\n\nkept as it was\n"


def test_replace_section_is_idempotent():
    section = "## Real-time front-end\n\n### Per-frame time\n\nnew\n"
    once = replace_section(PREVIOUS, "## Real-time front-end", section)
    twice = replace_section(
        once + "\n## Later\n\nafter\n", "## Real-time front-end", section.replace("new", "newer")
    )
    assert once == PREVIOUS + "\n" + section
    assert "newer" in twice and "\nnew\n" not in twice and twice.endswith("## Later\n\nafter\n")
    assert markdown_section(twice, "## Real-time front-end").count("###") == 1
