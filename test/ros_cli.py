"""The real ROS 2 command line in tests (helpers of test_ros_tools.py and test_ros_venv_layout.py):
`ros2 ...` run to completion, and `ros2 launch` started and stopped as from a terminal.

The tools are not on PyPI: `make ros-tools` (run by `make test`) builds them into .venv from
../shared/vendor/ros2_jazzy. `MISSING` says what is absent (empty when they are all there); the
test modules skip themselves on it.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
from pathlib import Path

from dipr_ros.ros.harness import ros_env

ROS2 = Path(sys.executable).parent / "ros2"
_MODULES = [m for m in ("tf2_ros", "launch_ros", "ros2cli") if importlib.util.find_spec(m) is None]
MISSING = (
    f"the ROS 2 tools are not in this venv ({', '.join(_MODULES) or ROS2} missing): `make ros-tools` "
    f"builds them from ../shared/vendor/ros2_jazzy, and skips when that folder is absent"
    if _MODULES or not ROS2.is_file()
    else ""
)
CLI_SPIN = "5"  # s of discovery for each `ros2 ... --no-daemon` call (generous on a busy machine)
STOP_TIMEOUT = 60.0  # s for launch and the node to end after Ctrl-C (busy machine)


def ros2(*args, env=None, cwd=None, timeout=120) -> subprocess.CompletedProcess:
    """`ros2 ARGS` (pass --no-daemon to the verbs that take it: nothing outlives the test)."""
    return subprocess.run(
        [str(ROS2), *args],
        env=ros_env(env),
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


class Terminal:
    """A command started as from an interactive shell: in its own process group (the foreground
    group, which Ctrl-C signals as a whole), stdout and stderr to `log` (a file), stdin closed."""

    def __init__(self, cmd: list[str], log: Path, env: dict | None = None, cwd=None):
        self.log = Path(log)
        env = ros_env(env)
        env.setdefault("ROS_LOG_DIR", str(self.log.parent / "ros_log"))  # not ~/.ros
        with open(self.log, "wb") as out:
            self.proc = subprocess.Popen(
                cmd,
                env=env,
                cwd=cwd,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def ctrl_c(self, timeout: float = STOP_TIMEOUT) -> int:
        """SIGINT to the whole group, as Ctrl-C in a terminal (for ros2 launch: launch and the
        node; a SIGINT to launch alone can wait for output from a quiet child before launch handles
        its shutdown: ros2/launch_ros#199); returns the exit status."""
        os.killpg(self.proc.pid, signal.SIGINT)
        return self.proc.wait(timeout)

    def __enter__(self) -> "Terminal":
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:  # a failed test: nothing may outlive it
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(STOP_TIMEOUT)


def launch(args: list[str], log: Path, env: dict | None = None, cwd=None) -> Terminal:
    """`ros2 launch ARGS` as from a terminal."""
    return Terminal([str(ROS2), "launch", *args], log, env=env, cwd=cwd)


def assert_node_stopped_cleanly(rc: int, out: str, launched: bool = True) -> None:
    """register_node ended on SIGINT with its worker joined (and under launch: it says so)."""
    assert rc == 0, out
    assert "register_node: SIGINT: worker joined" in out, out
    if launched:
        assert "finished cleanly" in out, out
