"""Start the mocap_nodes graph on a full ROS 2 install.

    ros2 launch mocap_nodes mocap.launch.py image:=/camera/image_raw camera_info:=/camera/camera_info

Thin on purpose: the argument -> parameter/remapping logic is ``mocap_nodes.launch_config``
(tested without launch_ros). Arguments and their defaults: ``launch_config.LAUNCH_ARGUMENTS``.
Without launch_ros, ``mocap-bringup`` runs the same node set in one process.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from ament_index_python.packages import get_package_share_directory
from mocap_nodes import launch_config as lc


def _nodes(context, *_, **__):
    values = {k: LaunchConfiguration(k).perform(context) for k in lc.LAUNCH_ARGUMENTS}
    args = lc.parse_launch_args(values)
    share = get_package_share_directory(lc.PACKAGE)
    specs = lc.node_specs(args, share_dir=share)
    rsp = lc.robot_state_publisher_spec(args)
    actions = [LogInfo(msg=f"mocap_nodes: warning: {w}") for w in lc.config_warnings(args)]
    actions.append(LogInfo(msg="mocap_nodes: starting " + ", ".join(s.name for s in specs)))
    for s in specs + ([rsp] if rsp else []):
        # strings stay strings (launch_ros would read e.g. a topic "yes" or a URDF as YAML)
        params = {k: ParameterValue(v, value_type=str) if isinstance(v, str) else v for k, v in s.parameters.items()}
        actions.append(Node(package=s.package, executable=s.executable, name=s.name, output="screen",
                            parameters=list(s.parameter_files) + [params],
                            remappings=list(s.remappings),
                            additional_env=dict(s.environment)))
    return actions


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(k, default_value=d, description=desc)
         for k, (d, desc) in lc.LAUNCH_ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
