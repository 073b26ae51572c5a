"""valve_driver: valves/command (std_msgs/UInt8) -> RPDO1 of the CANopen I/O module; NMT master.

Safety: an inlet+outlet pattern closes that muscle (counted as rejected); no fresh command within
command_timeout, a silent device, or a lost bus -> all valves closed; SIGINT/SIGTERM writes "all
closed" before exiting. The I/O module's own heartbeat consumer closes the valves if this process
dies. A bus that cannot be opened is reported once and retried with back-off.
"""
from __future__ import annotations

import time

import can
from std_msgs.msg import UInt8

from ..bus.codec import make_safe
from ..bus.master import Connector, NmtMaster
from ..params import Param
from ._runtime import ERROR, OK, WARN, PamNode, RateMeter, run

CAN_PARAMS = (
    Param("can.interface", str, "socketcan", "", None,
          "python-can interface: socketcan on the rig, remote (python-can-remote bridge) or virtual in simulation",
          choices=tuple(sorted(can.interfaces.VALID_INTERFACES))),
    Param("can.channel", str, "can0", "", None, "channel: can0 / vcan0, or ws://127.0.0.1:PORT/ for remote"),
    Param("can.bitrate", int, 500000, "bit/s", (10000, 1000000), "bus bit rate (ignored by virtual/remote)"),
    Param("can.io_node_id", int, 0x10, "", (1, 127), "CANopen node-ID of the CiA 401 I/O module"),
    Param("can.encoder_node_id", int, 0x20, "", (1, 127), "CANopen node-ID of the CiA 406 encoder"),
    Param("can.io_eds", str, "io_module.eds", "", None, "EDS of the I/O module; name in config/ or a path"),
    Param("can.encoder_eds", str, "encoder.eds", "", None, "EDS of the encoder; name in config/ or a path"),
    Param("can.retry_initial", float, 0.5, "s", (0.01, 60.0), "first retry delay when the bus cannot be opened"),
    Param("can.retry_max", float, 10.0, "s", (0.1, 600.0), "longest retry delay (exponential back-off)"),
)


def eds(node, key):
    from ..paths import config_file
    return str(config_file(node.p[key]))


class ValveDriver(PamNode):
    PARAMS = CAN_PARAMS + (
        Param("can.master_node_id", int, 0x01, "", (1, 127),
              "node-ID of this NMT master (its heartbeat COB-ID is 0x700 + id; the I/O module's 0x1016 watches it)"),
        Param("heartbeat_period", float, 0.02, "s", (0.005, 1.0),
              "master heartbeat period; must be well below the I/O module's consumer time (default 100 ms)"),
        Param("device_heartbeat_timeout", float, 0.15, "s", (0.01, 10.0),
              "a device whose heartbeat is older than this is silent: diagnostics ERROR, all valves closed"),
        Param("command_timeout", float, 0.1, "s", (0.005, 10.0), "no fresh valves/command for this long: all valves closed"),
        Param("refresh_period", float, 0.05, "s", (0.005, 1.0), "RPDO1 is re-sent at least this often"),
        Param("watchdog_period", float, 0.01, "s", (0.001, 0.1), "period of the timeout / device watch"),
        Param("max_open_time", float, 0.0, "s", (0.0, 10.0),
              "open valves are closed when no fresh valves/command came for this long (0: off; only "
              "command_timeout then): bounds the air a delayed or lost command stream lets through"),
        Param("configure_devices", bool, True, "",  None,
              "write the PDO period, device heartbeat period and the I/O module's heartbeat consumer time by SDO "
              "when a device is first heard (and after each boot-up)"),
        Param("pdo_period", float, 0.002, "s", (0.0, 1.0), "sensor TPDO event timer written to the devices (0: keep theirs)"),
        Param("device_heartbeat_period", float, 0.05, "s", (0.0, 10.0), "heartbeat period written to the devices (0: keep theirs)"),
        Param("io_consumer_time", float, 0.1, "s", (0.0, 10.0),
              "I/O module heartbeat consumer time for this master: outputs 0 after this much silence (0: keep theirs)"),
        Param("nmt_start_retry", float, 0.5, "s", (0.05, 10.0), "NMT start re-sent to a non-OPERATIONAL device at most this often"),
    )

    def __init__(self):
        super().__init__("valve_driver")
        p = self.p
        self.connector = Connector(p["can.interface"], p["can.channel"], p["can.bitrate"],
                                   self.get_logger().error, self.get_logger().info,
                                   p["can.retry_initial"], p["can.retry_max"])
        self.master: NmtMaster | None = None
        self.commanded = 0  # safe pattern of the last valid command
        self.last_command_at = None
        self.written = None  # last byte written to the bus
        self.written_at = -1e9
        self.timed_out = True
        self.held = False
        self.command_rate = RateMeter()
        self.fault = "bus not open"
        self.state_pub = self.create_publisher(UInt8, "valves/state", 10)
        self.create_subscription(UInt8, "valves/command", self.on_command, 10)
        self.create_timer(p["watchdog_period"], self.tick)
        self.tick()

    # --- bus lifecycle ----------------------------------------------------------------------
    def _connect(self, now):
        bus = self.connector.poll(now)
        if bus is None:
            return
        try:
            self.master = NmtMaster(bus, self.p["can.io_node_id"], self.p["can.encoder_node_id"],
                                    self.p["can.master_node_id"], self.p["heartbeat_period"],
                                    eds(self, "can.io_eds"), eds(self, "can.encoder_eds"))
            self.master.write_outputs(0)
            self.master.start_heartbeat()
            self.master.ensure_operational(now, 0.0)
            self.written, self.written_at = 0, now
        except Exception as e:
            self._drop(now, f"{type(e).__name__}: {e}")

    def _drop(self, now, reason):
        if self.master is not None:
            try:
                self.master.close(final_outputs=None)
            except Exception:
                pass
        self.master = None
        self.written = None
        self.connector.lost(now, reason)
        self.count("bus_lost")

    # --- command path -----------------------------------------------------------------------
    def on_command(self, msg: UInt8):
        safe, reasons = make_safe(int(msg.data))
        if reasons:
            self.reject("unsafe_command", f"valves/command 0x{msg.data:02X}: {'; '.join(reasons)} -> 0x{safe:02X}")
        self.count("commands")
        self.command_rate.tick()
        self.commanded = safe
        self.last_command_at = time.monotonic()
        self.timed_out = False
        self.held = False
        self._apply(self.last_command_at)

    def _target(self, now) -> int:
        if self.last_command_at is None or now - self.last_command_at > self.p["command_timeout"]:
            if not self.timed_out:
                self.timed_out = True
                self.count("command_timeouts")
            return 0
        hold = self.p["max_open_time"]
        if hold > 0 and now - self.last_command_at > hold:
            if self.commanded and not self.held:
                self.held = True
                self.count("held_for_late_commands")
            return 0
        if self.fault:
            return 0
        return self.commanded

    def _apply(self, now):
        if self.master is None:
            return
        bits = self._target(now)
        if bits == self.written and now - self.written_at < self.p["refresh_period"]:
            return
        try:
            self.master.write_outputs(bits)
        except Exception as e:
            self._drop(now, f"write failed: {type(e).__name__}: {e}")
            return
        self.written, self.written_at = bits, now
        self.state_pub.publish(UInt8(data=bits))

    def tick(self):
        now = time.monotonic()
        if self.master is None:
            self.fault = "bus not open"
            self._connect(now)
            if self.master is None:
                return
        broken = self.master.healthy()
        if broken:
            self._drop(now, broken)
            return
        silent = [f"{n} (0x{self.master.nodes[n].id:02X})" for n in self.master.nodes
                  if self.master.heartbeat_age(n, now) > self.p["device_heartbeat_timeout"]]
        self.fault = f"no heartbeat from {', '.join(silent)}" if silent else None
        if self.p["configure_devices"]:
            self._configure()
        try:
            self.master.ensure_operational(now, self.p["nmt_start_retry"])
        except Exception as e:
            self._drop(now, f"NMT failed: {type(e).__name__}: {e}")
            return
        self._apply(now)

    def _configure(self):
        for name in self.master.nodes:
            if self.master.configured[name] or self.master.heard_state[name] is None:
                continue
            try:
                self.master.configure(name, self.p["pdo_period"], self.p["device_heartbeat_period"],
                                      self.p["io_consumer_time"])
                self.count(f"configured.{name}")
            except Exception as e:  # a device without these objects still works with its defaults
                self.master.configured[name] = True
                self.reject("sdo_config_failed", f"SDO configuration of {name} failed: {type(e).__name__}: {e}")

    # --- diagnostics / shutdown ---------------------------------------------------------------
    def diagnostics(self):
        now = time.monotonic()
        vals = {"can.interface": self.p["can.interface"], "can.channel": self.p["can.channel"],
                "outputs": f"0x{(self.written or 0):02X}", "commanded": f"0x{self.commanded:02X}",
                "commands": self.counters.get("commands", 0), "command_rate_hz": self.command_rate.rate(),
                "command_timeouts": self.counters.get("command_timeouts", 0)}
        if self.master is None:
            vals["last_error"] = self.connector.last_error
            return ERROR, f"CAN bus not open ({self.connector.last_error or 'connecting'}): all valves closed", vals
        for n in self.master.nodes:
            vals[f"{n}.state"] = self.master.state(n)
            vals[f"{n}.heartbeat_age_ms"] = round(1000 * min(self.master.heartbeat_age(n, now), 1e6), 1)
        if self.fault:
            return ERROR, f"{self.fault}: all valves closed", vals
        if any(self.master.state(n) != "OPERATIONAL" for n in self.master.nodes):
            return WARN, "devices not OPERATIONAL yet", vals
        if self.timed_out:
            return OK, "idle: no fresh valves/command, all valves closed", vals
        return OK, "driving valves", vals

    def on_shutdown(self):
        if self.master is not None:
            try:
                self.master.write_outputs(0)
                self.state_pub.publish(UInt8(data=0))
            except Exception:
                pass
            self.master.close(final_outputs=0)
            self.master = None


def main(args=None):
    raise SystemExit(run(ValveDriver, args))


if __name__ == "__main__":
    main()
