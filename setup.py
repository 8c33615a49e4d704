"""ament_python packaging of dipr_ros (built by colcon, or installed editable into .venv by make)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE_NAME = 'dipr_ros'
VERSION = '0.2.0'  # also in package.xml and dipr_ros/__init__.py (test_package_layout checks)

# The one list of executables. test/test_package_layout.py reads it with ast, so keep it a
# literal list of 'name = module:function' strings.
CONSOLE_SCRIPTS = [
    'dipr_eval = dipr_ros.tools.eval:main',
    'dipr_demo = dipr_ros.tools.demo:main',
    'register_node = dipr_ros.ros.node_main:main',
    'dipr_replay = dipr_ros.tools.replay:main',
    'dipr_play = dipr_ros.tools.play:main',
    'dipr_train = dipr_ros.tools.train:main',
    'dipr_batch = dipr_ros.tools.batch:main',
]

setup(
    name=PACKAGE_NAME,
    version=VERSION,
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks', 'benchmarks.*']),
    # Patterns that match nothing are ignored, so these are safe before any weights exist.
    package_data={PACKAGE_NAME: ['weights/*.pt', 'weights/*.md', 'weights/*.jsonl', '*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE_NAME]),
        ('share/' + PACKAGE_NAME, ['package.xml']),
        ('share/' + PACKAGE_NAME + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + PACKAGE_NAME + '/launch', sorted(glob('launch/*.launch.py'))),
        ('share/' + PACKAGE_NAME + '/rviz', sorted(glob('rviz/*.rviz'))),
    ],
    # What the package needs at run time besides ROS: a plain `pip install .` gets a working core
    # and tools. The ROS 2 wheels (rclpy, the message packages) are not here: in a ROS workspace
    # ament / rosdep provide them (package.xml), and `make venv` installs them from
    # requirements.txt, where every version is pinned (it installs this package with --no-deps).
    install_requires=[
        'numpy',
        'scipy',
        'numba',
        'torch',
        'PyYAML',
        'rosbags',
        'matplotlib',
        'pypcd4',
        'plyfile',
    ],
    zip_safe=False,
    maintainer='dipr_ros maintainers',
    maintainer_email='maintainers@users.noreply.diprros.example',
    description='DIPR point cloud registration (AAAI 2025) for ROS 2 Jazzy, with a ROS-free core.',
    license='Apache-2.0',
    # Not tests_require: with it, `colcon test` collects 0 tests.
    # batch: dipr_batch's engine (Dask distributed; pinned as in requirements-dev.txt, which
    # `make venv` / `make test` install)
    extras_require={'test': ['pytest'], 'batch': ['dask==2026.8.0', 'distributed==2026.8.0']},
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
