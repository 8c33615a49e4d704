<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dipr_ros</name>
  <version>0.2.0</version>
  <description>
    DIPR (Efficient Point Cloud Registration via Dynamic Iteration, AAAI 2025) as a ROS 2 Jazzy
    package: a ROS-free registration core, the register_node node (with a launch file), a LiDAR
    simulator and command-line tools.
  </description>
  <maintainer email="maintainers@users.noreply.diprros.example">dipr_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- everything the code imports (test/test_package_layout.py checks both ways) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>tf2_ros_py</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-rosbags</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- scan folders (dipr_ros.io.readers): .ply via plyfile, .pcd via pypcd4. python3-pypcd4 has
       no rosdep key yet: install it with pip (pypcd4==1.5.1, requirements.txt), e.g.
       PIP_BREAK_SYSTEM_PACKAGES=1 pip install pypcd4==1.5.1, before rosdep/colcon -->
  <exec_depend>python3-plyfile</exec_depend>
  <exec_depend>python3-pypcd4</exec_depend>
  <!-- dipr_batch's engine, Dask distributed: optional. Only dipr_batch imports it, and only when it
       runs on Dask (its inline engine needs neither); pip install '.[batch]' pins dask / distributed
       2026.8.0 (setup.py), as requirements-dev.txt does for make venv / make test. The Debian /
       Ubuntu packages are older releases than that pin. -->
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-distributed</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
