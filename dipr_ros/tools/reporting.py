"""Small output helpers shared by the command-line tools and benchmarks."""

from __future__ import annotations

import json
from pathlib import Path


def write_json(path: str | Path, data, announce: bool = True) -> Path:
    """Write `data` as indented JSON (creating parent folders) and say where."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1))
    if announce:
        print(f"wrote {path}")
    return path
