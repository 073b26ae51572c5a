"""valve_driver: the NMT master of the CANopen I/O module and the muscles' pressure loop.

Two modes (parameter ``mode``; a switch closes every valve first):
- ``pressure`` (default): ``muscle_N/pressure_command`` (FluidPressure, absolute Pa) are the
  set-points; on each pressure TPDO read straight off the bus (the encoder TPDO gives the
  contraction) the pressure loop (control/pressure_loop.py) decides and RPDO1 is written in the
  same CAN callback: no ROS hop inside the pressure loop.
- ``direct``: ``valves/command`` (std_msgs/UInt8) is written as given (valve checks, identification).
  It is chosen at start only: a run-time switch into it is refused (any publisher on the domain
  could then open valves); the switch back to ``pressure`` is allowed.

Safety in both modes: never inlet+outlet (counted as rejected); no fresh command within
command_timeout, a silent device, or a lost bus -> all valves closed; in pressure mode no pressure
sample for max_open_time (a stalled stream) -> all closed, and a pressure above pressure_limit
vents that muscle; SIGINT/SIGTERM writes "all closed" before exiting.

A managed (lifecycle) node, as ros2_canopen's drivers are: configure opens the bus and loads the
EDS files (a bus that cannot be opened is reported and retried with back-off, staying configured);
activate starts the devices (NMT start) and drives the valves; deactivate closes every valve,
puts the devices PRE-OPERATIONAL and publishes nothing; cleanup closes the bus; an error in a
transition closes every valve and returns to unconfigured. ``autostart`` (default true) runs
configure and activate at start, so a plain `ros2 run` drives the valves.

Under ``use_sim_time`` (the lockstep simulation) the command and sample timeouts run on the
simulated time (samples are timed by the CANopen TIME frame that precedes them) and every
pressure sample is answered by an RPDO1 write, which is what the lockstep plant waits for.
Heartbeats stay on the wall clock, as the devices' own are. The I/O module's own
heartbeat consumer closes the valves if this process dies. A bus that cannot be opened or is
lost is reported once and retried with back-off.
"""
from __future__ import annotations

import math
import threading
import time
import traceback
from pathlib import Path

from sensor_msgs.msg import FluidPressure
from std_msgs.msg import UInt8

from .. import realtime
from ..bus.codec import make_safe
from ..bus.master import Connector, NmtMaster, SensorReceiver
from ..bus.params import CAN_PARAMS, SENSOR_SCALE_PARAMS, eds_files, sensor_scales
from ..control.angle import AngleAt
from ..control.fault_trace import FaultTrace, replay_header, write_csv
from ..control.inputs import InputError, finite
from ..control.params import REGULATOR_PARAMS
from ..control.pressure_loop import PressureLoop
from ..params import Param
from ..paths import config_file
from ._runtime import (
    AUTOSTART_PARAM,
    COMMANDS_TAKEN,
    COMMON_PARAMS,
    ERROR,
    LOCKSTEP_ACK_TOPIC,
    OK,
    WARN,
    LatestValues,
    ManagedPamNode,
    RateMeter,
    load_actuator,
    run,
    set_stamp,
    stamp_ns,
)

INNER_DEADLINE_S = 0.005  # a pressure sample whose valve decision took longer is a deadline miss (counted)
#: more than one publisher of the commands this long is said (WARN): two controllers (another graph
#: in this namespace and ROS domain, a stray publisher) take turns at the valves. Longer than the
#: 3-s lease in which a respawned controller's killed process still counts.
MANY_COMMANDERS_S = 5.0
#: a failure of the pressure loop is logged at most this often and reported (ERROR) this long after
LOOP_ERROR_LOG_S = 2.0

# as ros2_control's controller_manager (Jazzy) names them; they apply to the CAN receive thread that
# runs the pressure loop (thread_priority) and to the whole process (lock_memory, cpu_affinity)
REALTIME_PARAMS = (
    Param("thread_priority", int, 50, "", (0, 99),
          "SCHED_FIFO priority of the thread that runs the pressure loop (0: normal scheduling); "
          "refused without the right: one warning, normal priority"),
    Param("lock_memory", bool, False, "", None,
          "mlockall the process at start (no page faults in the loop); ros2_control turns it on for "
          "PREEMPT_RT kernels"),
    Param("cpu_affinity", list, [], "", None, "CPUs the process is bound to (empty: all; bringup and the demo "
          "bind each composed process to one CPU unless this is set)"),
)


class ValveDriver(ManagedPamNode):
    PARAMS = (AUTOSTART_PARAM,) + CAN_PARAMS + COMMON_PARAMS + SENSOR_SCALE_PARAMS + REGULATOR_PARAMS + (
        Param("can.master_node_id", int, 0x01, "", (1, 127),
              "node-ID of this NMT master (its heartbeat COB-ID is 0x700 + id; the I/O module's 0x1016 watches it)"),
        Param("heartbeat_period", float, 0.02, "s", (0.005, 1.0),
              "master heartbeat period; must be well below the I/O module's consumer time (default 100 ms)"),
        Param("device_heartbeat_timeout", float, 0.15, "s", (0.01, 10.0),
              "a device whose heartbeat is older than this is silent: diagnostics ERROR, all valves closed"),
        Param("command_timeout", float, 0.1, "s", (0.005, 10.0),
              "no fresh valves/command (direct) or pressure command (pressure mode) for this long: all valves closed"),
        Param("refresh_period", float, 0.05, "s", (0.005, 1.0), "RPDO1 is re-sent at least this often"),
        Param("watchdog_period", float, 0.01, "s", (0.001, 0.1), "period of the timeout / device watch"),
        Param("max_open_time", float, 0.0, "s", (0.0, 10.0),
              "open valves are closed when no fresh valves/command (direct) or pressure sample (pressure mode) "
              "came for this long (0: off; only command_timeout then): bounds the air a stalled stream lets through"),
        Param("configure_devices", bool, True, "",  None,
              "write the PDO period, device heartbeat period and the I/O module's heartbeat consumer time by SDO "
              "when a device is first heard (and after each boot-up)"),
        Param("pdo_period", float, 0.002, "s", (0.0, 1.0),
              "sensor TPDO event timer written to the devices (0: keep theirs)"),
        Param("device_heartbeat_period", float, 0.05, "s", (0.0, 10.0),
              "heartbeat period written to the devices (0: keep theirs)"),
        Param("io_consumer_time", float, 0.1, "s", (0.0, 10.0),
              "I/O module heartbeat consumer time for this master: outputs 0 after this much silence (0: keep theirs)"),
        Param("nmt_start_retry", float, 0.5, "s", (0.05, 10.0),
              "NMT start re-sent to a non-OPERATIONAL device at most this often"),
        Param("fault_trace.seconds", float, 2.0, "s", (0.0, 60.0),
              "when a check of the pressure loop fires (leak, stuck valve, pressure not following, reading step), "
              "the pressure samples and valve writes of the last this many seconds are written to a CSV "
              "(0: none kept)"),
        Param("fault_trace.max_files", int, 20, "", (1, 10000),
              "the newest this many fault trace files of this node are kept, older ones deleted"),
        Param("fault_trace.dir", str, "", "", None,
              "directory of those CSV files (empty: the ROS log directory, ROS_LOG_DIR or ~/.ros/log)"),
    ) + REALTIME_PARAMS

    RUNTIME_PARAMS = frozenset({"mode"})

    def __init__(self):
        super().__init__("valve_driver")
        p = self.p
        self.act = load_actuator(self)
        self.atm = self.act.rig.atmospheric_pressure_pa
        self.pscale, self.escale = sensor_scales(p, self.atm)
        self.loop = PressureLoop(self.act, {q.name: p[q.name] for q in REGULATOR_PARAMS})
        # the reading-step check compares samples by when they were taken: known in lockstep (the
        # simulated clock) and on SocketCAN (the kernel's receive stamp); a frame relayed over the
        # bridge or the virtual bus carries its sender's send time, which a starved simulated
        # device sends tens of ms after sampling (measured: 13-23 false steps per demo run at
        # 25-40 % host steal), so there it is off. (Stamping the emulated TPDOs with their sampling
        # time on the virtual bus was tried: 1-4 false steps per composed demo at 1-8 % steal.)
        self.loop.reading.enabled = self.sim_time or p["can.interface"] == "socketcan"
        self.rx: SensorReceiver | None = None
        self._lock = threading.Lock()  # the CAN callback and the executor both write outputs
        self.pressure_command = [None, None]  # gauge Pa
        self.phi = math.nan  # the encoder angle at the latest pressure sample (control/angle.py)
        self.angle = AngleAt(min_step=2.0 * math.pi / self.escale.counts_per_rev)
        self.sample_at = None  # monotonic time of the last pressure sample
        self.loop_error = None  # (time, what) of the pressure loop's last failure
        self.pressures = (math.nan, math.nan)
        self.inner_latency = LatestValues(30000)  # PDO on the bus -> its valve decision made (and written) [s]
        # the outer loop as it acts: sensor sample on the bus -> its pressure command taken here [s]
        # (a recorder elsewhere measures its own starvation too)
        self.command_age = LatestValues(30000)
        self.sample_rate = RateMeter()
        self.write_error = None
        self.shutting_down = False
        self.connector = Connector(p["can.interface"], p["can.channel"], p["can.bitrate"],
                                   self.get_logger().error, self.get_logger().info,
                                   p["can.retry_initial"], p["can.retry_max"])
        self.master: NmtMaster | None = None
        self._device_state: dict[str, str] = {}  # as last logged
        self.commanded = 0  # safe pattern of the last valid command
        self.last_command_at = None
        self.written = None  # last byte written to the bus
        self.written_at = -1e9
        self.timed_out = True
        self.held = False
        self.command_rate = RateMeter()
        self.fault = "bus not open"
        self.state_pub = self.create_publisher(UInt8, "valves/state", 10)
        direct = self.create_subscription(UInt8, "valves/command", self.on_command, 10)
        pressure = [self.create_subscription(FluidPressure, f"muscle_{i + 1}/pressure_command",
                                             lambda m, i=i: self.on_pressure_command(i, m), 10) for i in (0, 1)]
        # the command topics (resolved, remapped) whose publishers are counted: (direct, pressure mode)
        self._command_topics = ([direct.topic_name], [s.topic_name for s in pressure])
        self._many_commanders_since = None
        self.create_timer(p["watchdog_period"], self.tick)
        if self.sim_time:
            from std_msgs.msg import Header
            self._command_stamps = [-1, -1]
            self._taken = Header(frame_id=COMMANDS_TAKEN)
            self._taken_pub = self.create_publisher(Header, LOCKSTEP_ACK_TOPIC, 10)
        self.rt = {}  # option -> what took effect
        self._rt_thread = None
        self._eds = None  # (I/O module, encoder) EDS paths, once configured
        self._faults_seen = (0, 0, 0)  # (drift detections, plausibility trips, reading steps) as last logged
        # the loop's last seconds, written when a check fires
        self.trace = FaultTrace(p["fault_trace.seconds"], p["fault_trace.max_files"])
        self._traced_seen = (0, 0, 0)  # the same counts, as last traced
        self._apply_process_realtime()

    # --- lifecycle (ManagedPamNode) -----------------------------------------------------------
    def configure(self):
        self._eds = eds_files(self.p)
        self.shutting_down = False  # configured again after an error
        with self._lock:
            self.loop.reset(rearm=True)  # the operator's re-arm of the faults that closed valves
        self.tick()  # opens the bus (or says why not, and retries)

    def activate(self):
        with self._lock:
            self._reset_commands()
        self.tick()  # starts the devices

    def deactivate(self):
        with self._lock:
            self._reset_commands()
            self._apply(self.control_time(), force=True)  # inactive: 0x00
            self.state_pub.publish(UInt8(data=0))  # the last message until activated again
        if self.master is not None:
            self.master.enter_pre_operational()

    def cleanup(self):
        self._close_bus()
        self.fault = "bus not open"

    def _reset_commands(self):
        """Forget every command: the loop starts from nothing (caller holds the lock)."""
        self.loop.reset()
        self.pressure_command = [None, None]
        self.commanded = 0
        self.last_command_at = None
        self.timed_out = True

    # --- real-time options --------------------------------------------------------------------
    def _apply_process_realtime(self):
        p = self.p
        for key, wanted, apply in (("lock_memory", p["lock_memory"], realtime.lock_memory),
                                   ("cpu_affinity", bool(p["cpu_affinity"]),
                                    lambda: realtime.set_cpu_affinity(int(c) for c in p["cpu_affinity"]))):
            ok, text = apply() if wanted else (False, "off")
            self.rt[key] = text if ok or not wanted else "refused"
            if wanted and not ok:
                self.get_logger().warning(f"{key}: {text}")
            elif ok:
                self.get_logger().info(f"{key}: {text}")

    def _realtime_thread(self):
        """On the first pressure PDO in a (new) CAN receive thread: its scheduling priority."""
        self._rt_thread = threading.get_ident()
        prio = self.p["thread_priority"]
        ok, text = realtime.set_thread_priority(prio)
        first = "thread_priority" not in self.rt
        self.rt["thread_priority"] = text if ok or prio == 0 else "refused"
        if prio and not ok and first:
            self.get_logger().warning(f"thread_priority: {text}; the pressure loop runs at normal priority")
        elif ok and first:
            self.get_logger().info(f"thread_priority: pressure loop thread at {text}")

    # --- bus lifecycle ----------------------------------------------------------------------
    def _connect(self, now):
        bus = self.connector.poll(now)
        if bus is None:
            return
        try:
            self.master = NmtMaster(bus, self.p["can.io_node_id"], self.p["can.encoder_node_id"],
                                    self.p["can.master_node_id"], self.p["heartbeat_period"], *self._eds)
            self.rx = SensorReceiver(bus, self.on_pressures, self.on_counts, self.p["can.io_node_id"],
                                     self.p["can.encoder_node_id"], self.pscale, self.escale,
                                     network=self.master.network, sim_time=self.sim_time)
            self.master.write_outputs(0)
            self.master.start_heartbeat()
            if self.active:
                self.master.ensure_operational(now, 0.0)
            self.written, self.written_at = 0, self.control_time()
        except Exception as e:
            self._drop(now, f"{type(e).__name__}: {e}")

    def _drop(self, now, reason):
        if self.master is not None:
            try:
                self.master.close(final_outputs=None)
            except Exception:
                pass
        self.master = None
        self.rx = None
        self.written = None
        self.connector.lost(now, reason)
        self.count("bus_lost")

    # --- command path -----------------------------------------------------------------------
    @property
    def pressure_mode(self) -> bool:
        return self.p["mode"] == "pressure"

    def refuse_param_change(self, name, value):
        if name == "mode" and value == "direct" and self.pressure_mode:
            # any publisher on the ROS domain could then drive the valves: chosen at start only
            return ("mode direct is chosen at start only (mode:=direct); it lets any valves/command publisher "
                    "drive the valves")
        return None

    def on_param_change(self, name, value):
        if name == "mode":  # every valve closed first; the new mode starts from nothing
            with self._lock:
                self._reset_commands()
                self._apply(self.control_time(), force=True)
            self.get_logger().info(f"mode {value}: all valves closed, waiting for commands")

    def on_command(self, msg: UInt8):
        if not self.active:
            return self.count("ignored_while_inactive")  # as documented: not driven, no warning
        if self.pressure_mode:
            return self.reject("valves_command_in_pressure_mode",
                               "valves/command ignored: mode is 'pressure' (set mode:=direct to drive valves directly)")
        safe, reasons = make_safe(int(msg.data))
        if reasons:
            self.reject("unsafe_command", f"valves/command 0x{msg.data:02X}: {'; '.join(reasons)} -> 0x{safe:02X}")
        self.count("commands")
        self.command_rate.tick()
        with self._lock:
            self.commanded = safe
            self.last_command_at = self.control_time()
            self.timed_out = False
            self.held = False
            self._apply(self.last_command_at)

    def on_pressure_command(self, i: int, msg: FluidPressure):
        if not self.active:
            return self.count("ignored_while_inactive")  # as documented: not driven, no warning
        if not self.pressure_mode:
            return self.reject("pressure_command_in_direct_mode", "pressure command ignored: mode is 'direct'")
        key = f"muscle_{i + 1}_pressure_command"
        try:
            p_abs = finite(msg.fluid_pressure, key, 0.0, 1e7)
        except InputError as e:
            return self.reject(e.key, f"{e}; keeping the last set-point")
        age = self._command_age(msg.header.stamp)
        if age > 0.0:  # 0: lockstep, unstamped or another host's clock (_command_age)
            self.command_age.append(age)
        if age > self.p["command_timeout"]:
            # a command that waited in the queue while this process was starved is stale, however
            # late it is handled: it must not count as fresh (seen: valves regulated on commands
            # handled 0.5 s after the controller was killed)
            return self.reject("late_pressure_command", f"muscle_{i + 1}/pressure_command {1e3 * age:.0f} ms old "
                                                        f"(> command_timeout): ignored")
        gauge = p_abs - self.atm
        top = min(self.act.p_max, self.p["pressure_limit"])  # above the limit it would only be vented
        if not 0.0 <= gauge <= top:
            self.reject(f"{key}_clamped", f"muscle_{i + 1}/pressure_command {gauge / 1e3:.0f} kPa (gauge) outside "
                                          f"0…{top / 1e3:.0f} kPa (p_max, pressure_limit): clamped")
            gauge = min(max(gauge, 0.0), top)
        self.count("commands")
        self.command_rate.tick()
        with self._lock:
            self.pressure_command[i] = gauge
            if None not in self.pressure_command:
                if self.loop.set_points is None:
                    self.get_logger().info("pressure commands: regulating")
                self.loop.set_point(*self.pressure_command)
                self.last_command_at = self.control_time() - age  # the timeout counts from the sample it answers
                self.timed_out = False
                self.held = False
        if self.sim_time:  # lockstep: the plant's next sample waits until both commands are taken here
            self._command_stamps[i] = stamp_ns(msg.header.stamp)
            if None not in self.pressure_command:
                set_stamp(self._taken.stamp, min(self._command_stamps))
                self._taken_pub.publish(self._taken)

    # --- the pressure loop: runs in the CAN receive thread, on each pressure PDO ---------------
    def on_counts(self, counts, t):
        wire = self.rx.wire_delay() if self.rx is not None else None
        self.angle.add(t if wire is None else t - wire, self.escale.counts_to_angle(counts))

    def on_pressures(self, p1_abs, p2_abs, t):
        if self._rt_thread != threading.get_ident():
            self._realtime_thread()
        self.sample_rate.tick()
        with self._lock:
            if self.shutting_down:
                return
            self.sample_at = t
            self.pressures = (p1_abs - self.atm, p2_abs - self.atm)
            if not self.pressure_mode or not self.active:
                return
            sent = self.rx.last_frame_time if self.rx is not None else None  # bus time (same host)
            # the sample's age on the wire; in lockstep the plant waits, so the regulator's default applies
            wire = self.rx.wire_delay() if self.rx is not None else None
            age = None if wire is None else min(max(wire, 0.0), 0.1)
            # when it was taken, unbounded (a stalled receive thread delivers samples bunched)
            taken = t if wire is None else t - wire
            self.phi = self.angle.at(taken)  # the angle when these pressures were taken
            try:
                if self._command_fresh(t):
                    set_points = self.loop.set_points
                    self.commanded = self.loop.update(t, self.pressures[0], self.pressures[1], self.phi, age, taken)
                    self.trace.sample(t, taken, *self.pressures, self.phi, set_points, self.loop.bits)
                else:  # not driven: the reading is still watched (a sensor fault that comes and goes meanwhile)
                    self.loop.observe(t, self.pressures[0], self.pressures[1], self.phi, taken)
                    self.trace.sample(t, taken, *self.pressures, self.phi, None, None)
            except Exception as e:
                self._loop_failed(e)
            self._apply(t, force=self.sim_time)  # lockstep: every sample is answered on the bus
            if sent is not None:  # this sample's decision is on the bus (or nothing needed changing)
                lat = time.time() - sent
                self.inner_latency.append(lat)
                if lat > INNER_DEADLINE_S:
                    self.count("inner_deadline_misses")

    def _loop_failed(self, e: Exception):
        """The pressure loop raised on a sample (a bug): all closed, its state started afresh, ERROR.
        Left alone, the CAN thread's notifier only logged each failure, and the valves stayed as
        the last decision had set them (in a respawn trial for 2 s, until the node ended: docs/reliability.md)."""
        now = time.monotonic()  # (``t`` is simulated time in lockstep; the diagnostics judge on this clock)
        self.commanded = 0
        self.loop.reset(rearm=True)
        self.count("loop_errors")
        self.loop_error = (now, f"{type(e).__name__}: {e}")
        self.get_logger().error(f"pressure loop failed: {self.loop_error[1]}: all valves closed, the loop started "
                                f"afresh (failures so far: {self.counters['loop_errors']})\n"
                                + "".join(traceback.format_exception(e)), throttle_duration_sec=LOOP_ERROR_LOG_S)

    def _command_age(self, stamp) -> float:
        """Age [s] of a pressure command by its stamp (the sensor sample it answers, system clock
        of this host). 0 under use_sim_time (lockstep: the plant waits for it), with no stamp, or
        when the stamp is implausible (> 5 s off: another host's clock) — then arrival counts."""
        t = stamp_ns(stamp) * 1e-9
        if self.sim_time or t <= 0.0:
            return 0.0
        age = time.time() - t
        return age if 0.0 < age < 5.0 else 0.0

    def _command_fresh(self, now) -> bool:
        return self.last_command_at is not None and now - self.last_command_at <= self.p["command_timeout"]

    def _vent(self, now) -> int:
        """Outlets of the muscles measured above pressure_limit (pressure mode, fresh samples)."""
        if not self.pressure_mode or self.sample_at is None or now - self.sample_at > self.p["command_timeout"]:
            return 0
        lim = self.p["pressure_limit"]
        return (0x2 if self.pressures[0] > lim else 0) | (0x8 if self.pressures[1] > lim else 0)

    def _target(self, now) -> int:
        if not self.active:
            return 0
        if not self._command_fresh(now):
            if not self.timed_out:
                self.timed_out = True
                self.count("command_timeouts")
                if self.pressure_mode:
                    self.loop.reset()
            return self._vent(now)
        hold = self.p["max_open_time"]
        last = self.sample_at if self.pressure_mode else self.last_command_at
        if hold > 0 and (last is None or now - last > hold):
            if self.commanded and not self.held:
                self.held = True
                self.count("held_for_late_samples" if self.pressure_mode else "held_for_late_commands")
            return 0
        self.held = False
        if self.fault:
            return self._vent(now)
        return self.commanded

    def _apply(self, now, force=False):
        """Write the target byte if it changed (or is due for a refresh); caller holds the lock."""
        if self.master is None:
            return
        bits = self._target(now)
        if not force and bits == self.written and now - self.written_at < self.p["refresh_period"]:
            return
        try:
            self.master.write_outputs(bits)
        except Exception as e:  # dropped by tick(): the CAN thread cannot stop its own notifier
            self.write_error = f"write failed: {type(e).__name__}: {e}"
            return
        self.written, self.written_at = bits, now
        self.trace.write(now, bits)
        if self.pressure_mode:  # what went out, for the air balance (it may not be the loop's decision)
            self.loop.wrote(now, bits)
        if self.active:
            self.state_pub.publish(UInt8(data=bits))

    def tick(self):
        if not self.configured:
            return
        now = time.monotonic()  # the bus and the devices' heartbeats: wall clock
        if self.master is None:
            self.fault = "bus not open"
            self._connect(now)
            if self.master is None:
                return
        broken = self.master.broken() or self.write_error
        if broken:
            self.write_error = None
            self._drop(now, broken)
            return
        silent = [f"{n} (0x{self.master.nodes[n].id:02X})" for n in self.master.nodes
                  if self.master.heartbeat_age(n, now) > self.p["device_heartbeat_timeout"]]
        self.fault = f"no heartbeat from {', '.join(silent)}" if silent else None
        self._log_device_states(silent)
        if self.p["configure_devices"]:
            self._configure()
        try:
            if self.active:
                self.master.ensure_operational(now, self.p["nmt_start_retry"])
        except Exception as e:
            self._drop(now, f"NMT failed: {type(e).__name__}: {e}")
            return
        with self._lock:
            self._apply(self.control_time())
        self._log_faults()
        self._write_trace()

    def _log_faults(self):
        """One log line per new detection of the pressure loop's checks (leak, stuck valve,
        pressure not following, reading step): the diagnostics say it at their rate, the log keeps
        it. A reading step is logged as detected (a spike may be gone by now)."""
        seen = self.loop.fault_counts
        if seen != self._faults_seen:
            new = [n > m for n, m in zip(seen, self._faults_seen)]
            if new[0] or new[1]:
                reading = self.loop.reading.faults  # logged below, as detected
                for level, message in self.loop.faults:  # (rclpy: one severity per call site)
                    if message in reading:
                        continue
                    if level == "ERROR":
                        self.get_logger().error(message)
                    else:
                        self.get_logger().warning(message)
                # a leak WARN can come and go between two of these calls: counted, then in no line
                # (seen in a starved demo run, 2026-12-22); an ERROR stays latched until logged
                last = self.loop.drift.last
                muscle = last[1].split(":", 1)[0] + ":" if last is not None else None  # "muscle N:"
                if new[0] and last is not None and not any(v is not None and v[1].startswith(muscle)
                                                           for v in self.loop.drift.verdict):
                    self.get_logger().warning(f"{last[1]} (detected at {last[0]:.3f} s, gone again since)")
            if new[2] and self.loop.reading.last is not None:
                steps = seen[2] - self._faults_seen[2]
                self.get_logger().error(self.loop.reading.last[1] + (f" ({steps} steps since the last line)"
                                                                     if steps > 1 else ""))
            self._faults_seen = seen

    def _write_trace(self):
        """On a new detection of the pressure loop's checks: its last seconds to a CSV
        (control/fault_trace.py), named in the log. A file that cannot be written is said, not raised."""
        loop = self.loop
        seen = loop.fault_counts
        if seen == self._traced_seen:
            return
        before, self._traced_seen = self._traced_seen, seen
        with self._lock:
            rows = self.trace.take()
            faults = [f"{level} {message}" for level, message in loop.faults]
            # what fired since the last trace (a check's last detection may be an older trace's)
            new = [(check, x) for check, x, n, n0 in (("drift", loop.drift.last, seen[0], before[0]),
                                                    ("reading", loop.reading.last, seen[2], before[2]))
                   if n > n0 and x is not None]
        if rows is None:
            return
        p = self.p
        node, now = self.get_fully_qualified_name(), time.gmtime()
        label = node.strip("/").replace("/", "_")
        name = f"fault_trace_{label}_{time.strftime('%Y%m%d-%H%M%S', now)}_{self.trace.files}.csv"
        header = [f"{node}, {time.strftime('%Y-%m-%dT%H:%M:%SZ', now)}: "
                  f"detections {seen[0]}, plausibility trips {seen[1]}, reading steps {seen[2]}",
                  *(f"standing: {f}" for f in faults),
                  *(f"{check} detection at {t:.3f} s: {m}" for check, (t, m) in new),
                  *(["plausibility trip"] if seen[1] > before[1] else []),
                  "t_s, taken_s: control clock (monotonic, or simulated under use_sim_time); pressures gauge Pa; "
                  "bits: the valve byte written (0x1/0x2 muscle 1 inlet/outlet, 0x4/0x8 muscle 2)",
                  # what `pam-actuator fault-trace` replays it with
                  *replay_header(config_file(p["muscle_file"]), config_file(p["rig_file"]),
                                 {q.name: p[q.name] for q in REGULATOR_PARAMS})]
        directory = p["fault_trace.dir"] or _ros_log_dir()
        try:
            path = write_csv(Path(directory) / name, rows, header)
            self.trace.keep(path)
        except OSError as e:
            return self.get_logger().warning(f"fault trace not written to {directory}: {e}")
        self.get_logger().info(f"fault trace ({len(rows)} rows, the last {p['fault_trace.seconds']:g} s): {path}")

    def _log_device_states(self, silent):
        """One INFO line per device state change (NMT state as heard, or silent), so a normal run's
        log says when the devices went operational."""
        for name in self.master.nodes:
            label = f"{name} (0x{self.master.nodes[name].id:02X})"
            state = "silent" if label in silent else self.master.state(name)
            if self._device_state.get(name) != state:
                if name in self._device_state or state != "silent":
                    self.get_logger().info(f"{label}: {state}")
                self._device_state[name] = state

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
    def _loop_values(self) -> tuple[dict, list]:
        """The pressure loop's diagnostic values and faults, read under the lock: the CAN thread
        updates the loop meanwhile (reading the drift check's intervals mid-update raised 'deque
        mutated during iteration' and ended the process, fresh-clone run R)."""
        with self._lock:
            loop = self.loop
            sp = loop.set_points
            vals = {"p1_set_point_kpa_gauge": sp[0] / 1e3 if sp else math.nan,
                    "p2_set_point_kpa_gauge": sp[1] / 1e3 if sp else math.nan,
                    "valve_openings_m1": loop.valve_openings[0], "valve_openings_m2": loop.valve_openings[1],
                    "plausibility_trips": loop.plausibility.trips,
                    "drift_detections": loop.drift.detections,
                    "reading_check": "on" if loop.reading.enabled else "off (sample times unknown on this interface)",
                    "reading_steps": loop.reading.detections,
                    "reading_step_peak": round(loop.reading.peak, 3),  # ≥ 1 is a step: the margin a clean reading left
                    **{f"reading_offset_m{i + 1}_kpa": m.offset / 1e3 for i, m in enumerate(loop.reading.m)},
                    **{f"closed_valve_rate_m{i + 1}_kpa_s": (math.nan if r is None else r / 1e3)
                       for i, r in enumerate(loop.drift.rates())},
                    **{f"closed_samples_m{i + 1}": "{1} in {0} intervals".format(*loop.drift.drift.evidence(i))
                       for i in (0, 1)},
                    "flow_correction_m1": "fill %.2f exhaust %.2f" % loop.flow_corrections[0],
                    "flow_correction_m2": "fill %.2f exhaust %.2f" % loop.flow_corrections[1]}
            return vals, (loop.faults if self.pressure_mode else [])

    def diagnostics(self):
        now = time.monotonic()
        loop_vals, faults = self._loop_values()
        vals = {"mode": self.p["mode"], "can.interface": self.p["can.interface"], "can.channel": self.p["can.channel"],
                "outputs": f"0x{(self.written or 0):02X}", "commanded": f"0x{self.commanded:02X}",
                "commands": self.counters.get("commands", 0), "command_rate_hz": self.command_rate.rate(),
                "command_timeouts": self.counters.get("command_timeouts", 0),
                "pressure_sample_rate_hz": self.sample_rate.rate(),
                **{f"rt.{k}": v for k, v in self.rt.items()},
                **loop_vals,
                **self.inner_latency.p50_p99_ms("inner_latency"),
                "inner_latency_samples": len(self.inner_latency),
                **self.command_age.p50_p99_ms("command_age")}
        vals["lifecycle"] = self.lifecycle_label()
        if not self.configured:
            return WARN, "unconfigured: bus closed, valves not driven (waiting for configure)", vals
        if self.master is None:
            vals["last_error"] = self.connector.last_error
            return ERROR, f"CAN bus not open ({self.connector.last_error or 'connecting'}): all valves closed", vals
        for n in self.master.nodes:
            vals[f"{n}.state"] = self.master.state(n)
            vals[f"{n}.heartbeat_age_ms"] = round(1000 * min(self.master.heartbeat_age(n, now), 1e6), 1)
        if self.fault:
            return ERROR, f"{self.fault}: all valves closed", vals
        if self.loop_error is not None and now - self.loop_error[0] < LOOP_ERROR_LOG_S:
            return ERROR, f"pressure loop failed ({self.loop_error[1]}): all valves closed", vals
        if not self.active:
            return WARN, "inactive: all valves closed, devices PRE-OPERATIONAL (waiting for activate)", vals
        if faults:  # plausibility trips and closed-valve drift (leaks, stuck valves)
            level = ERROR if any(lv == "ERROR" for lv, _ in faults) else WARN
            return level, "; ".join(m for _, m in faults), vals
        if any(self.master.state(n) != "OPERATIONAL" for n in self.master.nodes):
            return WARN, "devices not OPERATIONAL yet", vals
        many = self._many_commanders(now, vals)
        if many:
            return WARN, many, vals
        what = "pressure command" if self.pressure_mode else "valves/command"
        if self.timed_out:
            return OK, f"idle ({self.p['mode']} mode): no fresh {what}, all valves closed", vals
        return OK, "regulating pressures" if self.pressure_mode else "driving valves (direct mode)", vals

    def _many_commanders(self, now, vals) -> str | None:
        """What to say when a command topic has had more than one publisher for MANY_COMMANDERS_S
        (``command_publishers`` in ``vals``: the most on any of them); None otherwise."""
        counts = {t: self.count_publishers(t) for t in self._command_topics[self.pressure_mode]}
        topic, n = max(counts.items(), key=lambda kv: kv[1])
        vals["command_publishers"] = n
        if n <= 1:
            self._many_commanders_since = None
            return None
        self._many_commanders_since = self._many_commanders_since or now
        if now - self._many_commanders_since < MANY_COMMANDERS_S:
            return None
        return (f"{n} publishers of {topic} for {now - self._many_commanders_since:.0f} s: commands from more "
                "than one source take turns at the valves (another graph in this namespace and ROS domain?)")

    def on_exit(self):
        """Whatever the state: "all closed" out, heartbeat stopped, bus closed."""
        with self._lock:  # the pressure loop (CAN thread) writes nothing after this
            self.shutting_down = True
        if self._close_bus():
            self.get_logger().info("shut down: all valves closed (0x00 written), heartbeat stopped")

    def _close_bus(self) -> bool:
        """Write "all closed", stop the heartbeat and close the bus; True if it was open."""
        with self._lock:
            master, self.master, self.rx, self.written = self.master, None, None, None
        if master is None:
            return False
        try:
            master.write_outputs(0)
        except Exception:
            pass
        if self.active:
            self.state_pub.publish(UInt8(data=0))
        master.close(final_outputs=0)
        return True


def _ros_log_dir() -> str:
    import rclpy.logging
    return rclpy.logging.get_logging_directory()


def main(args=None):
    raise SystemExit(run(ValveDriver, args))


if __name__ == "__main__":
    main()
