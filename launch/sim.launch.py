"""ROS 2 launch file equivalent to `pam-actuator bringup --sim` (needs a full ROS 2 install).

composed:=rig|arm as `bringup --composed`: rig hosts valve_driver, sensor_bridge and the plant in
one process on an in-process bus (composed_rig), arm every node (composed_arm); no CAN bridge then.
Without it (composed:=none) every node is its own process and the CAN bus between them needs a
python-can-remote server first
(`python3 -m can_remote --interface=virtual --channel=pam -H 127.0.0.1 -p 54701`) or a SocketCAN
vcan0 with can_interface:=socketcan can_channel:=vcan0. valve_driver and sensor_bridge are
configured and activated by this launch (lifecycle; inside a composed process they autostart);
respawn:=true starts a process that exits again after respawn_delay seconds.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration

from launch import LaunchDescription
from pam_actuator_ros.bringup.launch_actions import composed_actions


def generate_launch_description():
    params = os.path.join(get_package_share_directory("pam_actuator_ros"), "config", "sim.yaml")
    args = [
        DeclareLaunchArgument("namespace", default_value="pam"),
        DeclareLaunchArgument("params_file", default_value=params),
        DeclareLaunchArgument("can_interface", default_value="remote"),
        DeclareLaunchArgument("can_channel", default_value="ws://127.0.0.1:54701/"),
        DeclareLaunchArgument("respawn", default_value="false"),
        DeclareLaunchArgument("respawn_delay", default_value="0.5"),
        DeclareLaunchArgument("composed", default_value="none", choices=["none", "rig", "arm"]),
    ]
    bus = {"can.interface": LaunchConfiguration("can_interface"), "can.channel": LaunchConfiguration("can_channel")}

    def nodes(context):  # which processes start depends on composed's value
        return composed_actions(context.launch_configurations.get("composed", "none"),
                                [LaunchConfiguration("params_file"), bus], LaunchConfiguration("namespace"),
                                LaunchConfiguration("respawn"), LaunchConfiguration("respawn_delay"))
    return LaunchDescription(args + [OpaqueFunction(function=nodes)])
