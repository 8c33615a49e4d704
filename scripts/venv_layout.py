"""Install into a venv what a colcon build would put in its install prefix, beside the editable
install of the Python package (which installs neither): so that `ros2 run`, `ros2 pkg
executables` and `ros2 launch dipr_ros ...` find the package with AMENT_PREFIX_PATH=<venv>.

    python scripts/venv_layout.py VENV            (make venv; refreshes a stale layout)
    python scripts/venv_layout.py --check VENV    (exit 1 and say what differs)

What it installs comes from setup.py itself, run as colcon's setup.py reader runs it (setup()
replaced by a function that keeps its arguments), so nothing here repeats setup.py's lists:

* every console script (entry_points['console_scripts'], setup.py's CONSOLE_SCRIPTS) as a small
  executable in VENV/lib/<package>/, where ros2run / ros2pkg / launch_ros look
  (<prefix>/lib/<package>); it runs the same function as VENV/bin/<script>, with VENV's Python;
* every data file (data_files: the ament index marker, share/<package>/package.xml, config/*.yaml,
  launch/*.launch.py, rviz/*.rviz) as a real copy: ros2launch's search of share/<package> does not follow
  symbolic links to folders.

VENV/lib/<package> and VENV/share/<package> belong to this script: they are rebuilt from
scratch, so a file removed from the repo (or a symbolic link left by an older layout) goes too.
"""

from __future__ import annotations

import argparse
import filecmp
import os
import runpy
import shutil
import sys
from pathlib import Path
from unittest import mock

REPO = Path(__file__).resolve().parents[1]

WRAPPER = '''\
{shebang}
# {entry}
# (a console script of setup.py), installed by scripts/venv_layout.py into <prefix>/lib/{package},
# where `ros2 run` and `ros2 launch` look for executables.
import sys

from {module} import {name}

if __name__ == "__main__":
    sys.exit({call}())
'''


def setup_arguments(repo: Path = REPO) -> dict:
    """The keyword arguments setup.py passes to setup(), without running setuptools."""
    captured = {}
    cwd = os.getcwd()
    os.chdir(repo)  # setup.py's globs are relative to its folder
    try:
        with mock.patch("setuptools.setup", lambda **kw: captured.update(kw)):
            runpy.run_path(str(repo / "setup.py"), run_name="__main__")
    finally:
        os.chdir(cwd)
    if not captured:
        raise SystemExit(f"{repo / 'setup.py'} did not call setuptools.setup()")
    return captured


def _shebang(python: str) -> str:
    """`#!python`, or distlib's /bin/sh trampoline where the kernel would not take the path."""
    if len(python) < 127 and " " not in python:
        return f"#!{python}"
    return f"#!/bin/sh\n'''exec' \"{python}\" \"$0\" \"$@\"\n' '''"


def wrapper_text(entry: str, package: str, python: str) -> tuple[str, str]:
    """(executable name, script text) of a console-script entry 'name = module:attr[.attr]'."""
    name, _, target = (part.strip() for part in entry.partition("="))
    module, _, attr = target.split("[")[0].strip().partition(":")
    if not (name and module and attr):
        raise SystemExit(f"setup.py: console script {entry!r} is not 'name = module:function'")
    first = attr.split(".")[0]
    text = WRAPPER.format(
        shebang=_shebang(python), package=package, entry=entry, module=module, name=first, call=attr
    )
    return name, text


def planned_files(prefix: Path, repo: Path = REPO, python: str | None = None) -> tuple[str, dict]:
    """(package name, {installed path: (source path or None, text or None, executable)})."""
    args = setup_arguments(repo)
    package = args["name"]
    python = python or str(prefix / "bin" / "python")
    plan = {}
    for entry in args.get("entry_points", {}).get("console_scripts", []):
        name, text = wrapper_text(entry, package, python)
        plan[prefix / "lib" / package / name] = (None, text, True)
    for dest, sources in args.get("data_files", []):
        for source in sources:
            plan[prefix / dest / Path(source).name] = (repo / source, None, False)
    return package, plan


def differences(prefix: Path, repo: Path = REPO) -> list[str]:
    """What an up-to-date layout would change in `prefix` (empty: nothing)."""
    package, plan = planned_files(prefix, repo)
    found = []
    for path, (source, text, executable) in sorted(plan.items()):
        if _linked(path, prefix):
            found.append(f"{path}: a symbolic link (or inside one), not a copy")
        elif not path.is_file():
            found.append(f"{path}: missing")
        elif source is not None and not filecmp.cmp(source, path, shallow=False):
            found.append(f"{path}: differs from {source}")
        elif text is not None and path.read_text() != text:
            found.append(f"{path}: not the script setup.py's entry point gives")
        elif executable and not os.access(path, os.X_OK):
            found.append(f"{path}: not executable")
    folders = {parent for path in plan for parent in path.parents}
    for root in (prefix / "lib" / package, prefix / "share" / package):
        for dirpath, dirnames, filenames in os.walk(root):  # (not into linked folders)
            for name in dirnames + filenames:
                path = Path(dirpath) / name
                if (path.is_symlink() or path.is_file()) and path not in plan and path not in folders:
                    found.append(f"{path}: not in setup.py (left from an older layout)")
    return found


def _linked(path: Path, prefix: Path) -> bool:
    """Is `path`, or a folder between `prefix` and it, a symbolic link?"""
    return any(p.is_symlink() for p in [path, *path.parents] if p.is_relative_to(prefix) and p != prefix)


def _remove(path: Path) -> None:
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.is_dir():
        shutil.rmtree(path)


def install(prefix: Path, repo: Path = REPO) -> dict:
    """Write the layout into `prefix`; returns the plan."""
    package, plan = planned_files(prefix, repo)
    for root in (prefix / "lib" / package, prefix / "share" / package):
        _remove(root)  # everything in them comes from the plan
    for path, (source, text, executable) in plan.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove(path)  # e.g. a symbolic link into the repo: never write through it
        if source is not None:
            shutil.copyfile(source, path)
        else:
            path.write_text(text)
        path.chmod(0o755 if executable else 0o644)
    return plan


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("prefix", type=Path, help="the venv (the AMENT_PREFIX_PATH entry)")
    parser.add_argument("--check", action="store_true", help="only say what is out of date")
    args = parser.parse_args(argv)
    prefix = args.prefix.absolute()
    if args.check:
        found = differences(prefix)
        for line in found:
            print(line)
        if found:
            print(f"venv layout: {prefix} is out of date: run `make venv`", file=sys.stderr)
        return 1 if found else 0
    plan = install(prefix)
    executables = sum(1 for _, _, x in plan.values() if x)
    print(
        f"venv layout: {executables} executables in {prefix}/lib, "
        f"{len(plan) - executables} data files under {prefix}/share (from setup.py)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
