"""The README's node commands in the .venv layout, as a new user runs them after a fresh clone and
`make run`: AMENT_PREFIX_PATH=.venv (no colcon workspace), .venv/bin first on PATH, the current
directory outside the repository. `ros2 pkg executables`, `ros2 run ... --help`, `ros2 launch
dipr_ros register_node.launch.py` and the launch file by path start the node and stop on Ctrl-C;
the params file is named by its installed path, `$(ros2 pkg prefix --share dipr_ros)/...`.

The layout is what `make venv` installs (scripts/venv_layout.py: the console scripts in
.venv/lib/dipr_ros, copies of share/dipr_ros); test_venv_layout.py tests that script on its own.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
from ros_cli import MISSING

if MISSING:
    pytest.skip(MISSING, allow_module_level=True)

from dipr_ros.ros.harness import RegistrationClient, unique_namespace
from dipr_ros.ros.node_main import usage

from colcon_build import EXECUTABLES, PKG, REPO
from ros_cli import Terminal, assert_node_stopped_cleanly, launch, ros2
from ros_fixtures import DISCOVERY_TIMEOUT

pytestmark = pytest.mark.ros

PREFIX = Path(sys.prefix)  # the venv: what `make` puts on AMENT_PREFIX_PATH
# The README's and `register_node --help`'s first example, word for word (after joining the lines).
RUN_EXAMPLE = (
    'ros2 run dipr_ros register_node --ros-args --params-file "$(ros2 pkg prefix --share '
    'dipr_ros)/config/register_node.yaml" -r points:=/velodyne_points'
)


def venv_env() -> dict:
    """The environment of a user of .venv: its bin first on PATH, AMENT_PREFIX_PATH the venv
    alone (no colcon install), no PYTHONPATH."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env["AMENT_PREFIX_PATH"] = str(PREFIX)
    env["PATH"] = os.pathsep.join([str(PREFIX / "bin"), env.get("PATH", "")])
    return env


def _one_line(text: str) -> str:
    """Shell text with its line continuations joined and its blanks collapsed."""
    return re.sub(r"\s+", " ", text.replace("\\\n", " "))


def test_the_layout_is_installed_and_up_to_date():
    """What ros2cli reads in .venv is setup.py's current output (a repo edit is never stale)."""
    proc = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "venv_layout.py"), "--check", str(PREFIX)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ros2_pkg_executables_lists_every_console_script(tmp_path):
    proc = ros2("pkg", "executables", "--full-path", PKG, env=venv_env(), cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    listed = sorted(proc.stdout.split())
    assert listed == sorted(str(PREFIX / "lib" / PKG / exe) for exe in EXECUTABLES), proc.stdout


@pytest.mark.parametrize(
    "exe", [pytest.param(e, marks=() if e == "register_node" else pytest.mark.slow) for e in EXECUTABLES]
)
def test_ros2_run_help(exe, tmp_path):
    proc = ros2("run", PKG, exe, "--help", env=venv_env(), cwd=tmp_path)
    assert proc.returncode == 0, f"ros2 run {PKG} {exe} --help:\n{proc.stdout}\n{proc.stderr}"
    assert proc.stdout.strip(), proc.stderr
    if exe == "register_node":
        assert RUN_EXAMPLE in _one_line(proc.stdout), proc.stdout


def test_readme_and_help_name_the_installed_params_file():
    for where, text in (("register_node --help", usage()), ("README.md", (REPO / "README.md").read_text())):
        assert RUN_EXAMPLE in _one_line(text), where
        assert "--params-file config/" not in text, f"{where}: a path that works from the repo root only"


def _wait_for_heartbeat(ctx, ns: str, term: Terminal) -> None:
    """The node under `ns` is up: its idle heartbeat arrives on /diagnostics."""
    client = RegistrationClient(ns, context=ctx)
    try:
        ok = client.wait_until(lambda: client.heartbeats or term.proc.poll() is not None, DISCOVERY_TIMEOUT)
        assert ok and client.heartbeats, f"no heartbeat from {ns}/register_node:\n{term.output()}"
    finally:
        client.close()


def test_the_run_example_works_from_another_directory(ros_context, tmp_path):
    """The README's `ros2 run` line, through a shell (the $(...) included), from tmp_path."""
    ns = unique_namespace("venvrun")
    cmd = ["bash", "-c", f"{RUN_EXAMPLE} -r __ns:={ns}"]
    with Terminal(cmd, tmp_path / "run.out", env=venv_env(), cwd=tmp_path) as term:
        _wait_for_heartbeat(ros_context, ns, term)
        rc = term.ctrl_c()
    assert_node_stopped_cleanly(rc, term.output(), launched=False)


@pytest.mark.parametrize("by", ["package", "path"])
def test_ros2_launch_starts_the_node_and_stops_on_ctrl_c(by, ros_context, tmp_path):
    """`ros2 launch dipr_ros register_node.launch.py` (the installed params file), and the repo's
    launch file by its path (a params file of its own: no warm-up)."""
    ns = unique_namespace(f"venvlaunch_{by}")
    if by == "package":
        args = [PKG, "register_node.launch.py"]
    else:
        params = tmp_path / "params.yaml"
        params.write_text("/**:\n  ros__parameters:\n    warm_up: false\n")
        args = [str(REPO / "launch" / "register_node.launch.py"), f"params_file:={params}"]
    with launch(args + [f"namespace:={ns}"], tmp_path / "launch.out", env=venv_env(), cwd=tmp_path) as term:
        _wait_for_heartbeat(ros_context, ns, term)
        rc = term.ctrl_c()
    out = term.output()
    assert_node_stopped_cleanly(rc, out)
    # the params file reached the node: the installed one keeps warm_up's default, ours turns it off
    assert ("warmed up in" in out) == (by == "package"), out
