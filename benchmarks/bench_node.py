"""register_node over loopback DDS: publish-to-pose latency for KITTI-size pairs, then a soak that
samples the node's CPU and memory.

Usage: .venv/bin/python benchmarks/bench_node.py [--duration 600] [--rate 10] [--repeat 10]
       [--data ../shared/data] [--json benchmarks/results/node_DATE.json]

1. latency: a node in pair mode (pair_policy stamp) gets the real KITTI 00 0<-1 pair (124k
   points each; a simulated HDL-64 pair when the data is absent) `--repeat` times, one pair at a
   time: target and source with a fresh stamp, then wait for the pose. Reported: publish -> pose
   received (client clock), the node's stamp -> publish latency and its processing time.
2. soak: a node in pair mode with pair_policy latest_target gets the target once and the source
   at `--rate` Hz (10 = the HDL-64's rate; 0 = closed loop, next source when the previous pose
   arrives) for `--duration` s. Sampled every second from /proc: the node process's CPU (100 % =
   one core) and resident memory. Reported: CPU mean / p90, RSS at start / end / max, throughput,
   queue drops, latency.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import signal
import sys
import time
from pathlib import Path

import numpy as np

from dipr_ros.core.geometry import relative_rotation_error, relative_translation_error
from dipr_ros.io.reporting import write_json
from dipr_ros.ros.harness import (
    NodeProcess,
    RegistrationClient,
    pose_matrix,
    process_usage,
    setup_ros_environ,
    unique_namespace,
)
from dipr_ros.ros.messages import stamp_key

ROOT = Path(__file__).resolve().parents[1]


def load_pair(data_root: Path):
    """(source, target, T_target_source, label) of the KITTI pair, else a simulated one."""
    path = data_root / "lidar_kitti00_f0_f1" / "pairs.json"
    if path.is_file():
        from dipr_ros.io.pairs import read_pairs

        s = read_pairs(path)[0]
        return s.source, s.target, s.T_target_source, "KITTI 00 0<-1 (real)"
    from dipr_ros.sim import lidar_pair

    p = lidar_pair(0, baseline=(0.8, 1.2), max_yaw_deg=2.0)
    return p["source"], p["target"], p["T_target_source"], "simulated HDL-64 pair (no KITTI data)"


def _pct(a, q):
    return float(np.percentile(a, q)) if len(a) else float("nan")


def bench_latency(src, tgt, T_gt, repeat: int, timeout: float) -> dict:
    ns = unique_namespace("bench_lat")
    node = NodeProcess(ns, {"mode": "pair", "pair_policy": "stamp"}).start()
    c = RegistrationClient(ns)
    rows = []
    try:
        if not c.wait_connected(("source_points", "target_points"), timeout, node=node):
            raise RuntimeError(f"node did not connect:\n{node.output()}")
        for i in range(repeat + 1):  # the first is a warm-up, not counted
            st = c.now()
            key = stamp_key(st)
            msgs = [
                ("target_points", c.cloud(tgt, "velodyne_t", st)),
                ("source_points", c.cloud(src, "velodyne_s", st)),
            ]
            t0 = time.monotonic()
            got = c.send_until_processed(msgs, timeout, key=key) if i == 0 else None
            if i > 0:
                for topic, msg in msgs:
                    c.publish(msg, topic)
                got = c.wait_diag(key, timeout)
            if got is None or not c.wait_until(lambda key=key: key in c.pose_by_stamp, 10.0):
                rows.append({"i": i, "error": "no pose"})
                continue
            t_pose = c.pose_by_stamp[key][0]
            v = got[2]
            T = pose_matrix(c.pose_by_stamp[key][1])
            if i > 0:
                rows.append(
                    {
                        "i": i,
                        "publish_to_pose_s": t_pose - t0,
                        "node_latency_s": float(v["latency_s"]),
                        "processing_s": float(v["processing_s"]),
                        "pipeline_s": float(v["time.total_s"]),
                        "decode_s": float(v["decode_s"]),
                        "exit_stage": v["exit_stage"],
                        "rre_deg": relative_rotation_error(T, T_gt),
                        "rte_m": relative_translation_error(T, T_gt),
                    }
                )
    finally:
        c.close()
        rc = node.stop(signal.SIGINT)
    ok = [r for r in rows if "error" not in r]
    summary = {
        k: {
            "median": float(np.median([r[k] for r in ok])) if ok else None,
            "p90": _pct([r[k] for r in ok], 90),
            "max": max((r[k] for r in ok), default=None),
        }
        for k in ("publish_to_pose_s", "node_latency_s", "processing_s", "pipeline_s", "decode_s")
    }
    summary.update(
        {
            "pairs": len(ok),
            "failures": len(rows) - len(ok),
            "node_exit_code": rc,
            "exit_stages": sorted({r["exit_stage"] for r in ok}),
            "max_rre_deg": max((r["rre_deg"] for r in ok), default=None),
            "max_rte_m": max((r["rte_m"] for r in ok), default=None),
        }
    )
    return {"rows": rows, "summary": summary}


def bench_soak(src, tgt, duration: float, rate: float, timeout: float) -> dict:
    ns = unique_namespace("bench_soak")
    node = NodeProcess(ns, {"mode": "pair", "pair_policy": "latest_target"}).start()
    c = RegistrationClient(ns)
    samples = []
    try:
        if not c.wait_connected(("source_points", "target_points"), timeout, node=node):
            raise RuntimeError(f"node did not connect:\n{node.output()}")
        st = c.now()
        tgt_msg = c.cloud(tgt, "map", st)
        if (
            c.send_until_processed(
                [("target_points", tgt_msg), ("source_points", c.cloud(src, "velodyne", st))], timeout
            )
            is None
        ):
            raise RuntimeError(f"no answer from the node:\n{node.output()}")
        n0 = len(c.diagnostics)
        t0 = time.monotonic()
        u0 = process_usage(node.pid)
        last_u, last_t = u0, t0
        next_sample, next_pub, sent = t0 + 1.0, t0, 0
        waiting_for = None
        while True:
            now = time.monotonic()
            if now - t0 >= duration:
                break
            if rate > 0:
                if now >= next_pub:
                    c.publish_points(src, "source_points", "velodyne")
                    sent += 1
                    next_pub += 1.0 / rate
            elif waiting_for is None or waiting_for in c.diag_by_stamp:
                waiting_for = c.publish_points(src, "source_points", "velodyne")
                sent += 1
            if now >= next_sample:
                u = process_usage(node.pid)
                samples.append(
                    {
                        "t_s": now - t0,
                        "cpu_pct": 100.0 * (u["cpu_s"] - last_u["cpu_s"]) / (now - last_t),
                        "rss_mib": u["rss_bytes"] / 2**20,
                        "loadavg_1min": os.getloadavg()[0],
                    }
                )
                last_u, last_t = u, now
                next_sample += 1.0
            wake = min(next_sample, next_pub if rate > 0 else now + 0.005)
            time.sleep(max(0.0, min(wake - time.monotonic(), 0.05)))
        t1 = time.monotonic()
        u1 = process_usage(node.pid)
        c.wait_until(lambda: time.monotonic() - c.diagnostics[-1][0] > 5.0, 60.0)
    finally:
        c.close()
        rc = node.stop(signal.SIGINT)
    recs = c.diagnostics[n0:]
    lat = [float(r[2]["latency_s"]) for r in recs]
    proc = [float(r[2]["processing_s"]) for r in recs]
    last = recs[-1][2] if recs else {}
    cpu = [s["cpu_pct"] for s in samples]
    rss = [s["rss_mib"] for s in samples]
    summary = {
        "duration_s": t1 - t0,
        "rate_hz": rate,
        "sent": sent,
        "processed": len(recs),
        "throughput_hz": len(recs) / (t1 - t0),
        "queue_drops": int(last.get("queue_drops", 0)),
        "errors": sum(1 for r in recs if r[1].level[0] == 2),
        "cpu_pct_mean": 100.0 * (u1["cpu_s"] - u0["cpu_s"]) / (t1 - t0),
        "cpu_pct_p90": _pct(cpu, 90),
        "rss_mib_start": rss[0] if rss else None,
        "rss_mib_end": rss[-1] if rss else None,
        "rss_mib_max": max(rss, default=None),
        "latency_s_median": float(np.median(lat)) if lat else None,
        "latency_s_p90": _pct(lat, 90),
        "latency_s_max": max(lat, default=None),
        "processing_s_median": float(np.median(proc)) if proc else None,
        "loadavg_1min_mean": float(np.mean([x["loadavg_1min"] for x in samples])) if samples else None,
        "node_exit_code": rc,
    }
    return {"samples": samples, "summary": summary}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("--duration", type=float, default=600.0, help="soak seconds (default 600)")
    p.add_argument("--rate", type=float, default=10.0, help="soak input Hz (0: closed loop)")
    p.add_argument("--repeat", type=int, default=10, help="pairs in the latency phase")
    p.add_argument(
        "--data", type=Path, default=Path(os.environ.get("DIPR_SHARED_DATA", ROOT.parent / "shared" / "data"))
    )
    p.add_argument("--timeout", type=float, default=60.0)
    p.add_argument(
        "--json", type=Path, default=ROOT / "benchmarks" / "results" / f"node_{datetime.date.today()}.json"
    )
    args = p.parse_args(argv)
    import rclpy

    env = setup_ros_environ()
    rclpy.init()
    src, tgt, T_gt, label = load_pair(args.data)
    load0 = os.getloadavg()
    print(
        f"pair: {label}, {len(src)} / {len(tgt)} points; ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']}; "
        f"load average {load0[0]:.2f} on {os.cpu_count()} CPUs (other processes slow the node)"
    )
    try:
        lat = bench_latency(src, tgt, T_gt, args.repeat, args.timeout)
        s = lat["summary"]
        print(
            f"\nlatency, {s['pairs']} pairs one at a time (pair mode, stamp), exit stages "
            f"{s['exit_stages']}, max RRE {s['max_rre_deg']:.3f} deg, max RTE "
            f"{s['max_rte_m']:.3f} m"
        )
        print(f"{'':28s} {'median':>8s} {'p90':>8s} {'max':>8s}")
        for k, name in (
            ("publish_to_pose_s", "publish -> pose received s"),
            ("node_latency_s", "stamp -> pose published s"),
            ("processing_s", "node processing s"),
            ("pipeline_s", "pipeline total s"),
            ("decode_s", "decode s"),
        ):
            print(f"{name:28s} {s[k]['median']:8.3f} {s[k]['p90']:8.3f} {s[k]['max']:8.3f}")
        soak = bench_soak(src, tgt, args.duration, args.rate, args.timeout)
        k = soak["summary"]
        print(
            f"\nsoak {k['duration_s']:.0f} s, source at "
            f"{'closed loop' if args.rate <= 0 else f'{args.rate:g} Hz'} against a latest "
            f"target: sent {k['sent']}, processed {k['processed']} "
            f"({k['throughput_hz']:.2f} Hz), queue drops {k['queue_drops']}, errors {k['errors']}"
        )
        print(f"{'node CPU % (100 = 1 core)':28s} mean {k['cpu_pct_mean']:6.1f}  p90 {k['cpu_pct_p90']:6.1f}")
        print(
            f"{'node RSS MiB':28s} start {k['rss_mib_start']:.0f}  end {k['rss_mib_end']:.0f}  "
            f"max {k['rss_mib_max']:.0f}"
        )
        print(
            f"{'latency s':28s} median {k['latency_s_median']:.3f}  p90 {k['latency_s_p90']:.3f}"
            f"  max {k['latency_s_max']:.3f} (processing median {k['processing_s_median']:.3f})"
        )
        print(f"{'load average (1 min)':28s} mean {k['loadavg_1min_mean']:.2f} during the soak")
    finally:
        rclpy.try_shutdown()
    write_json(
        args.json,
        {
            "date": str(datetime.date.today()),
            "pair": label,
            "points": [len(src), len(tgt)],
            "machine": {
                "cpu_count": os.cpu_count(),
                "platform": platform.platform(),
                "loadavg_at_start": load0,
                "loadavg_at_end": os.getloadavg(),
            },
            "args": {k: str(v) for k, v in vars(args).items()},
            "latency": lat,
            "soak": soak,
        },
    )
    ok = (
        lat["summary"]["failures"] == 0
        and lat["summary"]["node_exit_code"] == 0
        and soak["summary"]["node_exit_code"] == 0
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
