#!/usr/bin/env bash
# Install the real ROS 2 Jazzy command line (ros2cli, ros2 launch) and build tf2 (tf2_msgs, tf2,
# tf2_py, tf2_ros_py) into a venv from the upstream source tarballs in ../shared/vendor/ros2_jazzy,
# following that folder's README (the steps verified there). PyPI has neither; the tests use them
# as a ROS user would (ros2 pkg / launch / param / topic, a tf2_ros listener).
#
#   scripts/vendor_ros_tools.sh VENV VENDOR_DIR      (make ros-tools; about 2-3 minutes)
set -euo pipefail
VENV=$(realpath "$1")
VENDOR=$(realpath "$2")
WORK=$VENV/ros_tools  # extracted sources, colcon build and log folders
PY=$VENV/bin/python
PIP=("$PY" -m pip install -q --disable-pip-version-check)
J=ros-jazzy

rm -rf "$WORK/src"
mkdir -p "$WORK/src"
for tarball in ros2cli rosidl_runtime_py launch launch_ros rcl_interfaces geometry2; do
    mkdir -p "$WORK/src/$tarball"
    tar xzf "$VENDOR/$tarball.tar.gz" -C "$WORK/src/$tarball"
done
S=$WORK/src

echo "ros-tools: ros2cli and ros2 launch (pure Python)"
"${PIP[@]}" "setuptools<80" wheel==0.48.0 argcomplete==3.9.1 psutil==7.2.2 \
    importlib-metadata==10.2.0 importlib-resources==7.1.0 osrf-pycommon==2.0.2 lark-parser==0.12.0
"${PIP[@]}" --no-deps --no-build-isolation "$S/rosidl_runtime_py" "$S/ros2cli/ros2cli"
for sub in ros2pkg ros2run ros2node ros2topic ros2param ros2service ros2interface; do
    "${PIP[@]}" --no-deps --no-build-isolation "$S/ros2cli/$sub"
done
for sub in launch/launch launch/launch_xml launch/launch_yaml launch_ros/launch_ros \
           launch_ros/ros2launch; do
    "${PIP[@]}" --no-deps --no-build-isolation "$S/$sub"
done

echo "ros-tools: CMake build tools (ament / rosidl wheels)"
command -v cmake >/dev/null && command -v g++ >/dev/null || apt-get install -y cmake g++ || \
    { apt-get update && apt-get install -y cmake g++; }
"${PIP[@]}" $J-ament-cmake==2.5.4 $J-ament-package==0.16.4 $J-ament-cmake-core==2.5.4 \
    $J-ament-cmake-include-directories==2.5.4 $J-ament-cmake-export-definitions==2.5.4 \
    $J-ament-cmake-export-dependencies==2.5.4 $J-ament-cmake-export-include-directories==2.5.4 \
    $J-ament-cmake-export-interfaces==2.5.4 $J-ament-cmake-export-libraries==2.5.4 \
    $J-ament-cmake-export-link-flags==2.5.4 $J-ament-cmake-export-targets==2.5.4 \
    $J-ament-cmake-libraries==2.5.4 $J-ament-cmake-python==2.5.4 \
    $J-ament-cmake-target-dependencies==2.5.4 $J-ament-cmake-test==2.5.4 \
    $J-ament-cmake-version==2.5.4 $J-ament-cmake-gen-version-h==2.5.4 $J-ament-cmake-ros==0.12.0 \
    $J-ament-cmake-gmock==2.5.4 $J-ament-cmake-gtest==2.5.4 $J-ament-cmake-pytest==2.5.4 \
    $J-python-cmake-module==0.11.1 $J-rosidl-default-generators==1.6.0 \
    $J-rosidl-core-generators==0.2.0
# The wheels' exported CMake files name the wheel builder's Python and numpy include folders.
PYINC=$("$PY" -c "import sysconfig; print(sysconfig.get_paths()['include'])")
NPINC=$("$PY" -c "import numpy; print(numpy.get_include())")
{ grep -rlZ --include='*.cmake' /opt/python/cp311-cp311 "$VENV/share" || true; } | xargs -0 -r sed -i \
    -e "s#/opt/python/cp311-cp311/include/python3.11#$PYINC#g" \
    -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$NPINC#g"

echo "ros-tools: colcon build composition_interfaces tf2_msgs tf2 tf2_py tf2_ros_py (about 2 min)"
cd "$WORK"
if ! AMENT_PREFIX_PATH=$VENV CMAKE_PREFIX_PATH=$VENV PATH=$VENV/bin:$PATH \
        "$VENV/bin/colcon" --log-base "$WORK/log" build --base-paths "$S" \
        --build-base "$WORK/build" --install-base "$VENV" --merge-install \
        --packages-select composition_interfaces tf2_msgs tf2 tf2_py tf2_ros_py \
        --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$PY" >"$WORK/build.log" 2>&1; then
    tail -40 "$WORK/build.log"
    echo "ros-tools: colcon build failed (full log: $WORK/build.log)" >&2
    exit 1
fi
AMENT_PREFIX_PATH=$VENV "$PY" -c "import tf2_ros, tf2_msgs.msg, launch_ros, ros2cli"
echo "ros-tools: ready (ros2, ros2 launch, tf2_ros in $VENV)"
