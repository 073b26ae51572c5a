"""pam_actuator_ros: rotary actuator of two antagonistic pneumatic muscles on ROS 2.

Pure core (no ROS imports): ``model`` (static muscle model, kinematics, inverse map),
``bus`` (CANopen codec and devices), ``plant`` (simulated physics), ``control`` (control laws).
Thin rclpy adapters live in ``nodes``; the user-facing CLI ``pam-actuator`` in ``cli``.
"""
