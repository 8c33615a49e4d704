"""dipr_play: publish a rosbag2's messages into ROS 2 with their recorded timing and a /clock.

A stand-in for `ros2 bag play --clock` that needs only rclpy and `rosbags`: the bag (sqlite3 or
mcap, any ROS 2 distro's metadata, or a bare .db3 / .mcap file) is read with `rosbags`, each
message is checked by deserialising it into its rclpy type (looked up from the recorded message
type among the Jazzy message packages of `rclpy_types`; other topics are skipped) and published
as its recorded CDR bytes, at the recorded receive times scaled by --rate.
/clock (rosgraph_msgs/Clock) carries the bag time, so a node with use_sim_time=true runs on it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..app.signals import StopSignals
from ..core.errors import DiprError
from ..io.bag_reader import BagReader
from .rclpy_types import message_class


@dataclass
class PlayOptions:
    """What to play and how (the command-line switches)."""

    bag: Path
    rate: float = 1.0
    topics: list | None = None
    loop: bool = False
    clock: bool = True
    clock_rate: float = 100.0
    delay: float = 0.0
    wait_for_subscribers: float = 0.0
    wait_topics: list | None = None  # topics that need a subscriber (default: the clouds)
    check: bool = True
    large_data_profile: bool = True
    linger: float = 1.0  # s to stay up after the last message (delivery of best-effort samples)
    ros_args: list = field(default_factory=list)


@dataclass
class PlayStats:
    """What a play published."""

    published: dict = field(default_factory=dict)  # topic -> count
    skipped: dict = field(default_factory=dict)  # topic -> count (corrupt messages)
    clock_ticks: int = 0
    loops: int = 0
    max_lag_s: float = 0.0  # worst delay of a publish behind its scheduled wall time
    late: int = 0  # publishes more than 50 ms behind schedule
    wall_s: float = 0.0
    problems: list = field(default_factory=list)
    interrupted: bool = False

    def total(self) -> int:
        return sum(self.published.values())


def use_large_data_profile() -> str | None:
    """With Fast DDS and no profile of the user's: point FASTRTPS_DEFAULT_PROFILES_FILE at a
    profile with a 16 MiB shared-memory segment (Fast DDS drops best-effort messages over about
    512 KiB otherwise, e.g. full 120k-point clouds to register_node's sensor-data subscription).
    Returns the profile path, or None when left alone."""
    if os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE") or os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE"):
        return None
    if os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return None
    from ..ros.harness import large_data_profile

    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = large_data_profile()
    return os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"]


def qos_of(profiles):
    """rclpy QoSProfile of the first recorded offered profile (reliable, volatile, depth 10 when
    the bag recorded none)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    if not profiles:
        return qos
    p = profiles[0]
    rel = {1: ReliabilityPolicy.RELIABLE, 2: ReliabilityPolicy.BEST_EFFORT}.get(
        getattr(p.reliability, "value", 0)
    )
    dur = {1: DurabilityPolicy.TRANSIENT_LOCAL, 2: DurabilityPolicy.VOLATILE}.get(
        getattr(p.durability, "value", 0)
    )
    hist = getattr(p.history, "value", 0)
    if rel is not None:
        qos.reliability = rel
    if dur is not None:
        qos.durability = dur
    if hist == 2:
        qos.history = HistoryPolicy.KEEP_ALL
    elif int(getattr(p, "depth", 0) or 0) > 0:
        qos.depth = int(p.depth)
    return qos


class Player:
    """Publishes a bag once (or in a loop) on an rclpy node of its own context."""

    def __init__(self, opts: PlayOptions, out=print):
        if not opts.rate > 0:
            raise DiprError(f"--rate {opts.rate}: must be > 0")
        if opts.clock_rate <= 0:
            raise DiprError(f"--clock-rate {opts.clock_rate}: must be > 0")
        self.o = opts
        self.print = out
        self.stats = PlayStats()
        self._stop = False
        self._last_clock = None

    def _select(self, reader: BagReader) -> dict:
        topics = list(reader.topics)
        if self.o.topics:
            missing = [t for t in self.o.topics if t not in reader.topics]
            if missing:
                raise DiprError(
                    f"--topics {missing} not in the bag {self.o.bag}. Topics: {reader.topic_table()}"
                )
            topics = [t for t in topics if t in self.o.topics]
        classes = {}
        for t in topics:
            info = reader.topics[t]
            try:
                classes[t] = message_class(info.msgtype)
            except DiprError as exc:
                self.stats.problems.append(f"topic {t} skipped: {exc}")
        if not classes:
            raise DiprError(
                "nothing to publish: no topic of a type installed for rclpy "
                f"({'; '.join(self.stats.problems) or reader.topic_table()})"
            )
        return classes

    def run(self) -> PlayStats:
        import rclpy
        from rclpy.serialization import deserialize_message

        o = self.o
        reader = BagReader(o.bag)
        with reader:
            classes = self._select(reader)
            if o.large_data_profile:
                use_large_data_profile()
            context = rclpy.Context()
            rclpy.init(
                args=["dipr_play"] + (["--ros-args", *o.ros_args] if o.ros_args else []), context=context
            )
            node = None
            try:
                node = rclpy.create_node("dipr_play", context=context)
                pubs = {
                    t: node.create_publisher(cls, t, qos_of(reader.topics[t].qos))
                    for t, cls in classes.items()
                }
                clock_pub = None
                if o.clock:
                    from rclpy.qos import QoSProfile
                    from rosgraph_msgs.msg import Clock

                    clock_pub = node.create_publisher(Clock, "/clock", QoSProfile(depth=10))
                self._clock_pub = clock_pub
                self._node = node
                start_ns = reader.start_ns or 0
                signals = StopSignals(on_first=self._request_stop).install()
                t_start = time.monotonic()
                try:
                    self._wait(pubs, start_ns)
                    t_start = time.monotonic()
                    while not self._stop:
                        self._play_once(reader, pubs, classes, deserialize_message)
                        if not self._stop:
                            self.stats.loops += 1
                        if not o.loop:
                            break
                except KeyboardInterrupt:
                    self._stop = True
                finally:
                    signals.restore()
                self.stats.interrupted = self._stop
                self.stats.wall_s = time.monotonic() - t_start
                self._drain(list(pubs.values()) + ([clock_pub] if clock_pub else []))
                if not self._stop:
                    self._linger()
            finally:
                self.stats.problems[:0] = list(reader.problems)
                if node is not None:
                    node.destroy_node()
                try:
                    rclpy.shutdown(context=context)
                except Exception:  # already shut down
                    pass
        return self.stats

    def _request_stop(self) -> None:
        """SIGINT / SIGTERM: stop the play between two messages (a second one stops at once)."""
        self._stop = True

    def _publish_clock(self, ns: int, count: bool = True) -> None:
        self._last_clock = ns
        if self._clock_pub is None:
            return
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock

        s, n = divmod(int(ns), 1_000_000_000)
        self._clock_pub.publish(Clock(clock=Time(sec=int(s), nanosec=int(n))))
        self.stats.clock_ticks += count

    def _wait(self, pubs: dict, start_ns: int) -> None:
        """--wait-for-subscribers and --delay, publishing the start time on /clock meanwhile."""
        o = self.o
        period = 1.0 / o.clock_rate
        if o.wait_for_subscribers > 0:
            watch = (
                {t: p for t, p in pubs.items() if t in o.wait_topics}
                if o.wait_topics
                else _cloud_publishers(pubs)
            )
            unknown = [t for t in (o.wait_topics or []) if t not in pubs]
            if unknown:
                raise DiprError(f"--wait-topics {unknown} are not played; played: {list(pubs)}")
            deadline = time.monotonic() + o.wait_for_subscribers
            while time.monotonic() < deadline and not self._stop:
                missing = [t for t, p in watch.items() if p.get_subscription_count() == 0]
                if not missing:
                    settle = time.monotonic() + 0.3  # let the subscriber's side match us too
                    while time.monotonic() < settle:
                        self._publish_clock(start_ns)
                        time.sleep(period)
                    break
                self._publish_clock(start_ns)
                time.sleep(period)
            else:
                missing = [t for t, p in watch.items() if p.get_subscription_count() == 0]
                if missing:
                    self.stats.problems.append(
                        f"no subscriber after {o.wait_for_subscribers:.1f} s on {missing}; playing anyway"
                    )
        end = time.monotonic() + o.delay
        while time.monotonic() < end and not self._stop:
            self._publish_clock(start_ns)
            time.sleep(min(period, max(end - time.monotonic(), 0.0)))

    def _play_once(self, reader, pubs, classes, deserialize_message) -> None:
        o = self.o
        period = 1.0 / o.clock_rate
        wall0, bag0 = None, None
        for m in reader.messages(list(pubs)):
            if self._stop:
                return
            if wall0 is None:
                wall0, bag0 = time.monotonic(), m.timestamp
            due = wall0 + (m.timestamp - bag0) / 1e9 / o.rate
            while not self._stop:  # wait for the message's time, ticking /clock
                now = time.monotonic()
                if now >= due:
                    break
                self._publish_clock(bag0 + int((now - wall0) * o.rate * 1e9))
                time.sleep(min(period, due - now))
            if self._stop:
                return
            raw = bytes(m.data)
            if o.check:
                try:
                    deserialize_message(raw, classes[m.topic])
                except Exception as exc:  # whatever the C deserializer says
                    self.stats.skipped[m.topic] = self.stats.skipped.get(m.topic, 0) + 1
                    self.stats.problems.append(
                        f"{m.topic}: message at t={m.timestamp} ns is corrupt, not published ({exc})"
                    )
                    continue
            self._publish_clock(m.timestamp)
            pubs[m.topic].publish(raw)
            lag = time.monotonic() - due
            self.stats.max_lag_s = max(self.stats.max_lag_s, lag)
            self.stats.late += lag > 0.05
            self.stats.published[m.topic] = self.stats.published.get(m.topic, 0) + 1

    def _linger(self) -> None:
        """Stay up --linger seconds, repeating the last /clock: a best-effort sample can still be
        in flight when the last publish returns, and it is lost if the process ends at once."""
        end = time.monotonic() + self.o.linger
        try:
            while time.monotonic() < end and not self._stop:
                if self._last_clock is not None:
                    self._publish_clock(self._last_clock, count=False)
                time.sleep(1.0 / self.o.clock_rate)
        except KeyboardInterrupt:
            pass

    def _drain(self, pubs) -> None:
        """Give reliable subscribers up to 2 s to acknowledge what was published."""
        from rclpy.duration import Duration

        for p in pubs:
            try:
                p.wait_for_all_acked(Duration(seconds=2))
            except Exception:  # best effort
                pass


def _cloud_publishers(pubs: dict) -> dict:
    """The PointCloud2 topics' publishers (what a registration node subscribes), else all: the
    default --wait-for-subscribers set (ground-truth poses and the like often have no subscriber)."""
    clouds = {t: p for t, p in pubs.items() if p.msg_type.__name__ == "PointCloud2"}
    return clouds or pubs


def format_stats(stats: PlayStats, opts: PlayOptions) -> str:
    """The end-of-play report."""
    lines = [
        f"published {stats.total()} messages in {stats.wall_s:.2f} s at rate {opts.rate:g}"
        f"{' (interrupted)' if stats.interrupted else ''}, {stats.loops} pass(es), "
        f"/clock {stats.clock_ticks} ticks"
    ]
    for t, n in stats.published.items():
        lines.append(
            f"  {t}: {n}" + (f" ({stats.skipped[t]} corrupt skipped)" if stats.skipped.get(t) else "")
        )
    lines.append(
        f"timing: max lag {1000 * stats.max_lag_s:.1f} ms behind the recorded schedule, "
        f"{stats.late} message(s) more than 50 ms late"
        + (" (reading / publishing did not keep up at this rate)" if stats.late else "")
    )
    for p in stats.problems[:20]:
        lines.append(f"problem: {p}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dipr_play",
        description=__doc__.split("\n\n")[0].split(": ", 1)[1].strip(),
        epilog="ROS arguments go after --ros-args (e.g. --ros-args -r "
        "__ns:=/replay). Exit status: 0 played, 1 played with "
        "problems, 2 unusable bag / topics, 130 interrupted.",
    )
    p.add_argument("bag", type=Path, help="rosbag2 folder (metadata.yaml) or a .db3 / .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    p.add_argument("--loop", action="store_true", help="play again and again (Ctrl-C stops)")
    p.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    p.add_argument(
        "--clock-rate",
        type=float,
        default=100.0,
        help="/clock ticks per wall second between messages (default 100)",
    )
    p.add_argument("--delay", type=float, default=0.0, help="wait this long (s) before playing")
    p.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="TIMEOUT",
        help="wait up to TIMEOUT s until every PointCloud2 topic (or each "
        "--wait-topics topic) has a subscriber",
    )
    p.add_argument(
        "--wait-topics",
        nargs="+",
        metavar="TOPIC",
        help="the topics --wait-for-subscribers waits for (default: the PointCloud2 "
        "topics, or all played when there are none)",
    )
    p.add_argument(
        "--linger",
        type=float,
        default=1.0,
        help="stay up this long (s) after the last message, repeating the last "
        "/clock, so that best-effort subscribers get it (default 1)",
    )
    p.add_argument("--no-check", action="store_true", help="publish without deserialising each message first")
    p.add_argument(
        "--no-large-data-profile",
        action="store_true",
        help="keep Fast DDS's default 512 KiB shared-memory segment (by default a "
        "16 MiB one is used unless FASTRTPS_DEFAULT_PROFILES_FILE is set)",
    )
    return p


def _split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], [a for a in argv[i + 1 :] if a != "--"]
    return argv, []


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    own, ros_args = _split_ros_args(argv)
    args = build_parser().parse_args(own)
    opts = PlayOptions(
        bag=args.bag,
        rate=args.rate,
        topics=args.topics,
        loop=args.loop,
        clock=not args.no_clock,
        clock_rate=args.clock_rate,
        delay=args.delay,
        wait_for_subscribers=args.wait_for_subscribers,
        wait_topics=args.wait_topics,
        check=not args.no_check,
        large_data_profile=not args.no_large_data_profile,
        linger=args.linger,
        ros_args=ros_args,
    )
    try:
        stats = Player(opts).run()
    except KeyboardInterrupt:
        print("dipr_play: interrupted", file=sys.stderr)
        return 130
    except (DiprError, OSError) as exc:
        print(f"dipr_play: error: {exc}", file=sys.stderr)
        return 2
    print(format_stats(stats, opts))
    if stats.interrupted:
        return 130
    return 1 if stats.problems else 0


if __name__ == "__main__":
    sys.exit(main())
