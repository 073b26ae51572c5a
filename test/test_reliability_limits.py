"""Limits (design.md, safety invariants):
- a measured pressure above position_controller's ``pressure_limit`` (640 kPa gauge) vents that
  muscle: its outlet bit is commanded, its inlet never, whatever the set-point asks; below the
  limit it is regulated again. Standalone position_controller with fake pressures (the plausibility
  check is off: fake pressures do not follow the valves);
- a target outside the angle limits (rig max_angle_rad 0.6109) is rejected and counted
  (``rejected.target_angle``) by stiffness_manager and feedforward, and the last valid set-point
  stays in force (design.md; the issue says "clamped" — design.md's contract wins).
"""
from __future__ import annotations

import pytest

pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Float64, Float64MultiArray, UInt8  # noqa: E402

from test_control_harness import Harness, diag_values, start, stop  # noqa: E402

ATM = 101325.0
LIMIT = 640e3
MAX_ANGLE = 0.6109
M1_IN, M1_OUT = 0x1, 0x2


def test_pressure_above_limit_vents_that_muscle(bin_dir):
    proc = start(bin_dir, "position_controller", "plausibility.timeout:=0.0", "watchdog_timeout:=0.2")
    h = Harness()
    try:
        n = h.node
        cmds = []
        n.create_subscription(UInt8, "valves/command", lambda m: cmds.append(m.data), 1000)
        js_pub = n.create_publisher(JointState, "joint_states", 10)
        p_pubs = [n.create_publisher(FluidPressure, f"muscle_{i}/pressure", 10) for i in (1, 2)]
        sp_pub = n.create_publisher(Float64MultiArray, "feedforward/set_point", 10)
        state = {"p1": 660e3}  # gauge, above the limit; the set-point asks for 590 kPa

        def tick():
            for pub, p in zip(p_pubs, (state["p1"], 300e3)):
                pub.publish(FluidPressure(fluid_pressure=p + ATM))
            js_pub.publish(JointState(name=["pam_joint"], position=[0.0], velocity=[0.0]))

        n.create_timer(0.005, tick)
        n.create_timer(0.1, lambda: sp_pub.publish(
            Float64MultiArray(data=[0.0, 590e3 + ATM, 300e3 + ATM, 0.0, 100.0, 0.0])))
        assert h.spin_until(lambda: len(cmds) > 50), "no commands"
        k = len(cmds)
        h.spin_for(0.5)
        over = cmds[k:]
        vented = sum(1 for c in over if c & M1_OUT) / len(over)
        print(f"\n[limits] p1 = 660 kPa > {LIMIT / 1e3:.0f} kPa: outlet 1 commanded in {vented:.0%} of {len(over)} commands")
        assert over and all(c & M1_OUT and not c & M1_IN for c in over), sorted(set(over))
        state["p1"] = 400e3  # below the limit, below the set-point: filled again
        k = len(cmds)
        assert h.spin_until(lambda: any(c & M1_IN for c in cmds[k:])), sorted(set(cmds[k:]))
        assert all(not (c & 1 and c & 2) and not (c & 4 and c & 8) for c in cmds)
    finally:
        h.close()
        out = stop(proc)
    assert "Traceback" not in out, out


@pytest.mark.parametrize("node", ["feedforward", "stiffness_manager"])
def test_target_outside_angle_limits_rejected_and_counted(bin_dir, node):
    proc = start(bin_dir, node, "publish_rate:=50.0")
    h = Harness()
    try:
        n = h.node
        diags, set_points = [], []
        n.create_subscription(DiagnosticArray, "/diagnostics",
                              lambda m: diags.append(diag_values(m, f"/pam/{node}")), 10)
        n.create_subscription(Float64MultiArray, "feedforward/set_point", lambda m: set_points.append(list(m.data)), 100)
        pub = n.create_publisher(Float64, "target_angle", 10)
        assert h.spin_until(lambda: pub.get_subscription_count() > 0), "node did not subscribe"
        pub.publish(Float64(data=0.3))  # valid
        h.spin_for(0.3)
        bad = [MAX_ANGLE + 0.01, 0.7, -0.65, 1.2, -3.0]
        k = len(set_points)
        for v in bad:
            pub.publish(Float64(data=v))
            h.spin_for(0.05)

        def counted():
            d = next((d for d in reversed(diags) if d), None)
            return d is not None and int(d[2].get("rejected.target_angle", 0)) >= len(bad)
        assert h.spin_until(counted, 10), f"rejections not counted: {diags[-1:]}"
        d = next(d for d in reversed(diags) if d)
        count = int(d[2]["rejected.target_angle"])
        assert count == len(bad)
        if node == "feedforward":
            h.spin_for(0.3)
            angles = {round(sp[0], 6) for sp in set_points[k:]}
            assert angles == {0.3}, f"set-point angle changed: {angles}"  # the last valid one stays
        print(f"\n[limits] {node}: {len(bad)} targets beyond ±{MAX_ANGLE} rad -> rejected.target_angle = {count}")
    finally:
        h.close()
        out = stop(proc)
    assert "Traceback" not in out, out
