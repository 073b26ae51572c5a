"""ROS 2 launch file equivalent to `pam-actuator bringup --sim` (needs a full ROS 2 install).

The CAN bus between processes: start a python-can-remote server first
(`python3 -m can_remote --interface=virtual --channel=pam -H 127.0.0.1 -p 54701`) or use a
SocketCAN vcan0 and pass can_interface:=socketcan can_channel:=vcan0. valve_driver and
sensor_bridge are configured and activated by this launch (lifecycle); respawn:=true starts a
node that exits again after respawn_delay seconds.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

from launch import LaunchDescription
from pam_actuator_ros.bringup.launch_actions import node_actions
from pam_actuator_ros.nodes.registry import NODES  # the package's one node list


def generate_launch_description():
    params = os.path.join(get_package_share_directory("pam_actuator_ros"), "config", "sim.yaml")
    args = [
        DeclareLaunchArgument("namespace", default_value="pam"),
        DeclareLaunchArgument("params_file", default_value=params),
        DeclareLaunchArgument("can_interface", default_value="remote"),
        DeclareLaunchArgument("can_channel", default_value="ws://127.0.0.1:54701/"),
        DeclareLaunchArgument("respawn", default_value="false"),
        DeclareLaunchArgument("respawn_delay", default_value="0.5"),
    ]
    bus = {"can.interface": LaunchConfiguration("can_interface"), "can.channel": LaunchConfiguration("can_channel")}
    nodes = node_actions(NODES, [LaunchConfiguration("params_file"), bus], LaunchConfiguration("namespace"),
                         LaunchConfiguration("respawn"), LaunchConfiguration("respawn_delay"))
    return LaunchDescription(args + nodes)
