"""ROS 2 launch file equivalent to `pam-actuator bringup --hardware` (SocketCAN can0, real devices).

valve_driver and sensor_bridge are configured and activated by this launch (lifecycle);
respawn:=true starts a node that exits again after respawn_delay seconds.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

from launch import LaunchDescription
from pam_actuator_ros.bringup.launch_actions import node_actions
from pam_actuator_ros.nodes.registry import HARDWARE_NODES  # the package's one node list


def generate_launch_description():
    params = os.path.join(get_package_share_directory("pam_actuator_ros"), "config", "hardware.yaml")
    args = [DeclareLaunchArgument("namespace", default_value="pam"),
            DeclareLaunchArgument("params_file", default_value=params),
            DeclareLaunchArgument("respawn", default_value="false"),
            DeclareLaunchArgument("respawn_delay", default_value="0.5")]
    nodes = node_actions(HARDWARE_NODES, [LaunchConfiguration("params_file")], LaunchConfiguration("namespace"),
                         LaunchConfiguration("respawn"), LaunchConfiguration("respawn_delay"))
    return LaunchDescription(args + nodes)
