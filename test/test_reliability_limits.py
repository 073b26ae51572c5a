"""Limits (the safety invariants). The over-pressure vent is the valve driver's now (its
pressure loop): test_valve_driver_pressure.py.
- a target outside the angle limits (rig max_angle_rad 0.6109) is rejected and counted
  (``rejected.target_angle``) by stiffness_manager and feedforward, and the last valid set-point
  stays in force (the interface contract).
"""
from __future__ import annotations

import pytest
import rclpy  # noqa: E402,F401  (a missing ROS install fails here, never skips)
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from std_msgs.msg import Float64, Float64MultiArray  # noqa: E402
from test_control_harness import Harness, diag_values, start, stop  # noqa: E402

MAX_ANGLE = 0.6109


@pytest.mark.parametrize("node", ["feedforward", "stiffness_manager"])
def test_target_outside_angle_limits_rejected_and_counted(bin_dir, node):
    proc = start(bin_dir, node, "publish_rate:=50.0")
    h = Harness()
    try:
        n = h.node
        diags, set_points = [], []
        n.create_subscription(DiagnosticArray, "/diagnostics",
                              lambda m: diags.append(diag_values(m, f"/pam/{node}")), 10)
        n.create_subscription(Float64MultiArray, "feedforward/set_point", lambda m: set_points.append(list(m.data)),
                              100)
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
