# Two commands: `make run` and `make test`. Both create .venv with the pinned dependencies when it
# is missing (or when the requirement files or setup.py/setup.cfg change). Also: `make lint` (ruff
# check and format check), `make format`, `make test-fast` (the tests that need neither ROS, the
# learned network nor much time).

SHELL := /bin/bash
.DEFAULT_GOAL := run

# The ROS wheels are cp311: prefer python3.11 when it is on PATH.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := $(CURDIR)/.venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.stamp
LAYOUT_STAMP := $(VENV)/.layout_stamp
# what scripts/venv_layout.py copies (setup.py's data_files; the folders for files added / removed)
PACKAGE_DATA := package.xml resource/dipr_ros config launch rviz $(wildcard config/*.yaml launch/*.launch.py rviz/*.rviz)

# One random domain per make invocation (override: make test TEST_ROS_DOMAIN_ID=42).
ifndef TEST_ROS_DOMAIN_ID
TEST_ROS_DOMAIN_ID := $(shell echo $$((RANDOM % 100 + 1)))
endif

# The ROS wheels do not set AMENT_PREFIX_PATH themselves.
RUN_ENV := AMENT_PREFIX_PATH=$(VENV)
TEST_ENV := $(RUN_ENV) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$(TEST_ROS_DOMAIN_ID) PYTHONHASHSEED=0

.PHONY: venv ros-tools run lint format test test-fast test-numerics bench bench-realtime clean distclean

venv: $(STAMP) $(LAYOUT_STAMP)

# 1. the venv and the pinned dependencies;
# 2. the package itself, editable (PEP 660: --use-pep517 so that pip never falls back to
#    `setup.py develop`, which would honour setup.cfg's [develop] script_dir and put the console
#    scripts in .venv/lib/dipr_ros instead of .venv/bin).
$(STAMP): requirements.txt requirements-dev.txt setup.py setup.cfg package.xml
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install -r requirements-dev.txt
	$(VPY) -m pip install --no-deps --no-build-isolation --use-pep517 -e .
	touch $@

# 3. what the editable install leaves out and a colcon install has, so that `ros2 run / pkg /
#    launch` find the package with AMENT_PREFIX_PATH=.venv: every console script of setup.py as an
#    executable in .venv/lib/dipr_ros/ (beside .venv/bin/<script>), and its data_files (the ament
#    index marker, share/dipr_ros/{package.xml,config,launch,rviz}) as copies, re-made whenever one of
#    them changes (or one is added or removed: the folders are prerequisites too).
$(LAYOUT_STAMP): $(STAMP) scripts/venv_layout.py setup.py $(PACKAGE_DATA)
	$(VPY) scripts/venv_layout.py $(VENV)
	touch $@

# The real ROS 2 tools a user has (ros2cli, ros2 launch, tf2_ros), which PyPI does not carry:
# installed / built into .venv from the upstream tarballs in ../shared/vendor/ros2_jazzy (about
# 2-3 minutes, once per .venv). Without that folder the tests that need them skip themselves.
VENDOR := $(abspath $(CURDIR)/../shared/vendor/ros2_jazzy)
ROS_TOOLS_STAMP := $(VENV)/.ros_tools_stamp

ros-tools: venv
	@if [ -d "$(VENDOR)" ]; then $(MAKE) --no-print-directory $(ROS_TOOLS_STAMP); else \
		echo "ros-tools: skipped: $(VENDOR) not found, so ros2cli / ros2 launch / tf2 are not" \
		     "installed and the tests that need them are skipped"; fi

$(ROS_TOOLS_STAMP): scripts/vendor_ros_tools.sh $(wildcard $(VENDOR)/*.tar.gz) | $(STAMP)
	bash scripts/vendor_ros_tools.sh $(VENV) $(VENDOR)
	touch $@

# The live demo: a simulated drive published to register_node (a subprocess) over loopback DDS.
# The offline version without ROS is `.venv/bin/dipr_demo`.
run: venv
	$(RUN_ENV) $(VPY) -m dipr_ros.ros.live_demo

# ruff (pinned in requirements-dev.txt; settings in pyproject.toml)
LINT_PATHS := dipr_ros test benchmarks launch scripts setup.py

lint: venv
	$(VPY) -m ruff check $(LINT_PATHS)
	$(VPY) -m ruff format --check $(LINT_PATHS)

format: venv
	$(VPY) -m ruff format $(LINT_PATHS)

test: venv ros-tools
	$(TEST_ENV) $(VPY) -m pytest -q test

# The numerics tier alone (make test runs it too): the tests marked `numerics` on every CPU kernel
# path this machine can be forced onto (MKL_CBWR, ATEN_CPU_CAPABILITY, NUMBA_CPU_NAME:
# benchmarks/kernel_paths.py), and the dev poses across those paths.
test-numerics: venv
	$(TEST_ENV) $(VPY) -m pytest -q test/test_numerics.py test/test_kernel_paths.py

# markers (setup.cfg): slow, ros, learned, timing, numerics; about a minute on a 2-core machine
test-fast: venv
	$(TEST_ENV) $(VPY) -m pytest -q test -m "not slow and not ros and not learned"

# `make bench` (not part of `make test` / CI): DIPR against the registration tools users would
# pick instead (small_gicp, KISS-ICP, Open3D), scan odometry and the ablations, in a venv of its
# own (.venv-anchors) so that the anchors never enter .venv. Open3D needs libusb-1.0-0 from Debian.
# torch first, pinned like requirements.txt (a CPU wheel on local disk); the package itself runs
# from the work tree (PYTHONPATH). Extra flags: make bench BENCH_ARGS="--quick".
ANCHORS_PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
ANCHORS_VENV := $(CURDIR)/.venv-anchors
APY := $(ANCHORS_VENV)/bin/python
ANCHORS_STAMP := $(ANCHORS_VENV)/.stamp
ANCHOR_PACKAGES := kiss-icp==1.3.0 small-gicp==1.0.1 open3d==0.20.0 matplotlib
# the core's own pins from requirements.txt (numpy, scipy, PyYAML, rosbags; not the ROS wheels)
ANCHOR_CORE_PINS := $(shell grep -iE '^(numpy|scipy|numba|llvmlite|pyyaml|rosbags)==' requirements.txt)
BENCH_ARGS ?=

$(ANCHORS_STAMP): requirements.txt Makefile
	dpkg -s libusb-1.0-0 >/dev/null 2>&1 || apt-get install -y libusb-1.0-0 || \
		{ apt-get update && apt-get install -y libusb-1.0-0; }
	test -x $(APY) || $(ANCHORS_PYTHON) -m venv $(ANCHORS_VENV)
	$(APY) -m pip install torch==2.13.0
	$(APY) -m pip install $(ANCHOR_CORE_PINS)
	$(APY) -m pip install $(ANCHOR_PACKAGES)
	touch $@

bench: $(ANCHORS_STAMP)
	PYTHONPATH=$(CURDIR) $(APY) benchmarks/bench_compare.py $(BENCH_ARGS)

# `make bench-realtime`: the real-time front-end benchmark (DIPR consecutive mode beside KISS-ICP
# and small_gicp, quiet and beside a CPU hog; the live node; pair mode). It runs from
# .venv-anchors; the node part needs rclpy and runs in .venv. Extra flags:
# make bench-realtime REALTIME_ARGS="--no-node --sim-scans 300".
REALTIME_ARGS ?=

bench-realtime: $(STAMP) $(ANCHORS_STAMP)
	$(RUN_ENV) PYTHONPATH=$(CURDIR) $(APY) benchmarks/bench_realtime.py $(REALTIME_ARGS)

clean:
	rm -rf build install log .pytest_cache *.egg-info
	find . -path ./.venv -prune -o -path ./.venv-anchors -prune -o -path ./.git -prune -o \
		\( -name __pycache__ -o -name .pytest_cache \) -type d -print0 | xargs -0 rm -rf

distclean: clean
	rm -rf $(VENV) $(ANCHORS_VENV)
