"""register_node stops as a supervisor expects: SIGINT / SIGTERM while processing exit 0, and
within shutdown_timeout even during a registration that does not return."""

from __future__ import annotations

import signal
import time

import pytest

pytest.importorskip("rclpy")


from ros_fixtures import ANSWER_TIMEOUT, running_node

pytestmark = pytest.mark.ros


# -- shutdown ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_while_processing_exits_0(ros_context, drive, sig):
    with running_node(ros_context) as (node, c):
        assert (
            c.send_until_processed([("points", c.drive_cloud(drive, 0, "velodyne"))], ANSWER_TIMEOUT)
            is not None
        )
        c.publish(c.drive_cloud(drive, 1, "velodyne"))
        time.sleep(0.3)  # the worker is registering now
        t = time.monotonic()
        rc = node.stop(sig, timeout=60.0)
        took = time.monotonic() - t
    out = node.output()
    print(f"\n{signal.Signals(sig).name}: rc {rc} after {took:.2f} s")
    assert rc == 0, out
    assert "Traceback" not in out, out
    assert "worker joined" in out or "abandoned after shutdown_timeout" in out, out


# -- bounded shutdown (issue 15 item 4) -------------------------------------------------------------
SLOW_REGISTER = '''
import os, time
from dipr_ros.core.errors import Cancelled
from dipr_ros.core.pipeline import DiprPipeline

def slow_register(self, source, target, cancel=None, **kw):
    print("slow registration started", flush=True)
    end = time.monotonic() + 600
    while time.monotonic() < end:
        if os.environ["SLOW_HONOURS_CANCEL"] == "1" and cancel is not None and cancel.is_set():
            raise Cancelled("registration cancelled")
        time.sleep(0.05)
DiprPipeline.register = slow_register
'''


@pytest.mark.parametrize(
    "honours_cancel,said",
    [
        (True, "worker joined"),  # the pipeline checks its cancel event between stages
        (False, "abandoned after shutdown_timeout = 2 s"),  # a step that never returns
    ],
    ids=["cancelled", "abandoned"],
)
def test_sigterm_during_a_slow_job_exits_0_within_shutdown_timeout(ros_context, drive, honours_cancel, said):
    import os

    from dipr_ros.ros.harness import NodeProcess, RegistrationClient, unique_namespace

    ns = unique_namespace("slow")
    node = NodeProcess(
        ns,
        {"shutdown_timeout": 2.0, "warm_up": False},  # the warm-up would register (slowly) too
        prelude=SLOW_REGISTER,
        env=dict(os.environ, SLOW_HONOURS_CANCEL=str(int(honours_cancel))),
    )
    node.start()
    client = RegistrationClient(ns, context=ros_context)
    try:
        assert client.wait_connected(("points",), 120.0, node=node), node.output()
        assert (
            client.send_until_processed([("points", client.drive_cloud(drive, 0))], ANSWER_TIMEOUT)
            is not None
        )  # no registration yet
        client.publish(client.drive_cloud(drive, 1))
        assert node.wait_for_output("slow registration started", ANSWER_TIMEOUT), node.output()
        t = time.monotonic()
        rc = node.stop(signal.SIGTERM, timeout=60.0)
        took = time.monotonic() - t
    finally:
        client.close()
        node.stop(signal.SIGKILL)
    out = node.output()
    print(f"\nSIGTERM during a 600 s job ({said}), shutdown_timeout 2 s: rc {rc} after {took:.2f} s")
    assert rc == 0, out
    assert took < 2.0 + 20.0, out  # the bound plus a generous margin (not 600 s)
    assert said in out and "Traceback" not in out, out
