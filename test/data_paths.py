"""Where the real dev data lives (../shared/data beside the repo, or $DIPR_SHARED_DATA)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_root() -> Path:
    """The folder holding the real datasets."""
    return Path(os.environ.get("DIPR_SHARED_DATA", REPO.parent / "shared" / "data"))


def shared_dataset(name: str) -> Path:
    """pairs.json of dataset `name`, or skip the test cleanly when the data is absent."""
    path = shared_data_root() / name / "pairs.json"
    if not path.is_file():
        pytest.skip(f"real data not available: {path} (set DIPR_SHARED_DATA)")
    return path
