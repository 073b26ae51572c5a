"""position_controller as a process: pressure commands on each joint_states sample (stamped with
the sample's stamp), watchdog, recovery."""
from __future__ import annotations

import math

import rclpy  # noqa: E402,F401  (a missing ROS install fails here, never skips)
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from test_control_harness import Harness, start, stop  # noqa: E402

ATM = 101325.0


def test_pressure_commands_watchdog_and_bumpless_recovery(bin_dir):
    # no physics joins the pressures fed here to the angle: the torque check would (rightly) object
    proc = start(bin_dir, "position_controller", "watchdog_timeout:=0.1", "torque_check.threshold:=0.0")
    h = Harness()
    try:
        n = h.node
        cmds, diags, js_pub, p_pubs, sp_pub = h.controller_io()
        state = {"joint": True, "pos": 0.0, "bad": None, "stamps": set()}

        def tick():
            for pub in p_pubs:
                pub.publish(FluidPressure(fluid_pressure=380e3 + ATM))
            if state["bad"] is not None:
                js_pub.publish(state["bad"])
            if state["joint"]:
                msg = JointState(name=["pam_joint"], position=[state["pos"]], velocity=[0.0])
                msg.header.stamp = n.get_clock().now().to_msg()
                state["stamps"].add(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
                js_pub.publish(msg)

        n.create_timer(0.005, tick)
        # before any set-point: it holds the measured state (commands = measured pressures)
        assert h.spin_until(lambda: len(cmds) > 20)
        assert all(abs(c[3] - (380e3 + ATM)) < 1.0 for c in cmds[:10])
        assert all(c[1] in state["stamps"] for c in cmds)  # each command answers one sample
        n.create_timer(0.2, lambda: sp_pub.publish(
            Float64MultiArray(data=[0.3, 466e3 + ATM, 250e3 + ATM, 0.0, 20.0, 0.0])))
        # the set-point asks for more pressure in muscle 1, less in muscle 2 (shaped, bounded)
        assert h.spin_until(lambda: any(c[2] == 1 and c[3] > 430e3 + ATM for c in cmds)
                            and any(c[2] == 2 and c[3] < 300e3 + ATM for c in cmds)), cmds[-4:]
        assert all(ATM <= c[3] <= 600e3 + ATM for c in cmds)  # never beyond 0…p_max (gauge)
        # joint_states stop: no more commands (the driver closes the valves), ERROR
        state["joint"] = False
        last_sent = max(state["stamps"])
        assert h.spin_until(lambda: diags and diags[-1] and diags[-1][0] == DiagnosticStatus.ERROR)
        k = len(cmds)
        h.spin_for(0.3)
        # a command sent before the watchdog tripped can arrive after its ERROR (another topic: beside
        # two CPU hogs 2 did, fresh-clone run LA); each answers a sample sent before the stop, once
        assert all(c[1] <= last_sent for c in cmds[k:]), cmds[k:]
        assert len({(c[1], c[2]) for c in cmds}) == len(cmds), "a sample answered twice"
        k = len(cmds)
        h.spin_for(0.3)
        assert len(cmds) == k
        # data returns: restarts from the measured state (bumpless) and commands again
        state["joint"], state["pos"] = True, 0.1
        assert h.spin_until(lambda: len(cmds) > k + 2)
        first = [c for c in cmds[k:k + 2]]
        assert all(abs(c[3] - (380e3 + ATM)) < 5e3 for c in first), first
        assert h.spin_until(lambda: diags and diags[-1] and diags[-1][0] != DiagnosticStatus.ERROR)
        # invalid samples are rejected and counted; the loop keeps running
        state["bad"] = JointState(name=["other_joint"], position=[0.2])
        assert h.spin_until(lambda: diags and diags[-1] and int(diags[-1][2].get("rejected.joint_states", 0)) > 0)
        state["bad"] = JointState(name=["pam_joint"], position=[math.nan])
        h.spin_for(1.2)
        assert diags[-1][0] != DiagnosticStatus.ERROR
        assert float(diags[-1][2]["rate_hz"]) > 0
    finally:
        h.close()
        out = stop(proc)
    assert "Traceback" not in out, out
