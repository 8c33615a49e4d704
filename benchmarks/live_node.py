"""The live node in bench_realtime: register_node (consecutive, sim time) fed by dipr_play at
rate 1 from the real bag over loopback DDS, per node variant, quiet and beside the CPU hog:
the scans dropped and the latency from a scan's publication to its pose."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dipr_ros.io import bag as bagio

from harness import conditions, run_job
from methods import library_versions
from realtime_variants import ANCHOR_THREADS, CLOUD_TOPIC, NODE_PARAMS, NODE_VARIANTS, REAL_BAG
from scoring import percentile

# =============================================================================================
# parent side


def run_node(runner, data: Path, python: str, hog: bool, notes: list[str]) -> dict:
    """{variant: {condition: summary}} of the live node fed from the real bag."""
    bag = data / REAL_BAG
    if not (bag / "metadata.yaml").is_file():
        notes.append(f"node skipped: {bag} not found")
        return {}
    out: dict = {}
    for name, v in NODE_VARIANTS.items():
        job = {
            "task": "node",
            "method": "dipr_node",
            "bag": str(bag),
            "params": dict(NODE_PARAMS, **v["params"]),
        }
        out[name] = {
            c: summarize_node(run_job(runner, job, f"node: {v['label']}", python, ANCHOR_THREADS, c == "hog"))
            for c in conditions(hog)
        }
    return out


def summarize_node(res: dict) -> dict:
    """Drops and latency of one node run."""
    if "error" in res:
        return {"error": res["error"], "hog": res.get("hog")}
    rows = res["rows"]
    last = rows[-1] if rows else {}
    # the first scan only initialises (exit stage none); dipr_play's /clock also sits at its
    # bag time while waiting for subscribers, so its publish time is not known either
    scans = [r for r in rows if r["exit_stage"] != "none"]
    col = lambda k: [r[k] for r in scans if r[k] is not None]
    return {
        "published": res["published"],
        "received": last.get("received", 0),
        "processed": last.get("processed", 0),
        "queue_drops": last.get("queue_drops", 0),
        "lost_in_transport": res["published"] - last.get("received", 0),
        "poses": res["poses"],
        **{
            f"{k}_{q}": percentile(col(k), p)
            for k in ("latency_wall_s", "node_latency_s", "processing_s", "decode_s")
            for q, p in (("median", 50), ("p90", 90))
        },
        "node_exit_code": res["node_exit_code"],
        "play": res["play"],
        "hog": res["hog"],
        "loadavg_before": res["loadavg_before"],
        "loadavg_after": res["loadavg_after"],
        "rows": rows,
    }


# =============================================================================================
# worker side


def worker_node(job: dict) -> dict:
    """register_node with the job's parameters fed by dipr_play from the bag (sim time)."""
    import rclpy

    from dipr_ros.ros.harness import NodeProcess, RegistrationClient, setup_ros_environ, unique_namespace

    env = setup_ros_environ()
    bag_ns = bag_times(job["bag"])
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    ns = unique_namespace("bench_rt")
    node = NodeProcess(ns, job["params"], remaps={"/clock": "clock"}).start()
    client, play = None, None
    try:
        client = RegistrationClient(ns, context=ctx)
        ticks = record_clock(client, ns)
        if not client.wait_connected(("points",), 90.0, node=node):
            raise RuntimeError(f"register_node did not connect:\n{node.output()[-2000:]}")
        play = play_bag(job["bag"], ns, timeout=180.0)
        wait_settled(client)
        rows = node_rows(client, ticks, bag_ns)
    finally:
        if client is not None:
            client.close()
        rc = node.stop(signal.SIGINT)
        ctx.try_shutdown()
    return {
        "rows": rows,
        "published": len(bag_ns),
        "poses": len(client.pose_by_stamp),
        "node_exit_code": rc,
        "play": play,
        "ros_domain_id": env["ROS_DOMAIN_ID"],
        "versions": library_versions("dipr"),
    }


def bag_times(bag: str) -> dict:
    """Header stamp key ("sec.nanosec") -> the bag time (ns) at which dipr_play publishes it."""
    from dipr_ros.ros.messages import stamp_key

    with bagio.BagReader(bag) as r:
        return {stamp_key(r.deserialize(m).header.stamp): m.timestamp for m in r.messages([CLOUD_TOPIC])}


def play_bag(bag: str, namespace: str, timeout: float) -> dict:
    """dipr_play at rate 1 into the node's namespace (its points and clock); exit code and output."""
    cmd = [
        sys.executable,
        "-m",
        "dipr_ros.tools.play",
        bag,
        "--topics",
        CLOUD_TOPIC,
        "--rate",
        "1",
        "--wait-for-subscribers",
        "30",
        "--ros-args",
        "-r",
        f"{CLOUD_TOPIC}:={namespace}/points",
        "-r",
        f"/clock:={namespace}/clock",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=dict(os.environ))
    return {"exit_code": p.returncode, "output": (p.stdout + p.stderr).strip().splitlines()[-8:]}


def record_clock(client, namespace: str) -> list:
    """(receive time, clock ns) of every /clock message the player sends to the node."""
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock

    ticks: list = []
    client.node.create_subscription(
        Clock,
        f"{namespace}/clock",
        lambda m: ticks.append((time.monotonic(), m.clock.sec * 10**9 + m.clock.nanosec)),
        QoSProfile(depth=1000),
    )
    return ticks


def wait_settled(client, timeout: float = 120.0) -> None:
    """Until the node's last diagnostic accounts for every scan it received (processed or
    dropped from its queue); call it once the player has ended."""

    def settled():
        if not client.diagnostics:
            return False
        v = client.diagnostics[-1][2]
        return int(v["jobs_processed"]) + int(v["queue_drops"]) >= int(v["messages_received"])

    client.wait_until(settled, timeout)
    time.sleep(1.0)  # the last pose and diagnostic travel on different topics


def node_rows(client, ticks: list, bag_ns: dict) -> list[dict]:
    """Per processed scan: latency from its publication (the /clock tick of its bag time) to
    its pose arriving, and what the node's diagnostic says."""
    rows = []
    for _t, _status, v in client.diagnostics:
        key = v.get("stamp", "")
        sent = next((t for t, ns in ticks if ns >= bag_ns.get(key, np.inf)), None)
        pose = client.pose_by_stamp.get(key)
        rows.append(
            {
                "stamp": key,
                "exit_stage": v.get("exit_stage"),
                "latency_wall_s": (pose[0] - sent) if pose and sent is not None else None,
                "node_latency_s": float(v["latency_s"]),
                "processing_s": float(v["processing_s"]),
                "decode_s": float(v["decode_s"]),
                "queue_wait_s": float(v["queue_wait_s"]),
                "queue_drops": int(v["queue_drops"]),
                "received": int(v["messages_received"]),
                "processed": int(v["jobs_processed"]),
            }
        )
    return rows
