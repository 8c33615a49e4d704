"""The package as ROS 2 sees it: package.xml, and a real colcon build looked up like `ros2 run`.

The colcon part (marker `colcon`) builds the repo's package files into a temporary workspace with
the colcon of the running venv, then repeats ros2cli's lookup (`ros2 run` is not on PyPI):
ament_index_python.get_package_prefix(pkg), then the executable files under <prefix>/lib/<pkg>
whose basename equals the executable name, exactly one. Deselect it with `-m "not colcon"`.
"""

import ast
import glob
import json
import os
import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = 'dipr_ros'

EXPECTED_EXEC_DEPENDS = {
    'rclpy', 'sensor_msgs', 'geometry_msgs', 'nav_msgs', 'diagnostic_msgs', 'std_msgs',
    'std_srvs', 'python3-numpy', 'python3-scipy', 'python3-yaml',
}

# What a source checkout of the package consists of; everything else (.venv, .git, build/,
# benchmarks/, test/) stays out of the temporary workspace.
PACKAGE_FILES = ['package.xml', 'setup.py', 'setup.cfg']
PACKAGE_DIRS = [PKG, 'resource', 'config']


def _setup_py_literals():
    """Module-level literal assignments of setup.py (CONSOLE_SCRIPTS, VERSION, ...), via ast."""
    tree = ast.parse((REPO / 'setup.py').read_text(), filename='setup.py')
    values = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 \
                and isinstance(node.targets[0], ast.Name):
            try:
                values[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    return values


SETUP = _setup_py_literals()
CONSOLE_SCRIPTS = SETUP.get('CONSOLE_SCRIPTS', [])
EXECUTABLES = [entry.split('=', 1)[0].strip() for entry in CONSOLE_SCRIPTS]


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
    exec_depends = {e.text.strip() for e in root.findall('exec_depend')}
    assert EXPECTED_EXEC_DEPENDS <= exec_depends, EXPECTED_EXEC_DEPENDS - exec_depends
    assert 'python3-pytest' in {e.text.strip() for e in root.findall('test_depend')}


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

def _colcon_executable():
    try:
        import colcon_core  # noqa: F401
    except ImportError:
        pytest.skip('colcon is not importable in this Python: pip install -r requirements-dev.txt')
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.is_file():
        pytest.skip(f'colcon_core is importable but {colcon} does not exist')
    return colcon


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """Build the package with colcon into <tmp>/install; returns (tmp, install_base)."""
    colcon = _colcon_executable()
    tmp = tmp_path_factory.mktemp('colcon')
    src = tmp / 'ws' / 'src' / PKG
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        shutil.copy2(REPO / name, src / name)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info')
    for name in PACKAGE_DIRS:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=ignore)

    env = dict(os.environ)
    env['COLCON_HOME'] = str(tmp / 'colcon_home')  # no user defaults.yaml / mixins
    env.pop('COLCON_DEFAULTS_FILE', None)
    cmd = [str(colcon), '--log-base', str(tmp / 'log'), 'build',
           '--base-paths', 'src',
           '--build-base', str(tmp / 'build'),
           '--install-base', str(tmp / 'install'),
           '--event-handlers', 'console_direct+']  # full output in the failure message
    proc = subprocess.run(cmd, cwd=tmp / 'ws', env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, f'colcon build failed:\n{proc.stdout}\n{proc.stderr}'
    return tmp, tmp / 'install'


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
    proc = subprocess.run([sys.executable, '-c', _LOOKUP, PKG, *EXECUTABLES], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _site_packages(install):
    found = sorted(glob.glob(str(install / PKG / 'lib' / 'python3.*' / 'site-packages')))
    assert len(found) == 1, f'expected one site-packages dir under {install / PKG}: {found}'
    return found[0]


@pytest.mark.colcon
def test_prefix_and_share(colcon_install, lookup):
    _, install = colcon_install
    prefix = Path(lookup['prefix'])
    assert prefix == install / PKG
    share = Path(lookup['share'])
    assert share == prefix / 'share' / PKG
    assert (share / 'package.xml').read_bytes() == (REPO / 'package.xml').read_bytes()
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    for yaml_file in sorted((REPO / 'config').glob('*.yaml')):
        installed = share / 'config' / yaml_file.name
        assert installed.is_file(), f'{yaml_file.name} not installed under {share / "config"}'
        assert installed.read_bytes() == yaml_file.read_bytes()


@pytest.mark.colcon
@pytest.mark.parametrize('exe', EXECUTABLES)
def test_ros2_run_finds_executable(lookup, exe):
    matches = lookup['matches'][exe]
    assert len(matches) == 1, f'ros2 run {PKG} {exe}: expected exactly one match, got {matches}'
    path = Path(matches[0])
    assert path.parent == Path(lookup['prefix']) / 'lib' / PKG
    assert path.is_file() and os.access(path, os.X_OK)


@pytest.mark.colcon
@pytest.mark.parametrize('exe', EXECUTABLES)
def test_installed_executable_help(colcon_install, exe):
    tmp, install = colcon_install
    site = _site_packages(install)
    path = install / PKG / 'lib' / PKG / exe
    assert path.is_file(), f'{path} missing'
    env = dict(os.environ, PYTHONPATH=site, AMENT_PREFIX_PATH=str(install / PKG))
    # The code that runs is the installed copy, not the repo's (the venv has an editable install;
    # cwd is outside the repo because `python -c` puts the cwd first on sys.path).
    where = subprocess.run([sys.executable, '-c', f'import {PKG}; print({PKG}.__file__)'],
                           cwd=tmp, env=env, capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    assert Path(where.stdout.strip()).is_relative_to(site), where.stdout
    proc = subprocess.run([str(path), '--help'], cwd=tmp, env=env, capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, \
        f'{exe} --help exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}'
    assert proc.stdout.strip(), f'{exe} --help printed nothing on stdout'


@pytest.mark.colcon
def test_shipped_weights_are_installed(colcon_install):
    """The learned matcher's checkpoints travel as package data (what `matcher: learned` loads)."""
    _, install = colcon_install
    shipped = sorted((REPO / PKG / 'weights').glob('*.pt'))
    if not shipped:
        pytest.skip('no checkpoint in dipr_ros/weights')
    site = Path(_site_packages(install))
    for w in shipped:
        installed = site / PKG / 'weights' / w.name
        assert installed.is_file(), f'{w.name} not installed under {installed.parent}'
        assert installed.stat().st_size == w.stat().st_size
        assert w.stat().st_size < 20e6  # the package-size budget of a checkpoint
