"""position_controller node, the outer loop: joint_states + muscle pressures + feedforward/set_point
→ muscle_1/pressure_command, muscle_2/pressure_command (FluidPressure, absolute Pa).

Computes on ARRIVAL of each joint_states sample (every ``decimation``-th; no free-running timer
in the loop): control.Controller.update gets the sample at its stamp's time and the arrival time,
so the observer predicts over the sample's age. The commands carry the sample's stamp. The valve
driver regulates the pressures. Watchdog (timer at 4× the timeout): joint_states or either
pressure older than watchdog_timeout → no more commands (the driver closes every valve after its
command_timeout), diagnostics ERROR; when data returns the controller restarts from the measured
state (bumpless) and shapes back to the set-point. Without a feedforward/set_point it holds the
measured state. The torque check (control/torque_check.py): pressure readings the arm's motion
contradicts → no more commands, diagnostics ERROR, until the residual is gone.
"""
from __future__ import annotations

import math
import time

import numpy as np
from lifecycle_msgs.msg import TransitionEvent
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64MultiArray

from ..control.controller import Controller
from ..control.inputs import InputError, finite, joint_position
from ..control.params import CONTROLLER_PARAMS
from ._runtime import COMMON_PARAMS, ERROR, OK, WARN, LatestValues, PamNode, RateMeter, load_actuator, run
from .registry import MANAGED_NODES


class PositionControllerNode(PamNode):
    PARAMS = COMMON_PARAMS + CONTROLLER_PARAMS
    RUNTIME_PARAMS = frozenset({"feedforward.enabled", "payload_kg"})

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
        self.loop = RateMeter()
        self.compute_ms = []
        # the age on arrival of the joint_states acted on, real time only: the sample → controller
        # part of the outer loop whose whole the valve driver reports as command_age
        self.sample_age = LatestValues(30000)
        self.pub = [self.create_publisher(FluidPressure, f"muscle_{i}/pressure_command", 10) for i in (1, 2)]
        self._cmd = [FluidPressure(), FluidPressure()]  # reused: built once, refilled per sample
        self.create_subscription(JointState, "joint_states", self._on_joint_states, 10)
        self.create_subscription(FluidPressure, "muscle_1/pressure", lambda m: self._on_pressure(0, m), 10)
        self.create_subscription(FluidPressure, "muscle_2/pressure", lambda m: self._on_pressure(1, m), 10)
        self.create_subscription(Float64MultiArray, "feedforward/set_point", self._on_set_point, 10)
        # the managed nodes' lifecycle transitions (~/transition_event): data that ends because the
        # sensor bridge, or the valve driver that starts and stops the devices, left 'active' is a
        # normal stop, not an error
        self.source_state = {}
        self._stale_log = None  # (since, reason) of a stale episode whose log line is still due
        self._held_logged = False
        for source in MANAGED_NODES:
            self.create_subscription(TransitionEvent, f"{source}/transition_event",
                                     lambda m, source=source: self._on_source_transition(source, m), 10)
        self.create_timer(self.p["watchdog_timeout"] / 4.0, self._watchdog)

    def on_param_change(self, name, value):
        self.core.set_param(name, value)

    # --- inputs --------------------------------------------------------------------------
    def _on_pressure(self, i, msg):
        try:
            p_abs = finite(msg.fluid_pressure, f"muscle_{i + 1}_pressure", 0.0, 1e7)
        except InputError as e:
            return self.reject(e.key, str(e))
        self.pressure[i] = (self.control_time(), p_abs - self.atm)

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
            stamp = finite(d[6], "set_point", 0.0, math.inf) if len(d) >= 7 else 0.0
        except InputError as e:
            return self.reject(e.key, f"{e}; keeping the last set-point")
        self.core.set_point(self._input_time(stamp), angle, p1, p2, passive)

    def _input_time(self, stamp_s: float) -> float:
        """Control time of the input a set-point answers: its stamp under sim time (on the sample
        grid, whenever this process got to it), else now minus its age (0 … 1 s; 0 unstamped)."""
        now = self.control_time()
        if stamp_s <= 0.0:
            return now
        if self.sim_time:
            return min(stamp_s, now)
        return now - self._age(stamp_s)

    def _age(self, stamp_s: float) -> float:
        """How old a message stamped ``stamp_s`` is on this node's ROS clock, within 0 … 1 s."""
        return min(max(self.ros_time_s() - stamp_s, 0.0), 1.0)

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
        now = self.control_time()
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
            self._log_stale(ended=True)
            self.get_logger().info("sensor data back: restarting from the measured state" if self.n_stale_events
                                   else "sensor data: starting from the measured state")
        self.stale = False
        if (self.n_samples - 1) % self.p["decimation"]:
            return
        stamp = msg.header.stamp
        t_stamp = stamp.sec + stamp.nanosec * 1e-9
        age = self._age(t_stamp)
        if self.sim_time:
            # lockstep: the plant does not advance past the next sample before the valve driver has
            # this answer, so it acts at the sample's own time, however late this process got to it
            # (its /clock, ahead or behind, would make the prediction depend on the host's load)
            now, age = t_stamp, 0.0
        max_age = self.p["max_sample_age"]
        if max_age > 0 and age > max_age:  # the driver holds the last pressures meanwhile
            self.count("late_samples")
            return
        if not self.sim_time and t_stamp > 0.0:  # the samples acted on (late ones are counted above)
            self.sample_age.append(age)
        effort = msg.effort[0] if len(msg.effort) == 1 and math.isfinite(msg.effort[0]) else None
        sp = self.core.update(now - age, phi, self.pressure[0][1], self.pressure[1][1], effort, now)
        self._log_torque_check()
        if sp is None:  # held off by the torque check: the driver closes all valves after its command timeout
            return
        for pub, m, value in zip(self.pub, self._cmd, sp):
            m.header.stamp = stamp
            m.fluid_pressure = value + self.atm
            pub.publish(m)
        self.compute_ms.append((time.perf_counter() - t0) * 1e3)
        if len(self.compute_ms) > 2000:
            del self.compute_ms[:1000]

    def _log_torque_check(self):
        """One line when the torque check trips, one when it lets go."""
        held = self.core.held_off
        if held == self._held_logged:
            return
        self._held_logged = held
        if held:
            self.get_logger().error(self.core.torque_check.message())
        else:
            self.get_logger().info(f"torque residual back within bounds ({self.core.torque_check.residual:+.2f} N·m): "
                                   "restarting from the measured state")

    def _on_source_transition(self, source, msg):
        self.source_state[source] = msg.goal_state.label
        self._log_stale()

    def _source_stopped(self) -> str | None:
        """'sensor_bridge inactive' (say) when a managed node left 'active', else None."""
        left = [f"{n} {s}" for n, s in self.source_state.items() if s != "active"]
        return ", ".join(left) or None

    #: the log line of a stale episode waits this long [s] for a managed node's transition event
    #: (a deactivation stops the data, and its event may arrive after the watchdog fired; beside
    #: two CPU hogs it came more than 1 s after, and a normal stop logged an ERROR); the reaction
    #: itself (no more pressure commands) and the diagnostics do not wait
    STOP_EVENT_GRACE_S = 3.0

    def _go_stale(self, reason):
        if not self.stale:
            self.n_stale_events += 1
            self._stale_log = (time.monotonic(), reason)
            self._log_stale()
        self.stale = True
        self.stale_reason = reason
        self.core.stop()

    def _log_stale(self, ended: bool = False):
        """The stale episode's one log line: INFO once a managed node said it left 'active' (a
        normal stop); WARN when the data came back first (``ended``: late samples on a loaded
        host, recovered by themselves); ERROR when neither happened within STOP_EVENT_GRACE_S."""
        if self._stale_log is None:
            return
        since, reason = self._stale_log
        stopped = self._source_stopped()
        if stopped:
            self.get_logger().info(f"{reason} ({stopped}: a normal stop): no more pressure commands")
        elif ended:
            self.get_logger().warning(f"{reason} for {1e3 * (time.monotonic() - since):.0f} ms: no pressure "
                                      "commands meanwhile (data back)")
        elif time.monotonic() - since >= self.STOP_EVENT_GRACE_S:
            self.get_logger().error(f"{reason}: no more pressure commands (the valve driver closes all valves)")
        else:
            return
        self._stale_log = None

    def _watchdog(self):
        self._log_stale()
        now = self.control_time()
        reason = self._fresh(now)
        if reason is not None and (not self.stale or self.t_joint is not None):
            self._go_stale(reason)

    def on_exit(self):
        self.core.stop()

    def diagnostics(self):
        c = self.core
        vals = {"rate_hz": self.loop.rate(), "samples": self.n_samples, "stale_events": self.n_stale_events,
                "feedforward_enabled": c.feedforward_enabled, "observer_enabled": c.p["observer.enabled"],
                "reference": c.ref, "p1_set_point_kpa_gauge": c.pressure_set_points[0] / 1e3,
                "p2_set_point_kpa_gauge": c.pressure_set_points[1] / 1e3, "dp_kpa": c.dp / 1e3,
                "disturbance_nm": c.disturbance, "torque_check_trips": c.torque_check.trips,
                "torque_residual_peak_nm": round(c.torque_check.peak, 3),  # the margin a clean run left
                "compute_p99_ms": float(np.percentile(self.compute_ms, 99)) if self.compute_ms else math.nan,
                **self.sample_age.p50_p99_ms("sample_age")}
        stopped = self._source_stopped() if self.stale else None
        if stopped:
            return WARN, f"{self.stale_reason} ({stopped}): no pressure commands", vals
        if self.stale:
            return ERROR, f"{self.stale_reason}: no pressure commands (the valve driver closes all valves)", vals
        if c.held_off:
            return ERROR, c.torque_check.message(), vals
        if c.set_point_value is None:  # with how many publishers DDS has matched: 0 is discovery, not the feed-forward
            vals["set_point_publishers"] = self.count_publishers("feedforward/set_point")
            return WARN, (f"no feedforward/set_point: holding the measured state ({vals['set_point_publishers']} "
                          "publisher(s) of it discovered)"), vals
        return OK, "running", vals


def main(args=None):
    raise SystemExit(run(PositionControllerNode, args))


if __name__ == "__main__":
    main()
