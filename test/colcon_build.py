"""Build the package as a user's colcon workspace would (test helper): the repo's package files
copied into <tmp>/ws/src/dipr_ros and built with the colcon of the running venv."""

from __future__ import annotations

import ast
import glob
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = "dipr_ros"
# What a source checkout of the package consists of; everything else (.venv, .git, build/,
# benchmarks/, test/) stays out of the temporary workspace.
PACKAGE_FILES = ["package.xml", "setup.py", "setup.cfg"]
PACKAGE_DIRS = [PKG, "resource", "config", "launch", "rviz"]


def setup_py_literals():
    """Module-level literal assignments of setup.py (CONSOLE_SCRIPTS, VERSION, ...), via ast."""
    tree = ast.parse((REPO / "setup.py").read_text(), filename="setup.py")
    values = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            try:
                values[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    return values


SETUP = setup_py_literals()
CONSOLE_SCRIPTS = SETUP.get("CONSOLE_SCRIPTS", [])
EXECUTABLES = [entry.split("=", 1)[0].strip() for entry in CONSOLE_SCRIPTS]


def colcon_executable() -> Path:
    """The venv's colcon, or skip."""
    try:
        import colcon_core  # noqa: F401 - is it installed?
    except ImportError:
        pytest.skip("colcon is not importable in this Python: pip install -r requirements-dev.txt")
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.is_file():
        pytest.skip(f"colcon_core is importable but {colcon} does not exist")
    return colcon


def colcon_build(tmp: Path) -> Path:
    """Build into <tmp>/install; returns the install base (fails the test on a build error)."""
    colcon = colcon_executable()
    src = tmp / "ws" / "src" / PKG
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        shutil.copy2(REPO / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in PACKAGE_DIRS:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=ignore)
    env = dict(os.environ)
    env["COLCON_HOME"] = str(tmp / "colcon_home")  # no user defaults.yaml / mixins
    env.pop("COLCON_DEFAULTS_FILE", None)
    cmd = [
        str(colcon),
        "--log-base",
        str(tmp / "log"),
        "build",
        "--base-paths",
        "src",
        "--build-base",
        str(tmp / "build"),
        "--install-base",
        str(tmp / "install"),
        "--event-handlers",
        "console_direct+",
    ]  # full output in the failure message
    proc = subprocess.run(cmd, cwd=tmp / "ws", env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout}\n{proc.stderr}"
    return tmp / "install"


def site_packages(install: Path) -> str:
    found = sorted(glob.glob(str(install / PKG / "lib" / "python3.*" / "site-packages")))
    assert len(found) == 1, f"expected one site-packages dir under {install / PKG}: {found}"
    return found[0]


def installed_env(install: Path, base: dict | None = None) -> dict:
    """An environment in which the installed package (not the repo's) is what ROS finds, as after
    `source install/setup.bash` on top of this venv."""
    env = dict(os.environ if base is None else base)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(install / PKG), sys.prefix])
    env["PYTHONPATH"] = site_packages(install)
    return env
