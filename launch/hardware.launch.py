"""ROS 2 launch file equivalent to `pam-actuator bringup --hardware` (SocketCAN can0, real devices)."""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from pam_actuator_ros.nodes.registry import HARDWARE_NODES  # the package's one node list


def generate_launch_description():
    params = os.path.join(get_package_share_directory("pam_actuator_ros"), "config", "hardware.yaml")
    args = [DeclareLaunchArgument("namespace", default_value="pam"),
            DeclareLaunchArgument("params_file", default_value=params)]
    nodes = [Node(package="pam_actuator_ros", executable=n, name=n, namespace=LaunchConfiguration("namespace"),
                  parameters=[LaunchConfiguration("params_file")], output="screen")
             for n in HARDWARE_NODES]
    return LaunchDescription(args + nodes)
