"""The package as ROS 2 sees it: package.xml, and a real colcon build looked up like `ros2 run`.

The colcon part (marker `colcon`) builds the repo's package files into a temporary workspace with
the colcon of the running venv, then repeats ros2cli's lookup (`ros2 run` is not on PyPI):
ament_index_python.get_package_prefix(pkg), then the executable files under <prefix>/lib/<pkg>
whose basename equals the executable name, exactly one. Deselect it with `-m "not colcon"`.
"""

import ast
import json
import os
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from colcon_build import CONSOLE_SCRIPTS, EXECUTABLES, PKG, REPO, SETUP, colcon_build, site_packages

# The rosdep key of every top-level module the package's code imports (outside the standard
# library). A module missing here fails test_package_xml_declares_what_the_code_imports: add it to
# package.xml and here.
ROSDEP_KEYS = {
    'rclpy': 'rclpy',
    'rcl_interfaces': 'rcl_interfaces',
    'builtin_interfaces': 'builtin_interfaces',
    'ament_index_python': 'ament_index_python',
    'sensor_msgs': 'sensor_msgs',
    'geometry_msgs': 'geometry_msgs',
    'nav_msgs': 'nav_msgs',
    'diagnostic_msgs': 'diagnostic_msgs',
    'std_msgs': 'std_msgs',
    'std_srvs': 'std_srvs',
    'rosgraph_msgs': 'rosgraph_msgs',
    'tf2_msgs': 'tf2_msgs',
    'tf2_ros': 'tf2_ros_py',
    'launch': 'launch',
    'launch_ros': 'launch_ros',
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'numba': 'python3-numba',
    'yaml': 'python3-yaml',
    'ruamel': 'python3-ruamel.yaml',
    'torch': 'python3-torch',
    'rosbags': 'python3-rosbags',
    'matplotlib': 'python3-matplotlib',
    'plyfile': 'python3-plyfile',
    'pypcd4': 'python3-pypcd4',
    # dipr_batch's engine (optional: the `batch` extra)
    'dask': 'python3-dask',
    'distributed': 'python3-distributed',
}
OPTIONAL_IMPORTS: set[str] = set()  # modules imported only when installed, not dependencies (none now)


def _imported_modules() -> dict:
    """Top-level module -> the files of the package (and its launch files) that import it."""
    found = {}
    files = sorted((REPO / PKG).rglob('*.py')) + sorted((REPO / 'launch').glob('*.py'))
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top not in sys.stdlib_module_names and top != PKG:
                    found.setdefault(top, set()).add(str(path.relative_to(REPO)))
    return found


# ---------------------------------------------------------------------------------------------
# package.xml and setup.py, statically


def test_package_xml():
    root = ET.parse(REPO / 'package.xml').getroot()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == PKG
    assert root.findtext('version') == SETUP['VERSION']
    assert root.findtext('license') == 'Apache-2.0'
    assert root.find('maintainer') is not None and root.find('maintainer').get('email')
    assert (root.findtext('description') or '').strip()
    assert root.findtext('export/build_type') == 'ament_python'
    assert 'python3-pytest' in {e.text.strip() for e in root.findall('test_depend')}


def test_package_xml_declares_what_the_code_imports():
    """Every import has its rosdep key in package.xml, and every key there is imported."""
    root = ET.parse(REPO / 'package.xml').getroot()
    declared = [e.text.strip() for e in root.findall('exec_depend')]
    assert len(declared) == len(set(declared)), declared
    imported = _imported_modules()
    unknown = {
        m: sorted(f) for m, f in imported.items() if m not in ROSDEP_KEYS and m not in OPTIONAL_IMPORTS
    }
    assert not unknown, f'imports without a rosdep key (add to package.xml and ROSDEP_KEYS): {unknown}'
    needed = {ROSDEP_KEYS[m] for m in imported if m in ROSDEP_KEYS}
    assert needed - set(declared) == set(), f'missing in package.xml: {needed - set(declared)}'
    assert set(declared) - needed == set(), f'declared but not imported: {set(declared) - needed}'


def test_one_version_everywhere():
    """package.xml, setup.py and dipr_ros.__version__ name the same version (the CHANGELOG's newest)."""
    import dipr_ros

    version = ET.parse(REPO / 'package.xml').getroot().findtext('version')
    assert version == SETUP['VERSION'] == dipr_ros.__version__
    changelog = (REPO / 'CHANGELOG.rst').read_text()
    newest = next(line for line in changelog.splitlines() if line[:1].isdigit())
    assert newest.startswith(version + ' ('), newest


def test_license_and_maintainer():
    assert 'Apache License' in (REPO / 'LICENSE').read_text()[:200]
    root = ET.parse(REPO / 'package.xml').getroot()
    maintainer = root.find('maintainer')
    assert 'example.com' not in maintainer.get('email') and maintainer.text.strip()


def test_setup_py_console_scripts():
    assert SETUP.get('PACKAGE_NAME') == PKG
    assert EXECUTABLES, 'setup.py must define a literal module-level CONSOLE_SCRIPTS list'
    assert {'dipr_eval', 'dipr_demo'} <= set(EXECUTABLES)
    assert len(set(EXECUTABLES)) == len(EXECUTABLES)
    for entry in CONSOLE_SCRIPTS:
        _, target = (part.strip() for part in entry.split('=', 1))
        module, _, func = target.partition(':')
        assert module.startswith(PKG + '.') and func, entry
    assert (REPO / 'resource' / PKG).is_file()


# ---------------------------------------------------------------------------------------------
# colcon build + ros2 run lookup


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """Build the package with colcon into <tmp>/install; returns (tmp, install_base)."""
    tmp = tmp_path_factory.mktemp('colcon')
    return tmp, colcon_build(tmp)


_LOOKUP = textwrap.dedent('''
    import json, os, sys
    from ament_index_python.packages import get_package_prefix, get_package_share_directory
    pkg, names = sys.argv[1], sys.argv[2:]
    prefix = get_package_prefix(pkg)
    # ros2pkg.api.get_executable_paths + ros2run.api.get_executable_path
    paths = []
    for dirpath, dirnames, filenames in os.walk(os.path.join(prefix, 'lib', pkg)):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith('.'))
        for filename in sorted(filenames):
            path = os.path.join(dirpath, filename)
            if os.access(path, os.X_OK):
                paths.append(path)
    print(json.dumps({
        'prefix': prefix,
        'share': get_package_share_directory(pkg),
        'matches': {n: [p for p in paths if os.path.basename(p) == n] for n in names},
    }))
''')


@pytest.fixture(scope='module')
def lookup(colcon_install):
    """ros2cli's lookup, in a fresh interpreter whose AMENT_PREFIX_PATH is only the install."""
    _, install = colcon_install
    env = dict(os.environ, AMENT_PREFIX_PATH=str(install / PKG))
    proc = subprocess.run(
        [sys.executable, '-c', _LOOKUP, PKG, *EXECUTABLES],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.colcon
def test_prefix_and_share(colcon_install, lookup):
    _, install = colcon_install
    prefix = Path(lookup['prefix'])
    assert prefix == install / PKG
    share = Path(lookup['share'])
    assert share == prefix / 'share' / PKG
    assert (share / 'package.xml').read_bytes() == (REPO / 'package.xml').read_bytes()
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    shipped = sorted((REPO / 'config').glob('*.yaml')) + sorted((REPO / 'launch').glob('*.py'))
    shipped += sorted((REPO / 'rviz').glob('*.rviz'))
    assert any(f.name == 'register_node.launch.py' for f in shipped)
    assert any(f.name == 'dipr_ros.rviz' for f in shipped)
    for path in shipped:
        installed = share / path.parent.name / path.name
        assert installed.is_file(), f'{path.name} not installed under {installed.parent}'
        assert installed.read_bytes() == path.read_bytes()


@pytest.mark.slow
@pytest.mark.colcon
@pytest.mark.parametrize('exe', EXECUTABLES)
def test_ros2_run_finds_executable(lookup, exe):
    matches = lookup['matches'][exe]
    assert len(matches) == 1, f'ros2 run {PKG} {exe}: expected exactly one match, got {matches}'
    path = Path(matches[0])
    assert path.parent == Path(lookup['prefix']) / 'lib' / PKG
    assert path.is_file() and os.access(path, os.X_OK)


@pytest.mark.slow
@pytest.mark.colcon
@pytest.mark.parametrize('exe', EXECUTABLES)
def test_installed_executable_help(colcon_install, exe):
    tmp, install = colcon_install
    site = site_packages(install)
    path = install / PKG / 'lib' / PKG / exe
    assert path.is_file(), f'{path} missing'
    env = dict(os.environ, PYTHONPATH=site, AMENT_PREFIX_PATH=str(install / PKG))
    # The code that runs is the installed copy, not the repo's (the venv has an editable install;
    # cwd is outside the repo because `python -c` puts the cwd first on sys.path).
    where = subprocess.run(
        [sys.executable, '-c', f'import {PKG}; print({PKG}.__file__)'],
        cwd=tmp,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert where.returncode == 0, where.stderr
    assert Path(where.stdout.strip()).is_relative_to(site), where.stdout
    proc = subprocess.run(
        [str(path), '--help'],
        cwd=tmp,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, f'{exe} --help exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}'
    assert proc.stdout.strip(), f'{exe} --help printed nothing on stdout'


@pytest.mark.slow
@pytest.mark.colcon
def test_shipped_weights_are_installed(colcon_install):
    """The learned matcher's checkpoints travel as package data (what `matcher: learned` loads)."""
    _, install = colcon_install
    shipped = sorted((REPO / PKG / 'weights').glob('*.pt'))
    if not shipped:
        pytest.skip('no checkpoint in dipr_ros/weights')
    site = Path(site_packages(install))
    for w in shipped:
        installed = site / PKG / 'weights' / w.name
        assert installed.is_file(), f'{w.name} not installed under {installed.parent}'
        assert installed.stat().st_size == w.stat().st_size
        assert w.stat().st_size < 20e6  # the package-size budget of a checkpoint
