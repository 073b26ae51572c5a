"""position_controller node: joint_states + muscle pressures + feedforward/set_point → valves/command.

Computes on ARRIVAL of each joint_states sample (no free-running timer in the loop): the
latest pressures and set-point go into control.Controller.update, the bits are published at
once. Watchdog (timer at 4× the timeout): joint_states or either pressure older than
watchdog_timeout → valves/command 0 (all closed), diagnostics ERROR; when data returns the
controller restarts from the measured state (bumpless) and shapes back to the set-point.
Without a feedforward/set_point it holds the measured state.
"""
from __future__ import annotations

import math
import time

import numpy as np
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64MultiArray, UInt8

from ..control.controller import Controller
from ..control.inputs import InputError, finite, joint_position
from ..control.params import CONTROLLER_PARAMS
from ._runtime import ERROR, MODEL_PARAMS, OK, WARN, PamNode, RateMeter, load_actuator, run


class PositionControllerNode(PamNode):
    PARAMS = MODEL_PARAMS + CONTROLLER_PARAMS
    RUNTIME_PARAMS = frozenset({"feedforward.enabled"})

    def __init__(self):
        super().__init__("position_controller")
        self.act = load_actuator(self)
        self.atm = self.act.rig.atmospheric_pressure_pa
        self.core = Controller(self.act, {q.name: self.p[q.name] for q in CONTROLLER_PARAMS})
        self.pressure = [None, None]  # (t_arrival, gauge Pa)
        self.t_joint = None
        self.stale = True
        self.stale_reason = "no data yet"
        self.n_samples = 0
        self.n_stale_events = 0
        self._trips_logged = 0
        self.loop = RateMeter()
        self.compute_ms = []
        self.pub = self.create_publisher(UInt8, "valves/command", 10)
        self.create_subscription(JointState, "joint_states", self._on_joint_states, 10)
        self.create_subscription(FluidPressure, "muscle_1/pressure", lambda m: self._on_pressure(0, m), 10)
        self.create_subscription(FluidPressure, "muscle_2/pressure", lambda m: self._on_pressure(1, m), 10)
        self.create_subscription(Float64MultiArray, "feedforward/set_point", self._on_set_point, 10)
        self.create_timer(self.p["watchdog_timeout"] / 4.0, self._watchdog)

    def on_param_change(self, name, value):
        self.core.set_param(name, value)

    # --- inputs --------------------------------------------------------------------------
    def _on_pressure(self, i, msg):
        try:
            p_abs = finite(msg.fluid_pressure, f"muscle_{i + 1}_pressure", 0.0, 1e7)
        except InputError as e:
            return self.reject(e.key, str(e))
        self.pressure[i] = (time.monotonic(), p_abs - self.atm)

    def _on_set_point(self, msg):
        try:
            d = list(msg.data)
            if len(d) < 4:
                raise InputError("set_point", f"feedforward/set_point: {len(d)} values, expected >= 4")
            lim = self.act.rig.max_angle_rad
            angle = finite(d[0], "set_point", -lim, lim)
            p1 = finite(d[1], "set_point", 0.0, 1e7) - self.atm
            p2 = finite(d[2], "set_point", 0.0, 1e7) - self.atm
            passive = int(finite(d[3], "set_point", 0, 2))
        except InputError as e:
            return self.reject(e.key, f"{e}; keeping the last set-point")
        self.core.set_point(time.monotonic(), angle, p1, p2, passive)

    def _fresh(self, now):
        to = self.p["watchdog_timeout"]
        if self.t_joint is None or now - self.t_joint > to:
            return "joint_states stale"
        for i, pr in enumerate(self.pressure):
            if pr is None or now - pr[0] > to:
                return f"muscle_{i + 1}/pressure stale"
        return None

    def _on_joint_states(self, msg):
        t0 = time.perf_counter()
        now = time.monotonic()
        try:
            phi = joint_position(msg.name, msg.position, self.p["joint_name"], "joint_states")
        except InputError as e:
            return self.reject(e.key, str(e))
        self.t_joint = now
        self.n_samples += 1
        self.loop.tick()
        reason = self._fresh(now)
        if reason is not None:
            self._go_stale(reason)
            return
        if self.stale:
            self.get_logger().info("sensor data back: restarting from the measured state" if self.n_stale_events
                                   else "sensor data: starting from the measured state")
        self.stale = False
        max_age = self.p["max_sample_age"]
        if max_age > 0:
            age = self.get_clock().now().nanoseconds * 1e-9 - (msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            if age > max_age:  # acting on old data is worse than holding the pressures for one sample
                self.count("late_samples")
                self.pub.publish(UInt8(data=0))
                return
        bits = self.core.update(now, phi, self.pressure[0][1], self.pressure[1][1])
        self.pub.publish(UInt8(data=int(bits)))
        if self.core.plausibility.trips != self._trips_logged:
            self._trips_logged = self.core.plausibility.trips
            self.get_logger().error("; ".join(self.core.plausibility.faults) + ": its valves closed")
        self.compute_ms.append((time.perf_counter() - t0) * 1e3)
        if len(self.compute_ms) > 2000:
            del self.compute_ms[:1000]

    def _go_stale(self, reason):
        if not self.stale:
            self.n_stale_events += 1
            self.get_logger().error(f"{reason}: all valves closed")
        self.stale = True
        self.stale_reason = reason
        self.core.stop()
        self.pub.publish(UInt8(data=0))

    def _watchdog(self):
        now = time.monotonic()
        reason = self._fresh(now)
        if reason is not None and (not self.stale or self.t_joint is not None):
            self._go_stale(reason)

    def on_shutdown(self):
        self.core.stop()
        try:
            self.pub.publish(UInt8(data=0))
        except Exception:  # noqa: BLE001 - the context may already be gone
            pass

    def diagnostics(self):
        c = self.core
        vals = {"rate_hz": self.loop.rate(), "samples": self.n_samples, "stale_events": self.n_stale_events,
                "valve_law": self.p["valve.law"], "feedforward_enabled": c.feedforward_enabled,
                "reference": c.ref, "p1_set_point_kpa_gauge": c.pressure_set_points[0] / 1e3,
                "p2_set_point_kpa_gauge": c.pressure_set_points[1] / 1e3, "dp_kpa": c.dp / 1e3,
                "valve_openings_m1": c.valve_openings[0], "valve_openings_m2": c.valve_openings[1],
                "compute_p99_ms": float(np.percentile(self.compute_ms, 99)) if self.compute_ms else math.nan,
                "plausibility_trips": c.plausibility.trips}
        if self.stale:
            return ERROR, f"{self.stale_reason}: all valves closed", vals
        faults = c.plausibility.faults
        if faults:
            return ERROR, "; ".join(faults) + ": its valves closed", vals
        if c.set_point_value is None:
            return WARN, "no feedforward/set_point: holding the measured state", vals
        return OK, "running", vals


def main(args=None):
    raise SystemExit(run(PositionControllerNode, args))


if __name__ == "__main__":
    main()
