"""max_sample_age: the controller does not act on joint_states samples that arrive too old."""
from __future__ import annotations

from builtin_interfaces.msg import Time
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64MultiArray
from test_control_harness import Harness, start, stop

ATM = 101325.0


def test_old_samples_get_no_pressure_command_and_are_counted(bin_dir):
    """The valve driver holds the last pressures meanwhile (its own command timeout bounds that)."""
    proc = start(bin_dir, "position_controller", "max_sample_age:=0.02", "watchdog_timeout:=0.2")
    h = Harness()
    try:
        n = h.node
        cmds, diags, js_pub, p_pubs, sp_pub = h.controller_io()
        state = {"age_ns": 0}

        def tick():
            for pub in p_pubs:
                pub.publish(FluidPressure(fluid_pressure=380e3 + ATM))
            now = n.get_clock().now().nanoseconds - state["age_ns"]
            js = JointState(name=["pam_joint"], position=[0.0], velocity=[0.0])
            js.header.stamp = Time(sec=now // 1_000_000_000, nanosec=now % 1_000_000_000)
            js_pub.publish(js)

        n.create_timer(0.005, tick)
        n.create_timer(0.2, lambda: sp_pub.publish(
            Float64MultiArray(data=[0.3, 466e3 + ATM, 250e3 + ATM, 0.0, 20.0, 0.0])))
        # fresh samples: a pressure command for each (muscle 1 rising towards the set-point)
        assert h.spin_until(lambda: any(c[2] == 1 and c[3] > 390e3 + ATM for c in cmds)), cmds[-2:]
        state["age_ns"] = 100_000_000  # samples now arrive 100 ms old
        h.spin_for(0.3)
        k = len(cmds)
        h.spin_for(0.5)
        assert len(cmds) == k, "acted on old samples"
        assert h.spin_until(lambda: diags and diags[-1] and int(diags[-1][2].get("late_samples", 0)) > 10)
        state["age_ns"] = 0  # fresh again: commands resume
        assert h.spin_until(lambda: len(cmds) > k + 10)
    finally:
        h.close()
        out = stop(proc)
    assert "Traceback" not in out, out
