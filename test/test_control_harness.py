"""Shared helpers of the control node tests: start a node as a subprocess, and a test node of
our own (own rclpy context, EventsExecutor spun with timeouts)."""
from __future__ import annotations

import subprocess
import time

import rclpy
from rclpy.context import Context
from rclpy.experimental import EventsExecutor

from pam_actuator_ros.bringup.graph import interrupt


def start(bin_dir, name, *params):
    args = [str(bin_dir / name), "--ros-args"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop(proc):
    interrupt(proc)
    return proc.stdout.read() if proc.stdout else ""


class Harness:
    def __init__(self):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("control_test_harness", namespace="/pam", context=self.ctx)
        self.ex = EventsExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def spin_until(self, cond, timeout=15.0) -> bool:
        """Spin until cond() is true or the (generous) timeout passes; returns cond()."""
        deadline = time.monotonic() + timeout
        while not cond() and time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.01)
        return bool(cond())

    def spin_for(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.01)

    def controller_io(self):
        """The position controller's wiring seen from here: its pressure commands as
        (arrival monotonic time, stamp [s], muscle, absolute Pa) and its diagnostics as they arrive
        (lists), and publishers of joint_states, the two muscle pressures and the feed-forward
        set-point."""
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import FluidPressure, JointState
        from std_msgs.msg import Float64MultiArray
        n = self.node
        cmds, diags = [], []
        for i in (1, 2):
            n.create_subscription(FluidPressure, f"muscle_{i}/pressure_command", lambda m, i=i: cmds.append(
                (time.monotonic(), m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, i, m.fluid_pressure)), 100)
        n.create_subscription(DiagnosticArray, "/diagnostics",
                              lambda m: diags.append(diag_values(m, "/pam/position_controller")), 10)
        return (cmds, diags, n.create_publisher(JointState, "joint_states", 10),
                [n.create_publisher(FluidPressure, f"muscle_{i}/pressure", 10) for i in (1, 2)],
                n.create_publisher(Float64MultiArray, "feedforward/set_point", 10))

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def diag_values(msg, name):
    """{key: value} and level of the status called ``name`` in a DiagnosticArray, or None."""
    for st in msg.status:
        if st.name == name:
            return st.level, st.message, {kv.key: kv.value for kv in st.values}
    return None
