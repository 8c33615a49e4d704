"""Start register_node.

    ros2 launch dipr_ros register_node.launch.py [mode:=pair] [preset:=3dmatch]
        [params_file:=FILE] [namespace:=/robot1] [points_topic:=/velodyne_points]
        [source_topic:=T] [target_topic:=T] [base_frame:=base_link] [use_sim_time:=true]
        [rviz:=true] [rviz_config:=FILE]

Parameters come from `params_file` (default: the installed config/register_node.yaml); mode,
preset, base_frame and use_sim_time, when given, override it. The *_topic arguments remap the
node's input topics (relative names resolve in `namespace`). `rviz:=true` also starts rviz2 (from
a ROS install; the PyPI wheels have none) with `rviz_config` (default: the installed
rviz/dipr_ros.rviz, the root namespace's topics).
"""

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

ARGUMENTS = (  # name, default, description
    ("mode", "", "consecutive or pair (empty: the params file's)"),
    ("preset", "", "kitti, 3dmatch, 3dlomatch or a preset YAML path (empty: the params file's)"),
    (
        "params_file",
        PathJoinSubstitution([FindPackageShare("dipr_ros"), "config", "register_node.yaml"]),
        "parameters file",
    ),
    ("namespace", "", "namespace of the node and its topics"),
    ("points_topic", "points", "consecutive mode: the input clouds"),
    ("source_topic", "source_points", "pair mode: the clouds to register"),
    ("target_topic", "target_points", "pair mode: the clouds to register into"),
    ("base_frame", "", "REP 105 base frame (empty: the params file's)"),
    ("use_sim_time", "", "true: the node's clock is /clock (empty: the params file's)"),
    ("rviz", "false", "true: also start rviz2 with rviz_config"),
    (
        "rviz_config",
        PathJoinSubstitution([FindPackageShare("dipr_ros"), "rviz", "dipr_ros.rviz"]),
        "RViz2 config of the rviz2 started with rviz:=true",
    ),
)
TRUE = ("true", "1", "yes")
OVERRIDES = ("mode", "preset", "base_frame")  # string parameters set when the argument is given


def _register_node(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    overrides = {name: arg[name] for name in OVERRIDES if arg[name]}
    if arg["use_sim_time"]:
        overrides["use_sim_time"] = arg["use_sim_time"].lower() in TRUE
    viewer = []
    if arg["rviz"].lower() in TRUE:
        viewer = [
            Node(package="rviz2", executable="rviz2", arguments=["-d", arg["rviz_config"]], output="screen")
        ]
    return [
        Node(
            package="dipr_ros",
            executable="register_node",
            name="register_node",
            namespace=arg["namespace"],
            output="screen",
            parameters=[arg["params_file"], overrides],
            remappings=[
                ("points", arg["points_topic"]),
                ("source_points", arg["source_topic"]),
                ("target_points", arg["target_topic"]),
            ],
        )
    ] + viewer


def generate_launch_description():
    return LaunchDescription(
        [
            DeclareLaunchArgument(name, default_value=default, description=description)
            for name, default, description in ARGUMENTS
        ]
        + [OpaqueFunction(function=_register_node)]
    )
