"""position_controller as a process: valve commands on each joint_states sample, watchdog, recovery."""
from __future__ import annotations

import math

import pytest

pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from test_control_harness import Harness, start, stop  # noqa: E402

ATM = 101325.0


def test_commands_watchdog_and_bumpless_recovery(bin_dir):
    proc = start(bin_dir, "position_controller", "watchdog_timeout:=0.1",
                 "plausibility.timeout:=0.0")  # the fake pressures below do not follow the valves
    h = Harness()
    try:
        n = h.node
        cmds, diags, js_pub, p_pubs, sp_pub = h.controller_io()
        state = {"joint": True, "pos": 0.0, "bad": None}

        def tick():
            for pub in p_pubs:
                pub.publish(FluidPressure(fluid_pressure=380e3 + ATM))
            if state["bad"] is not None:
                js_pub.publish(state["bad"])
            if state["joint"]:
                js_pub.publish(JointState(name=["pam_joint"], position=[state["pos"]], velocity=[0.0]))

        n.create_timer(0.005, tick)
        n.create_timer(0.2, lambda: sp_pub.publish(
            Float64MultiArray(data=[0.3, 466e3 + ATM, 250e3 + ATM, 0.0, 20.0, 0.0])))
        # the set-point asks for more pressure in muscle 1, less in muscle 2: inlet 1 / outlet 2
        assert h.spin_until(lambda: any(c & 0x1 for c in cmds) and any(c & 0x8 for c in cmds)), \
            f"no valve activity; got {sorted(set(cmds))}"
        assert all(not (c & 1 and c & 2) and not (c & 4 and c & 8) for c in cmds)
        # joint_states stop: all valves closed, ERROR
        state["joint"] = False
        assert h.spin_until(lambda: diags and diags[-1] and diags[-1][0] == DiagnosticStatus.ERROR)
        k = len(cmds)
        h.spin_for(0.3)
        assert cmds[-1] == 0 and all(c == 0 for c in cmds[k:])
        # data returns: restarts from the measured state and is active again
        state["joint"], state["pos"] = True, 0.1
        k = len(cmds)
        assert h.spin_until(lambda: any(c != 0 for c in cmds[k:]))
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
