"""dipr_ros.io.stamps: per-stream stamp / frame checks, the keyframe rule, meaningful delays."""

from __future__ import annotations

import pytest

from dipr_ros.core.diagnostics import ERROR, OK, WARN, Diagnosis
from dipr_ros.io.stamps import (
    INTEGRATE,
    NS,
    RESET,
    SKIP,
    StreamChecker,
    delay,
    keyframe_rule,
    ns_text,
    stamp_ns,
    with_issues,
)

T0 = stamp_ns(1_700_000_000, 250_000_000)


def _codes(issues):
    return [(i.level, i.code) for i in issues]


def test_stamp_text_round_trip():
    assert stamp_ns(3, 7) == 3 * NS + 7
    assert ns_text(stamp_ns(12, 5)) == "12.000000005"


def test_a_steady_stream_has_no_issues():
    c = StreamChecker("points", max_gap=1.0)
    assert [c.check(T0 + k * NS // 10, "velodyne") for k in range(5)] == [[]] * 5
    assert c.counts == {}


@pytest.mark.parametrize(
    "second,expected,words",
    [
        (T0 - NS // 2, [(ERROR, "backwards")], "went backwards by 0.500 s"),
        (T0, [(WARN, "repeated")], "repeats the previous"),
        (T0 + 3 * NS, [(WARN, "gap")], "jumped 3.000 s forward (more than max_stamp_gap = 1 s)"),
        (0, [(ERROR, "zero")], "stamp is zero"),
    ],
)
def test_stamp_problems_are_named(second, expected, words):
    c = StreamChecker("points", max_gap=1.0)
    assert c.check(T0, "velodyne") == []
    issues = c.check(second, "velodyne")
    assert _codes(issues) == expected
    assert words in issues[0].text and issues[0].text.startswith("points: ")
    assert c.counts == {expected[0][1]: 1}


def test_gap_check_off_with_zero_and_zero_stamps_do_not_become_the_reference():
    c = StreamChecker("source_points", max_gap=0.0)
    c.check(T0, "lidar")
    assert c.check(T0 + 3600 * NS, "lidar") == []  # no gap check
    assert _codes(c.check(0, "lidar")) == [(ERROR, "zero")]
    assert c.check(T0 + 3600 * NS + 1, "lidar") == []  # compared with the last nonzero stamp


def test_frame_problems():
    c = StreamChecker("points")
    assert _codes(c.check(T0, "")) == [(WARN, "empty_frame")]
    c.reset()
    c.check(T0, "velodyne")
    issues = c.check(T0 + NS // 10, "os_sensor")
    assert _codes(issues) == [(WARN, "frame_changed")]
    assert "from 'velodyne' to 'os_sensor'" in issues[0].text
    c.reset()
    assert c.check(T0 - NS, "os_sensor") == []  # reset: no previous message to compare with


def test_with_issues_raises_the_level_and_names_the_problems_first():
    c = StreamChecker("points")
    c.check(T0, "velodyne")
    issues = c.check(T0 - NS, "other")
    diag = with_issues(Diagnosis(OK, "registered, exit stage global", {"inliers": "80"}), issues)
    assert diag.level == ERROR
    assert diag.message.startswith("points: stamp ") and diag.message.endswith("exit stage global")
    assert "frame_id changed" in diag.message
    assert diag.values == {"inliers": "80", "input_problems": "backwards,frame_changed"}
    same = Diagnosis(WARN, "few inliers", {})
    assert with_issues(same, []) is same


@pytest.mark.parametrize(
    "stamp,keyframe,verdict,words",
    [
        (T0, None, INTEGRATE, ""),
        (T0 + 1, T0, INTEGRATE, ""),
        (T0, T0, SKIP, "repeats the keyframe's"),
        (T0 - NS // 4, T0, SKIP, "0.250 s older than the keyframe's"),
        (T0 - 5 * NS, T0, RESET, "time went back, odometry reset"),
        (0, None, SKIP, "stamp is zero"),
        (0, T0, SKIP, "stamp is zero"),
    ],
)
def test_keyframe_rule(stamp, keyframe, verdict, words):
    got, why = keyframe_rule(stamp, keyframe, max_gap=1.0)
    assert got == verdict and words in why


def test_keyframe_rule_never_resets_without_a_gap():
    assert keyframe_rule(T0 - 3600 * NS, T0, max_gap=0.0)[0] == SKIP


@pytest.mark.parametrize(
    "now,stamp,value,words",
    [
        (T0 + NS // 5, T0, 0.2, ""),
        (T0, T0, 0.0, ""),
        (T0, 0, None, "the stamp is zero"),
        (0, T0, None, "node clock is zero"),
        (T0, T0 + 3 * NS, None, "3.000 s ahead of the node clock"),
        (T0, 1000 * NS, None, "comes from another clock"),
    ],
)
def test_delay_is_reported_only_when_meaningful(now, stamp, value, words):
    d, why = delay(now, stamp)
    assert (d is None) == (value is None)
    if value is not None:
        assert d == value and why == ""  # ns / NS: Python's int / int is correctly rounded
    else:
        assert words in why
