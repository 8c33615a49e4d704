"""PairMatcher: approximate-time pairing and latest-target policy."""

import pytest

from dipr_ros.io.sync import PairMatcher


def test_stamp_policy_pairs_nearest_within_slop():
    m = PairMatcher(slop=0.05)
    assert m.add_target(10.00, "t0") == []
    assert m.add_target(10.10, "t1") == []
    pairs = m.add_source(10.09, "s1")
    assert [(p.source, p.target) for p in pairs] == [("s1", "t1")]
    assert m.add_source(10.50, "s_late") == []  # nothing within 50 ms
    pairs = m.add_target(10.53, "t2")
    assert [(p.source, p.target, p.target_stamp) for p in pairs] == [("s_late", "t2", 10.53)]
    assert len(m.targets) == 1 and m.targets[0][1] == "t0"  # t0 still waiting


def test_stamp_policy_buffers_are_bounded_and_drops_counted():
    m = PairMatcher(slop=0.01, max_buffer=3)
    for i in range(7):
        m.add_source(float(i), i)
    assert len(m.sources) == 3 and m.dropped == 4
    assert [s for s, _ in m.sources] == [4.0, 5.0, 6.0]


def test_latest_target_policy():
    m = PairMatcher(policy="latest_target")
    assert m.add_source(1.0, "s0") == []  # waits for a target
    pairs = m.add_target(0.5, "map0")
    assert [(p.source, p.target) for p in pairs] == [("s0", "map0")]
    assert [(p.source, p.target) for p in m.add_source(2.0, "s1")] == [("s1", "map0")]
    m.add_target(3.0, "map1")
    assert [(p.source, p.target) for p in m.add_source(2.5, "s2")] == [("s2", "map1")]


@pytest.mark.parametrize("kwargs", [{"policy": "nearest"}, {"slop": -1.0}, {"max_buffer": 0}])
def test_invalid_parameters(kwargs):
    with pytest.raises(ValueError):
        PairMatcher(**kwargs)
