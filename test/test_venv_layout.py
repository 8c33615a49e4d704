"""scripts/venv_layout.py (`make venv`) on a temporary prefix: the console scripts of setup.py as
executables in <prefix>/lib/dipr_ros, setup.py's data_files as copies under <prefix>/share, a
layout of symbolic links or stale files replaced, `--check`; and the Makefile re-running it when
a package file changes. The real .venv with the real ros2cli: test_ros_venv_layout.py.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from colcon_build import EXECUTABLES, PKG, REPO

SCRIPT = REPO / "scripts" / "venv_layout.py"
# setup.py's data_files (what colcon installs; test_package_layout checks a colcon build of them)
SHARED = ["package.xml", *(f"{p.parent.name}/{p.name}" for p in sorted(REPO.glob("config/*.yaml")))]
SHARED += [f"launch/{p.name}" for p in sorted(REPO.glob("launch/*.launch.py"))]
SHARED += [f"rviz/{p.name}" for p in sorted(REPO.glob("rviz/*.rviz"))]


def layout(*args, check: bool = False) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=120
    )
    if check:
        assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def make_prefix(path: Path) -> Path:
    """A prefix whose bin/python is this Python (a shell script, so that it needs no venv)."""
    (path / "bin").mkdir(parents=True)
    python = path / "bin" / "python"
    python.write_text(f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    python.chmod(0o755)
    return path


def run_help(prefix: Path, exe: str = "register_node") -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(prefix / "lib" / PKG / exe), "--help"], capture_output=True, text=True, timeout=120
    )


def test_install_into_a_fresh_prefix(tmp_path):
    prefix = make_prefix(tmp_path / "venv")
    layout(prefix, check=True)
    lib = prefix / "lib" / PKG
    assert sorted(p.name for p in lib.iterdir()) == sorted(EXECUTABLES)
    for exe in EXECUTABLES:
        path = lib / exe
        assert os.access(path, os.X_OK) and not path.is_symlink(), path
        assert path.read_text().startswith(f"#!{prefix}/bin/python\n"), path
    for name in SHARED:
        path = prefix / "share" / PKG / name
        assert path.is_file() and not path.is_symlink(), path
        assert path.read_bytes() == (REPO / name).read_bytes(), name
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PKG).is_file()
    layout("--check", prefix, check=True)
    proc = run_help(prefix)
    assert proc.returncode == 0 and proc.stdout.startswith("usage: register_node"), proc.stdout + proc.stderr


def test_a_long_prefix_gets_a_shell_trampoline(tmp_path):
    """A shebang over 127 characters is cut by the kernel: the script starts with /bin/sh and
    re-executes itself with the prefix's Python (as pip's scripts do)."""
    prefix = make_prefix(tmp_path / ("long" * 32) / "venv")
    layout(prefix, check=True)
    script = prefix / "lib" / PKG / "register_node"
    assert script.read_text().startswith("#!/bin/sh\n"), script.read_text()[:200]
    proc = run_help(prefix)
    assert proc.returncode == 0 and proc.stdout.startswith("usage: register_node"), proc.stdout + proc.stderr


def test_an_old_or_stale_layout_is_replaced(tmp_path):
    """The symbolic links of the old Makefile, an executable and a preset that setup.py no longer
    has, an edited copy: `--check` names each, an install removes or replaces them and writes
    nothing through a link."""
    prefix = make_prefix(tmp_path / "venv")
    linked = tmp_path / "checkout_config"  # stands in for the repo's config/ (left untouched)
    shutil.copytree(REPO / "config", linked)
    before = {p.name: p.read_bytes() for p in linked.iterdir()}
    share = prefix / "share" / PKG
    share.mkdir(parents=True)
    (share / "config").symlink_to(linked)
    (share / "package.xml").symlink_to(REPO / "package.xml")
    (prefix / "lib" / PKG).mkdir(parents=True)
    (prefix / "lib" / PKG / "dipr_old_tool").write_text("#!/bin/sh\n")
    proc = layout("--check", prefix)
    assert proc.returncode == 1 and "make venv" in proc.stderr, proc.stdout + proc.stderr
    for expected in ("config/kitti.yaml: a symbolic link", "package.xml: a symbolic", "old_tool: not in"):
        assert expected in proc.stdout, proc.stdout

    layout(prefix, check=True)
    layout("--check", prefix, check=True)
    assert not (share / "config").is_symlink() and not (share / "package.xml").is_symlink()
    assert not (prefix / "lib" / PKG / "dipr_old_tool").exists()
    assert {p.name: p.read_bytes() for p in linked.iterdir()} == before

    (share / "config" / "kitti.yaml").write_text("preset: 3dmatch\n")  # stale: the repo's differs
    (share / "config" / "old_preset.yaml").write_text("base: kitti\n")  # no longer in setup.py
    proc = layout("--check", prefix)
    assert proc.returncode == 1, proc.stdout
    assert "kitti.yaml: differs from" in proc.stdout and "old_preset.yaml: not in" in proc.stdout, proc.stdout
    layout(prefix, check=True)
    assert (share / "config" / "kitti.yaml").read_bytes() == (REPO / "config" / "kitti.yaml").read_bytes()
    assert not (share / "config" / "old_preset.yaml").exists()


@pytest.mark.parametrize(
    "changed", ["setup.py", "package.xml", "resource/dipr_ros", "config", "launch", "rviz", *SHARED[1:]]
)
def test_make_refreshes_the_layout_when_a_package_file_changes(changed):
    """`make -n -W FILE venv`: what make would run were FILE modified (a folder: a file added or
    removed) includes the layout step. Nothing is run or touched."""
    make = shutil.which("make")
    if make is None:
        pytest.skip("make is not installed")
    proc = subprocess.run(
        [make, "-C", str(REPO), "-n", "-W", changed, "venv"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert "scripts/venv_layout.py" in proc.stdout, proc.stdout
