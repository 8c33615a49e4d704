"""Is the time of an input stream sane? Per-stream checks of header stamps and frame ids, the rule
for scans that are older than the odometry's keyframe, and when a latency is meaningful (ROS-free;
stamps are integer nanoseconds).

Levels are diagnostic_msgs levels (core.diagnostics): a stamp of zero or one that goes backwards
is an ERROR, a repeated stamp, a forward jump larger than `max_gap`, an empty or changed
frame_id a WARN.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..core.diagnostics import ERROR, WARN, Diagnosis

NS = 1_000_000_000
# A stamp more than this behind the clock that receives it is from another clock (a sensor's
# boot time, a bag's recorded time against the wall clock), so no latency is computed from it.
PLAUSIBLE_DELAY_S = 3600.0


def stamp_ns(sec: int, nanosec: int) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time's fields."""
    return int(sec) * NS + int(nanosec)


def ns_text(ns: int) -> str:
    """Exact "sec.nanosec" text of a stamp (the node's diagnostic `stamp` format)."""
    return f"{ns // NS}.{ns % NS:09d}"


@dataclass(frozen=True)
class StampIssue:
    """One problem with an input message's stamp or frame_id."""

    level: int  # WARN or ERROR
    code: str  # zero, backwards, repeated, gap, empty_frame, frame_changed
    text: str


@dataclass
class StreamChecker:
    """Checks each message of one input stream against the previous one.

    `max_gap` (s): a forward jump larger than this is reported; 0 disables that check.
    """

    stream: str  # e.g. "points", "source_points"
    max_gap: float = 1.0
    last_ns: int | None = None  # the last nonzero stamp seen
    last_frame: str | None = None
    counts: dict = field(default_factory=dict)  # code -> how many times seen

    def check(self, ns: int, frame_id: str) -> list[StampIssue]:
        """The problems of the next message (stamp `ns`, `frame_id`); remembers it."""
        issues = self._stamp_issues(ns) + self._frame_issues(frame_id)
        if ns:
            self.last_ns = ns
        self.last_frame = frame_id
        for issue in issues:
            self.counts[issue.code] = self.counts.get(issue.code, 0) + 1
        return issues

    def _stamp_issues(self, ns: int) -> list[StampIssue]:
        where = f"{self.stream}: stamp {ns_text(ns)}"
        if ns == 0:
            return [
                StampIssue(
                    ERROR, "zero", f"{self.stream}: stamp is zero (the publisher does not set header.stamp)"
                )
            ]
        if self.last_ns is None:
            return []
        dt = (ns - self.last_ns) / NS
        if dt < 0:
            return [
                StampIssue(
                    ERROR,
                    "backwards",
                    f"{where} went backwards by {-dt:.3f} s (previous {ns_text(self.last_ns)})",
                )
            ]
        if dt == 0:
            return [StampIssue(WARN, "repeated", f"{where} repeats the previous message's")]
        if self.max_gap > 0 and dt > self.max_gap:
            return [
                StampIssue(
                    WARN,
                    "gap",
                    f"{where} jumped {dt:.3f} s forward (more than max_stamp_gap = {self.max_gap:g} s)",
                )
            ]
        return []

    def _frame_issues(self, frame_id: str) -> list[StampIssue]:
        if not frame_id:
            return [
                StampIssue(
                    WARN,
                    "empty_frame",
                    f"{self.stream}: header.frame_id is empty (the sensor frame is unknown)",
                )
            ]
        if self.last_frame is not None and frame_id != self.last_frame:
            return [
                StampIssue(
                    WARN,
                    "frame_changed",
                    f"{self.stream}: frame_id changed from {self.last_frame!r} to {frame_id!r}",
                )
            ]
        return []

    def reset(self) -> None:
        """Forget the previous message (the counts stay)."""
        self.last_ns, self.last_frame = None, None


def with_issues(diag: Diagnosis, issues: list[StampIssue]) -> Diagnosis:
    """`diag` with the input's problems first in its message and its level raised to theirs."""
    if not issues:
        return diag
    values = dict(diag.values)
    values["input_problems"] = ",".join(i.code for i in issues)
    level = max([diag.level] + [i.level for i in issues])
    return Diagnosis(level, "; ".join([i.text for i in issues] + [diag.message]), values)


# -- consecutive mode: scans against the keyframe --------------------------------------------------
INTEGRATE, SKIP, RESET = "integrate", "skip", "reset"


def keyframe_rule(ns: int, keyframe_ns: int | None, max_gap: float) -> tuple[str, str]:
    """What consecutive mode does with a scan stamped `ns` whose keyframe is stamped `keyframe_ns`
    (None: no keyframe yet): (INTEGRATE | SKIP | RESET, why).

    A scan stamped zero is never integrated, nor one that is not newer than the keyframe (out of
    order or repeated); when the stamp is more than `max_gap` (> 0) older than the keyframe, time
    itself went back (a bag loop, a restarted clock) and the trajectory is reset instead: that
    scan becomes the first keyframe of a new one.
    """
    if ns == 0:
        return SKIP, "stamp is zero: scan not integrated"
    if keyframe_ns is None or ns > keyframe_ns:
        return INTEGRATE, ""
    back = (keyframe_ns - ns) / NS
    if max_gap > 0 and back > max_gap:
        return RESET, (
            f"stamp is {back:.3f} s older than the keyframe's "
            f"({ns_text(keyframe_ns)}), more than max_stamp_gap: time went back, "
            f"odometry reset (this scan starts a new trajectory)"
        )
    what = "repeats" if back == 0 else f"is {back:.3f} s older than"
    return SKIP, (f"stamp {what} the keyframe's ({ns_text(keyframe_ns)}): scan not integrated (out of order)")


# -- latency ---------------------------------------------------------------------------------------
def delay(now_ns: int, ns: int) -> tuple[float | None, str]:
    """(now - stamp in s, '') when that is a meaningful delay, else (None, why not)."""
    if ns == 0:
        return None, "the stamp is zero"
    if now_ns == 0:
        return None, "the node clock is zero (use_sim_time without /clock)"
    d = (now_ns - ns) / NS
    if d < 0:
        return None, f"the stamp is {-d:.3f} s ahead of the node clock"
    if d > PLAUSIBLE_DELAY_S:
        return None, (f"the stamp is {d:.6g} s behind the node clock: it comes from another clock")
    return d, ""
