"""Markdown of the benchmark reports: table cells, tables, and the sections of RESULTS.md."""

from __future__ import annotations


def fmt(v, spec: str = ".2f", none: str = "-") -> str:
    """Number formatting for tables; '-' for missing."""
    return none if v is None else format(v, spec)


def pct(v) -> str:
    """A fraction as a whole percentage; '-' for missing."""
    return "-" if v is None else f"{100 * v:.0f} %"


def md_table(columns: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table (and a blank line after it)."""
    return (
        ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
        + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
        + [""]
    )


def markdown_section(text: str, heading: str) -> str | None:
    """The section of `text` from the line `heading` to the next '## ' heading, or None."""
    lines = text.splitlines()
    if heading not in lines:
        return None
    start = lines.index(heading)
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    return "\n".join(lines[start:end]).rstrip() + "\n"


def replace_section(text: str, heading: str, section: str) -> str:
    """`text` with its `heading` section replaced by `section` (appended when it has none)."""
    old = markdown_section(text, heading)
    if old is None:
        return text.rstrip() + "\n\n" + section.rstrip() + "\n"
    return text.replace(old, section.rstrip() + "\n", 1)
