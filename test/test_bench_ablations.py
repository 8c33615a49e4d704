"""benchmarks/ablations.py: the ablation variants and groups."""

from __future__ import annotations

import pytest

from ablations import ABLATION_GROUPS, ablation_groups, ablation_variants


def test_ablation_variants_groups():
    v = ablation_variants({})
    assert {
        "default",
        "iter0",
        "iter4_cls_off",
        "iter4_cls_on",
        "classifier_off",
        "nodes_dbscan",
        "nodes_random",
        "nodes_average",
    } <= set(v)
    assert v["nodes_random"]["overrides"] == {"refined_nodes.method": "random", "classifier.enabled": False}
    only = ablation_variants({}, ["refined_nodes"])
    assert set(only) == {"default", "nodes_dbscan", "nodes_random", "nodes_average"}
    assert ablation_groups("none") == [] and ablation_groups("all") == list(ABLATION_GROUPS)
    with pytest.raises(SystemExit):
        ablation_groups("iterations,bogus")
