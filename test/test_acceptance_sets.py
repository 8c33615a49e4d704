"""benchmarks/acceptance_sets.py: the real indoor fragments labelled by scene and overlap bucket."""

from __future__ import annotations

import acceptance_sets as sets
import pytest


def test_fragment_pairs_are_labelled_by_scene_and_bucket():
    assert sets._scenes("redkitchen_01_to_tabletop_00") == ("redkitchen", "tabletop")
    assert [sets.bucket_of(x) for x in (0.31, 0.3, 0.29, 0.05, 0.0)] == [">= 30 %"] * 2 + ["5-30 %"] * 2 + [
        "< 5 %"
    ]
    if not (sets.DATA / sets.FRAGMENTS / "negatives.json").is_file():
        pytest.skip("../shared/data/rgbd_real_fragments is not here")
    cases = sets.fragment_cases()
    negatives = [c for c in cases if c.T is None]
    assert len(negatives) == 40 and len(cases) == 202
    assert all(c.group.startswith("unrelated") for c in negatives)
    assert {c.scenes for c in cases if c.T is not None} == {("redkitchen",), ("tabletop",)}
    assert all(c.overlap >= 0.05 for c in cases if c.T is not None)
