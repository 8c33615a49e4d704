"""The live demo (`make run`): a simulated HDL-64 drive published to register_node over DDS.

Starts register_node (a subprocess running the installed console script, or in-process with
--in-process), publishes the scans of a simulated drive on `points` at the drive's rate with
real stamps and a frame_id, waits for each scan's pose and diagnostic, and prints per scan the
pose error against ground truth, the exit stage and the latency; then a summary. Exit code 0 when
every scan got a pose and the node shut down cleanly.

    python -m dipr_ros.ros.live_demo [--scans 12] [--seed 0] [--rate 2] [--speed 10] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from ..core.geometry import inverse_transform, relative_rotation_error, relative_translation_error


def _start_in_process(namespace: str, params: dict):
    """register_node in this process, spun by its own executor thread."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from .register_node import RegisterNode

    node = RegisterNode(
        namespace=namespace, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
    )
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def spin():
        try:
            executor.spin()
        except ExternalShutdownException:  # rclpy.shutdown() at the end of the demo
            pass

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    return node, executor, thread


def run(args, out=print) -> dict:
    import rclpy

    from ..sim import lidar_drive
    from .harness import NodeProcess, RegistrationClient, pose_matrix, setup_ros_environ, unique_namespace

    env = setup_ros_environ()
    t0 = time.perf_counter()
    drive = lidar_drive(seed=args.seed, num_scans=args.scans, speed_mps=args.speed, rate_hz=args.rate)
    scans, gt = drive["scans"], drive["poses"]
    out(
        f"simulated {len(scans)} HDL-64 scans (seed {args.seed}, {args.speed:.0f} m/s, "
        f"{args.rate:g} Hz, {np.mean([len(s) for s in scans]):.0f} points per scan) in "
        f"{time.perf_counter() - t0:.1f} s"
    )
    namespace = unique_namespace("dipr_demo")
    params = {
        "mode": "consecutive",
        "preset": args.preset,
        "keyframe_policy": args.keyframe_policy,
    }
    node_proc = inproc = None
    if args.in_process:
        rclpy.init()
        inproc = _start_in_process(namespace, params)
        where = "in-process"
    else:
        node_proc = NodeProcess(namespace, params).start()
        rclpy.init()
        where = f"subprocess pid {node_proc.pid}: {' '.join(node_proc.cmd[:1])}"
    out(
        f"register_node {namespace}/register_node ({where}), ROS_DOMAIN_ID "
        f"{env['ROS_DOMAIN_ID']}, discovery {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}"
    )
    client = RegistrationClient(namespace)
    rows, node_rc = [], None
    try:
        t = time.perf_counter()
        if not client.wait_connected(("points",), timeout=args.timeout, node=node_proc):
            raise RuntimeError(
                "register_node did not come up within "
                f"{args.timeout:.0f} s" + (f":\n{node_proc.output()}" if node_proc else "")
            )
        out(
            f"connected over DDS in {time.perf_counter() - t:.1f} s; publishing on "
            f"{namespace}/points (frame velodyne)\n"
        )
        out(
            f"{'scan':>4s} {'dist m':>7s} {'err m':>6s} {'err deg':>7s} {'step m':>6s} "
            f"{'exit':>8s} {'SC':>6s} {'inliers':>7s} {'proc s':>6s} {'latency s':>9s} "
            f"{'round trip s':>12s}"
        )
        period = 1.0 / args.rate
        start = time.monotonic()
        prev_est = None
        for k, pts in enumerate(scans):
            delay = start + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            msg = client.cloud(pts, "velodyne", intensity=drive["intensities"][k])
            key = client.m.stamp_key(msg.header.stamp)
            if k == 0:
                got = client.send_until_processed([("points", msg)], timeout=args.timeout)
            else:
                client.publish(msg)
                got = client.wait_diag(key, args.timeout)
            T_gt = inverse_transform(gt[0]) @ gt[k]
            row = {"scan": k, "stamp": key, "distance_m": float(np.linalg.norm(T_gt[:3, 3]))}
            if got is None:
                row["error"] = "no diagnostic within timeout"
                out(f"{k:4d} {row['distance_m']:7.2f}  no answer within {args.timeout:.0f} s")
                rows.append(row)
                continue
            t_diag, status, values = got
            client.wait_until(lambda key=key: key in client.pose_by_stamp, 2.0)
            pose = client.pose_by_stamp.get(key)
            row.update(
                {
                    "level": client.m.status_level(status),
                    "message": status.message,
                    "exit_stage": values.get("exit_stage"),
                    "sc": values.get(f"{values.get('exit_stage')}.sc_score", ""),
                    "inliers": values.get("inliers", ""),
                    "processing_s": float(values.get("processing_s", "nan")),
                    "latency_s": float(values.get("latency_s", "nan")),
                    "queue_drops": int(values.get("queue_drops", 0)),
                }
            )
            if pose is None:
                row["error"] = status.message
                out(f"{k:4d} {row['distance_m']:7.2f}  no pose: {status.message}")
                rows.append(row)
                continue
            T = pose_matrix(pose[1])
            row["round_trip_s"] = pose[0] - client.sent[key]
            row["err_m"] = relative_translation_error(T, T_gt)
            row["err_deg"] = relative_rotation_error(T, T_gt)
            if prev_est is not None:
                step_est = inverse_transform(prev_est[0]) @ T
                step_gt = inverse_transform(prev_est[1]) @ T_gt
                row["step_err_m"] = relative_translation_error(step_est, step_gt)
            prev_est = (T, T_gt)
            step = f"{row['step_err_m']:6.3f}" if "step_err_m" in row else f"{'-':>6s}"
            out(
                f"{k:4d} {row['distance_m']:7.2f} {row['err_m']:6.3f} {row['err_deg']:7.3f} "
                f"{step} {row['exit_stage']:>8s} {row['sc']:>6s} {row['inliers']:>7s} "
                f"{row['processing_s']:6.3f} {row['latency_s']:9.3f} {row['round_trip_s']:12.3f}"
            )
            rows.append(row)
    finally:
        client.close()
        if inproc is not None:
            node, executor, thread = inproc
            rclpy.shutdown()
            thread.join(10)
            node.stop()
            node.destroy_node()
            node_rc = 0
        else:
            rclpy.try_shutdown()
            node_rc = node_proc.stop(signal.SIGINT)
    posed = [r for r in rows if "err_m" in r]
    reg = [r for r in posed if r["scan"] > 0]
    exits: dict = {}
    for r in reg:
        exits[r["exit_stage"]] = exits.get(r["exit_stage"], 0) + 1
    lat = [r["latency_s"] for r in reg]
    rt = [r["round_trip_s"] for r in reg]
    proc = [r["processing_s"] for r in reg]
    summary = {
        "scans": len(scans),
        "poses": len(posed),
        "final_error_m": posed[-1]["err_m"] if posed else None,
        "final_error_deg": posed[-1]["err_deg"] if posed else None,
        "max_error_m": max((r["err_m"] for r in posed), default=None),
        "path_length_m": rows[-1]["distance_m"] if rows else 0.0,
        "median_step_error_m": float(np.median([r["step_err_m"] for r in reg if "step_err_m" in r]))
        if len(reg) > 1
        else None,
        "exit_stages": exits,
        "median_processing_s": float(np.median(proc)) if proc else None,
        "median_latency_s": float(np.median(lat)) if lat else None,
        "max_latency_s": float(np.max(lat)) if lat else None,
        "median_round_trip_s": float(np.median(rt)) if rt else None,
        "queue_drops": max((r.get("queue_drops", 0) for r in rows), default=0),
        "node_exit_code": node_rc,
    }
    summary["success"] = bool(len(posed) == len(scans) and node_rc == 0)
    out("")
    if posed:
        out(
            f"poses {len(posed)}/{len(scans)}; trajectory error at the end of "
            f"{summary['path_length_m']:.1f} m: {summary['final_error_m']:.3f} m, "
            f"{summary['final_error_deg']:.3f} deg (max {summary['max_error_m']:.3f} m); "
            f"median step error {summary['median_step_error_m'] or 0.0:.3f} m"
        )
    if lat:
        out(
            f"exit stages {exits}; processing median {summary['median_processing_s']:.3f} s; "
            f"latency stamp->publish median {summary['median_latency_s']:.3f} s (max "
            f"{summary['max_latency_s']:.3f} s); publish->pose round trip median "
            f"{summary['median_round_trip_s']:.3f} s; queue drops {summary['queue_drops']}"
        )
    out(f"register_node exited with code {node_rc}; {'OK' if summary['success'] else 'FAILED'}")
    return {"params": params, "seed": args.seed, "rows": rows, "summary": summary}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m dipr_ros.ros.live_demo", description=__doc__.strip().splitlines()[0]
    )
    p.add_argument("--scans", type=int, default=12, help="scans to publish (default 12)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=float, default=2.0, help="scan rate in Hz (default 2: 5 m apart)")
    p.add_argument("--speed", type=float, default=10.0, help="vehicle speed in m/s")
    p.add_argument("--preset", default="kitti")
    p.add_argument("--keyframe-policy", default="always", choices=("distance", "angle", "always"))
    p.add_argument(
        "--in-process",
        action="store_true",
        help="run the node in this process instead of a register_node subprocess",
    )
    p.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the node")
    p.add_argument("--json", type=Path, help="write the per-scan report here")
    args = p.parse_args(argv)
    if args.scans < 2 or args.rate <= 0:
        p.error("--scans must be >= 2 and --rate > 0")
    try:
        report = run(args)
    except (RuntimeError, KeyboardInterrupt) as exc:
        print(f"live_demo: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1, default=str))
        print(f"wrote {args.json}")
    return 0 if report["summary"]["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
