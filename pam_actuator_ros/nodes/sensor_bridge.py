"""sensor_bridge: sensor TPDOs -> muscle_1/pressure, muscle_2/pressure (FluidPressure, absolute Pa)
and joint_states (position, filtered-derivative velocity, effort = model torque).

joint_states is published on the arrival of each encoder sample (the controller acts on arrival),
from the CAN receive thread, stamped with the time its frame was on the bus (the receipt less the
frame's time on the wire, from its bus timestamp), so the controller predicts over the transport's
delay too; under ``use_sim_time`` with the sample's simulated time, from the CANopen TIME frame the
lockstep plant sends before it. Stale data (no PDO within stale_timeout) -> diagnostics ERROR and
nothing is published until fresh data arrives, so the downstream watchdogs trip. Wrong-length /
out-of-range frames are counted and dropped.

A managed (lifecycle) node: configure opens the bus (retried with back-off while it cannot be
opened) and loads the EDS files; activate publishes; deactivate publishes nothing (the samples are
still read, so the velocity filter is warm); cleanup closes the bus. ``autostart`` (default true)
configures and activates at start.
"""
from __future__ import annotations

import math
import threading
import time

from rclpy.time import Time
from sensor_msgs.msg import FluidPressure, JointState

from ..bus.codec import AngleUnwrapper, FilteredDerivative
from ..bus.master import MonotonicToClock, SensorReceiver
from ..bus.params import CAN_PARAMS, SENSOR_SCALE_PARAMS, eds_files, sensor_scales
from ..params import Param
from ._runtime import AUTOSTART_PARAM, COMMON_PARAMS, ERROR, OK, WARN, ManagedPamNode, RateMeter, load_actuator, run

JOINT = "pam_joint"


class SensorBridge(ManagedPamNode):
    PARAMS = (AUTOSTART_PARAM,) + CAN_PARAMS + COMMON_PARAMS + SENSOR_SCALE_PARAMS + (
        Param("velocity_time_constant", float, 0.005, "s", (0.0, 1.0),
              "low-pass time constant of the velocity derivative"),
        Param("decimation", int, 1, "", (1, 50),
              "publish every n-th sensor sample (the velocity filter sees all; the valve driver reads the "
              "PDOs itself, so the pressure loop is not slowed): n = 2 halves the topics' CPU"),
        Param("stale_timeout", float, 0.05, "s", (0.005, 10.0), "no pressure or encoder PDO for this long: stale"),
        Param("watchdog_period", float, 0.01, "s", (0.001, 0.1), "period of the stale / bus check"),
    )

    def __init__(self):
        super().__init__("sensor_bridge")
        p = self.p
        self.actuator = load_actuator(self)
        self.atm = self.actuator.rig.atmospheric_pressure_pa  # gauge (transducer, model) + atm = absolute (topics)
        self.pscale, self.escale = sensor_scales(p, self.atm)
        self.unwrap = AngleUnwrapper(self.escale)
        self.velocity = FilteredDerivative(p["velocity_time_constant"])
        from ..bus.master import Connector
        self.connector = Connector(p["can.interface"], p["can.channel"], p["can.bitrate"],
                                   self.get_logger().error, self.get_logger().info,
                                   p["can.retry_initial"], p["can.retry_max"])
        self.rx: SensorReceiver | None = None
        self._lock = threading.Lock()
        self.pressures = None  # (p1_abs, p2_abs)
        self.pressure_at = None
        self.encoder_at = None
        self.stale = True
        self.published = 0
        self._n_pressure = self._n_encoder = 0
        self.publish_rate = RateMeter()
        self.pub_p = [self.create_publisher(FluidPressure, f"muscle_{i}/pressure", 10) for i in (1, 2)]
        self.pub_js = self.create_publisher(JointState, "joint_states", 10)
        # built once and refilled per sample (construction costs more than filling)
        self._msg_p = [FluidPressure(variance=0.0), FluidPressure(variance=0.0)]
        self._msg_js = JointState(name=[JOINT], position=[0.0], velocity=[0.0], effort=[0.0])
        self._eds = None
        self._to_ros_ns = MonotonicToClock(lambda: self.get_clock().now().nanoseconds)
        self.create_timer(p["watchdog_period"], self.tick)

    # --- lifecycle (ManagedPamNode) -----------------------------------------------------------
    def configure(self):
        self._eds = eds_files(self.p)
        self.tick()  # opens the bus (or says why not, and retries)

    def cleanup(self):
        self.on_exit()

    def _stamp(self, t_mono):
        if self.sim_time:  # t is the sample's simulated time already
            return Time(nanoseconds=int(round(t_mono * 1e9))).to_msg()
        return Time(nanoseconds=self._to_ros_ns(t_mono)).to_msg()  # the same instant on the ROS clock

    def _on_bus(self, t):
        """When the frame being handled was on the bus: its receipt ``t`` less its time on the wire
        (the frame's bus timestamp, same host), so a stamp carries the transport's delay as age."""
        wire = self.rx.wire_delay() if self.rx is not None else None
        return t if wire is None else t - min(max(wire, 0.0), 0.1)

    def on_pressures(self, p1, p2, t):
        t = self._on_bus(t)
        with self._lock:
            self.pressures, self.pressure_at = (p1, p2), t
            self._n_pressure += 1
            if not self.active or self._is_stale(t) or (self._n_pressure - 1) % self.p["decimation"]:
                return
            stamp = self._stamp(t)
            for pub, msg, p in zip(self.pub_p, self._msg_p, (p1, p2)):
                msg.fluid_pressure = p
                msg.header.stamp = stamp
                pub.publish(msg)

    def on_counts(self, counts, t):
        t = self._on_bus(t)
        with self._lock:
            was_stale = self.encoder_at is None or t - self.encoder_at > self.p["stale_timeout"]
            if was_stale:
                self.unwrap.reset()
                self.velocity.reset()
            phi = self.unwrap.update(counts)
            vel = self.velocity.update(phi, t)
            self.encoder_at = t
            self._n_encoder += 1
            if not self.active or self._is_stale(t) or (self._n_encoder - 1) % self.p["decimation"]:
                return
            p1, p2 = self.pressures
            effort = float(self.actuator.torque(p1 - self.atm, p2 - self.atm, phi))
            msg = self._msg_js
            msg.position[0], msg.velocity[0] = phi, vel
            msg.effort[0] = effort if math.isfinite(effort) else 0.0
            msg.header.stamp = self._stamp(t)
            self.pub_js.publish(msg)
            self.published += 1
            self.publish_rate.tick()

    def _is_stale(self, now):
        to = self.p["stale_timeout"]
        return (self.pressure_at is None or self.encoder_at is None or now - self.pressure_at > to
                or now - self.encoder_at > to)

    def tick(self):
        if not self.configured:
            return
        now = time.monotonic()
        if self.rx is None:
            bus = self.connector.poll(now)
            if bus is None:
                return
            try:
                self.rx = SensorReceiver(bus, self.on_pressures, self.on_counts, self.p["can.io_node_id"],
                                         self.p["can.encoder_node_id"], self.pscale, self.escale,
                                         *self._eds, sim_time=self.sim_time)
            except Exception as e:
                try:
                    bus.shutdown()
                except Exception:
                    pass
                self.connector.lost(now, f"{type(e).__name__}: {e}")
                return
        broken = self.rx.broken()
        if broken:
            try:
                self.rx.close()
            except Exception:
                pass
            self.rx = None
            self.count("bus_lost")
            self.connector.lost(now, broken)
            return
        with self._lock:
            stale = self._is_stale(self.control_time())
        if stale and not self.stale:
            self.count("stale_episodes")
        self.stale = stale

    def diagnostics(self):
        now = self.control_time()
        if not self.configured:
            return WARN, "unconfigured: bus closed, nothing published (waiting for configure)", {
                "lifecycle": "unconfigured"}
        if self.rx is None:
            return ERROR, f"CAN bus not open ({self.connector.last_error or 'connecting'})", {
                "can.interface": self.p["can.interface"], "can.channel": self.p["can.channel"]}
        vals = dict(self.rx.counters)
        vals["joint_states_published"] = self.published
        vals["joint_states_rate_hz"] = self.publish_rate.rate()
        age = lambda t: "never" if t is None else round(1000 * (now - t), 1)  # noqa: E731
        vals["pressure_age_ms"] = age(self.pressure_at)
        vals["encoder_age_ms"] = age(self.encoder_at)
        bad = self.rx.counters["bad_length"] + self.rx.counters["out_of_range"]
        vals["lifecycle"] = self.lifecycle_label()
        if not self.active:
            return WARN, "inactive: reading the bus, publishing nothing (waiting for activate)", vals
        if self._is_stale(now):
            return ERROR, "stale sensor data: not publishing", vals
        if bad:
            return WARN, f"publishing; {bad} malformed frame(s) dropped", vals
        return OK, "publishing", vals

    def on_exit(self):
        rx, self.rx = self.rx, None
        if rx is not None:
            rx.close()


def main(args=None):
    raise SystemExit(run(SensorBridge, args))


if __name__ == "__main__":
    main()
