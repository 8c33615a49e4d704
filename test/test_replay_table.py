"""dipr_ros.tools.replay.table: the stage-time line says what each figure is."""

from __future__ import annotations

from dipr_ros.tools.replay.table import stage_time_line


def _st(n, median, mx=None):
    return {"n": n, "median": median, "max": median if mx is None else mx}


def test_prepared_clouds_and_stages_on_different_frames_are_named():
    st = {
        "pyramid": _st(21, 0.0),
        "features": _st(21, 0.0),
        "global": _st(1, 0.278),
        "total": _st(21, 0.080),
        "prior": _st(20, 0.070),
    }
    assert stage_time_line(st, 21) == (
        "time per registration s (median of 21): 0.080; by stage, median over the registrations that "
        "ran it: global 0.278 (1 of 21), prior 0.070 (20 of 21); clouds prepared before the "
        "registration (pyramid, features: not in these times)"
    )


def test_preparation_inside_the_registration_is_timed():
    st = {"pyramid": _st(3, 0.01), "features": _st(3, 0.02), "global": _st(3, 0.1), "total": _st(3, 0.13)}
    line = stage_time_line(st, 3)
    assert line.endswith("global 0.100 (3 of 3); pyramid 0.010; features 0.020")
    assert stage_time_line({"total": {"n": 0}}, 0) == ""
