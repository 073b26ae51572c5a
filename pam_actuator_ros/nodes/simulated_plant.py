"""simulated_plant: the plant core in real time behind the emulated CANopen I/O module and encoder.

valve_driver and sensor_bridge talk to it over the bus exactly as to the rig: the valve bits the
emulated I/O module really drives (0 after the master's heartbeat is lost) go into the plant,
the plant's sensor readings (noise, ADC, encoder resolution) go out in the devices' TPDOs.
Ground truth for evaluation is published on the sim/ topics (docs/reference.md).

Real time without drift: the plant is advanced by the *measured* elapsed time (not a nominal
period), piecewise at the instants the I/O module switched its outputs (captured by the rig's
output callback), so valve timing is resolved below the tick. It is advanced in the emulated
devices' own thread right before each sensor TPDO (so a TPDO carries the state at its send time,
as a real transducer's would; advanced from the ROS timer instead, a stalled executor let the
devices send stale pressures while the valves stayed open) and on the ROS timer that publishes the
sim/ topics. A stall longer than ``max_catch_up`` is not replayed: the plant skips it (counted in
diagnostics as ``stalls``).

Lockstep (parameter ``lockstep``, `demo --lockstep`), as gz_ros2_control steps its controllers
with the physics: the plant publishes /clock and advances one sensor period at a time; each
sample goes out behind a CANopen TIME frame carrying its simulated time; the next period starts
only after the valve driver's RPDO answering the sample arrived (its bits switch
``lockstep.inner_delay`` after the sample) and, at the outer loop's rate, after the pressure
commands stamped with the sample's time arrived, or after ``lockstep.timeout`` of wall time
(counted in diagnostics). The I/O module's heartbeat consumer counts simulated time too: a host
stall that holds the simulation is no silence of the master. The other nodes run with
``use_sim_time``; the control results then do not depend on the host's load, only the speed of
the simulation does.

Faults and payload change at run time through parameters (``ros2 param set`` or a
SetParameters call); see RUNTIME_PARAMS. The transducer/encoder scaling parameters have the
sensor_bridge's names so one ``/**`` block in the params file keeps both sides consistent; they
override the plant file's sensors section.
"""
from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import replace

import numpy as np
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import UInt8

from .. import realtime
from ..bus.params import CAN_PARAMS, SENSOR_SCALE_PARAMS, eds, sensor_scales
from ..control.params import PAYLOAD_PARAM
from ..params import Param
from ._runtime import (
    COMMANDS_TAKEN,
    COMMON_PARAMS,
    ERROR,
    LOCKSTEP_ACK_TOPIC,
    OK,
    WARN,
    LatestValues,
    PamNode,
    load_actuator,
    run,
    set_stamp,
    stamp_ns,
)

JOINT = "pam_joint"

FAULT_PARAMS = (
    Param("fault.pressure_dropout_1", bool, False, "", None, "muscle 1 transducer signal lost: reads raw 0"),
    Param("fault.pressure_dropout_2", bool, False, "", None, "muscle 2 transducer signal lost: reads raw 0"),
    Param("fault.pressure_tpdo_silent", bool, False, "", None,
          "the I/O module stops sending its analog TPDO (heartbeat continues)"),
    Param("fault.pressure_tpdo_silent_when_open", bool, False, "", None,
          "lockstep: the analog TPDO stops at the first sample with a valve output driven (a stall that "
          "catches a valve open, for the driver's max_open_time); false: sent again"),
    Param("fault.pressure_bias_1", float, 0.0, "Pa", (-1e6, 1e6), "offset added to the muscle 1 reading"),
    Param("fault.pressure_bias_2", float, 0.0, "Pa", (-1e6, 1e6), "offset added to the muscle 2 reading"),
    Param("fault.encoder_loss", bool, False, "", None, "encoder unplugged: no heartbeat, no PDOs, reading frozen"),
    Param("fault.valve_stuck_open", int, 0, "bits", (0, 15), "valves (valve bits) stuck open"),
    Param("fault.valve_stuck_closed", int, 0, "bits", (0, 15), "valves (valve bits) stuck closed (wins over open)"),
    Param("fault.leak_1", float, 0.0, "m³/(s·Pa)", (0.0, 1e-7),
          "ISO 6358 conductance of a leak, muscle 1 to atmosphere"),
    Param("fault.leak_2", float, 0.0, "m³/(s·Pa)", (0.0, 1e-7),
          "ISO 6358 conductance of a leak, muscle 2 to atmosphere"),
    Param("fault.supply_loss", bool, False, "", None, "supply at atmospheric pressure (an open inlet drains)"),
    Param("fault.heartbeat_silence", str, "none", "", None, "devices whose heartbeat stops",
          choices=("none", "io", "encoder", "both")),
    Param("fault.malformed_pdo", str, "none", "", None,
          "devices whose sensor TPDO goes out with a wrong length (3 bytes) instead of the correct one",
          choices=("none", "pressure", "encoder", "both")),
)


LOCKSTEP_PARAMS = (
    Param("lockstep", bool, False, "", None,
          "advance in lockstep with the controllers on a simulated /clock (run the other nodes with use_sim_time)"),
    Param("lockstep.timeout", float, 1.0, "s", (0.001, 10.0),
          "longest wall-clock wait for an answer before the simulation goes on (counted as a timeout)"),
    Param("lockstep.inner_delay", float, 0.0005, "s", (0.0, 0.01),
          "simulated time from a sensor sample to the valve outputs answering it (a quiet host's CAN hop)"),
    Param("lockstep.outer_period", float, 0.0, "s", (0.0, 1.0),
          "period of the pressure commands the plant waits for (0: learnt from their stamps)"),
    Param("lockstep.real_time_factor", float, 1.0, "", (0.0, 100.0),
          "fastest simulated seconds per wall second (0: as fast as the graph answers)"),
    Param("lockstep.ack_slack", float, 0.004, "s", (0.0, 1.0),
          "the plant runs at most this far ahead of each node that acknowledges simulated time on "
          "sim/lockstep_ack (the set-point nodes and the demo's scenario driver)"),
)



class SimulatedPlant(PamNode):
    PARAMS = CAN_PARAMS + COMMON_PARAMS + SENSOR_SCALE_PARAMS + (
        Param("plant_file", str, "plant.yaml", "", None, "plant parameter file (valves, volumes, friction, sensors)"),
        Param("can.master_node_id", int, 0x01, "", (1, 127), "node-ID whose heartbeat the I/O module's 0x1016 watches"),
        Param("seed", int, -1, "", (-1, 2 ** 31 - 1), "sensor noise seed; -1: the plant file's seed"),
        Param("update_rate", float, 250.0, "Hz", (50.0, 5000.0),
              "rate of the plant's timer in the executor: physics to now, sim/valve_outputs (every switch "
              "since the last run), bus check; the sensors are sampled on the devices' own TPDO cadence"),
        Param("publish_rate", float, 500.0, "Hz", (1.0, 5000.0), "rate of the sim/ ground-truth topics"),
        Param("max_catch_up", float, 0.05, "s", (0.001, 1.0),
              "longest stall that is replayed; longer ones are skipped"),
        Param("device_thread_priority", int, 0, "", (0, 99),
              "SCHED_FIFO priority of the emulated devices' threads (their sensor cadence and output "
              "switching stand in for the devices' own firmware); 0: normal scheduling. 45 (bringup --composed, "
              "demo) in the composed process, where the GIL bounds it; as a process of its own it took the CPU "
              "from the control nodes (processes demo: sine 2.47, 1.32° against 0.51, 0.73°). Refused without "
              "the right: normal, one warning"),
        Param("initial_angle", float, 0.0, "rad", (-1.5, 1.5), "arm angle at start"),
        Param("initial_pressure_1", float, 0.0, "Pa", (0.0, 1.0e6), "muscle 1 gauge pressure at start"),
        Param("initial_pressure_2", float, 0.0, "Pa", (0.0, 1.0e6), "muscle 2 gauge pressure at start"),
        PAYLOAD_PARAM,
        Param("external_torque", float, 0.0, "N·m", (-50.0, 50.0), "constant disturbance torque on the shaft"),
    ) + LOCKSTEP_PARAMS + FAULT_PARAMS
    RUNTIME_PARAMS = frozenset({"payload_kg", "external_torque"} | {p.name for p in FAULT_PARAMS})

    def __init__(self, **kwargs):
        super().__init__("simulated_plant", **kwargs)
        from ..paths import config_file
        from ..plant import Plant, load_plant_params
        p = self.p
        self._silent_when_open = "off"  # fault.pressure_tpdo_silent_when_open: off | armed | caught
        self.actuator = load_actuator(self)
        self.atm = self.actuator.rig.atmospheric_pressure_pa
        params = load_plant_params(config_file(p["plant_file"]))
        # one truth for the scaling: the ROS parameters shared with sensor_bridge
        params = replace(params, sensors=replace(params.sensors, pressure_full_scale_pa=p["pressure.full_scale"],
                                                 pressure_adc_counts=p["pressure.raw_full_scale"],
                                                 encoder_counts_per_rev=p["encoder.counts_per_rev"],
                                                 encoder_zero_offset_counts=p["encoder.zero_offset"]))
        self.plant = Plant(self.actuator, params, seed=None if p["seed"] < 0 else p["seed"])
        self.plant.reset(phi=p["initial_angle"], p1=p["initial_pressure_1"], p2=p["initial_pressure_2"])
        if not p["lockstep"]:  # sim/valve_outputs gets every switch, however seldom the timer runs
            self.plant.valve_log = collections.deque(maxlen=10000)
        self.pscale, self.escale = sensor_scales(p, self.atm)  # checks encoder.direction
        for name in ("payload_kg", "external_torque"):
            self.on_param_change(name, p[name])
        self._apply_plant_faults()

        self.pub_js = self.create_publisher(JointState, "sim/joint_states", 10)
        self.pub_p1 = self.create_publisher(FluidPressure, "sim/muscle_1/pressure", 10)
        self.pub_p2 = self.create_publisher(FluidPressure, "sim/muscle_2/pressure", 10)
        self.pub_valves = self.create_publisher(UInt8, "sim/valve_outputs", 10)

        self.rig = None
        self.bus_error = ""
        self._rt_warned = False
        self._bus_retry_at = 0.0
        self._rig_lost_at = None
        # (monotonic time, bits, the RPDO's bus time) from the CAN thread
        self._events: collections.deque = collections.deque()
        # how late each valve change acted against its RPDO's bus time [s]: a real module switches on
        # receipt; this one when the plant's threads get to it (a starved process: late)
        self.switch_late = LatestValues(30000)
        self._plant_lock = threading.Lock()  # the device thread and the executor both advance it
        self._last_outputs = 0
        self.stalls = 0
        self.skipped_s = 0.0
        self._pub_period = 1.0 / p["publish_rate"]
        self.lockstep = p["lockstep"]
        if self.lockstep:
            self._init_lockstep()
        # real time starts before the device thread can call _advance (it starts inside _open_rig:
        # seen racing beside CPU hogs); not again afterwards: the thread has advanced the plant
        # from here meanwhile (a second start put simulated time 0.1 s ahead of wall time)
        self._t0 = self._last = time.monotonic()
        self._open_rig()
        self._next_pub = time.monotonic()
        self.timer = self.create_timer(1.0 / p["update_rate"], self._tick)
        if self.lockstep:
            self._step_thread.start()

    # --- bus ---------------------------------------------------------------------------------
    def _open_rig(self):
        from ..bus.emulated import EmulatedRig
        p = self.p
        try:
            self.rig = EmulatedRig(p["can.channel"], io_node_id=p["can.io_node_id"], auto_transmit=not self.lockstep,
                                   encoder_node_id=p["can.encoder_node_id"], master_node_id=p["can.master_node_id"],
                                   pressure_scale=self.pscale, encoder_scale=self.escale,
                                   interface=p["can.interface"], io_eds=eds(self.p, "can.io_eds"),
                                   encoder_eds=eds(self.p, "can.encoder_eds"),
                                   # lockstep: the module's heartbeat consumer on simulated time (a host
                                   # stall that also holds the simulation is no silence of the master)
                                   clock=(lambda: self._sample_ns * 1e-9) if self.lockstep else time.monotonic,
                                   thread_priority=p["device_thread_priority"])
        except Exception as e:  # bus not there (yet): retry, never crash
            self.rig = None
            msg = f"cannot open {p['can.interface']} bus '{p['can.channel']}': {e}"
            if msg != self.bus_error:
                self.get_logger().error(msg + " (retrying every 1 s)")
            self.bus_error = msg
            self._bus_retry_at = time.monotonic() + 1.0
            return
        if self.bus_error:
            self.get_logger().info("bus open")
        self.bus_error = ""
        rig = self.rig
        if self.lockstep:
            rig.add_output_callback(self._on_outputs_lockstep)
        else:
            rig.add_output_callback(lambda bits: self._events.append((rig.output_time, bits, rig.output_bus_time)))
            self.rig.before_transmit = self._advance
        self._apply_rig_faults()
        self._push_sensors()

    def _push_sensors(self):
        if self.rig is not None:
            m = self.plant.measure()
            self.rig.set_raw_inputs(m.p1_raw, m.p2_raw, self.rig.encoder_scale.angle_to_counts(m.angle))

    # --- real-time loop ----------------------------------------------------------------------
    def _tick(self):
        now = time.monotonic()
        if self.rig is not None and now >= self._bus_retry_at and self.rig.broken():
            # the bus connection died (bridge restarted). A real device stays on its bus, so the
            # old rig keeps running until its heartbeat consumer has applied the error behaviour
            # (outputs 0); then it is reopened.
            if self._rig_lost_at is None:
                self._rig_lost_at = now
                self.count("bus_lost")
                self.bus_error = f"bus connection lost ({self.rig.broken()})"
                self.get_logger().error(self.bus_error + ": reconnecting")
            elif now - self._rig_lost_at > self.rig.consumer_timeout_s + 0.05:
                try:
                    self.rig.close()
                except Exception:
                    pass
                self.rig = None
                self._rig_lost_at = None
                # a device whose consumer fired drives 0 (no-op then)
                t_off = self.plant.t if self.lockstep else now
                self._events.append((t_off, 0, t_off))
        if self.rig is None and now >= self._bus_retry_at:
            self._open_rig()
        if self.lockstep:
            return  # the step thread advances and publishes
        self._advance(sample=False)  # the devices sample the plant themselves before each TPDO
        with self._plant_lock:
            log = self.plant.valve_log
            while log:
                bits = log.popleft()[1]
                if bits != self._last_outputs:
                    self._publish_valves(bits)
            if self.plant.effective_valves() != self._last_outputs or now >= self._next_pub:
                self._publish(now >= self._next_pub)
                if now >= self._next_pub:
                    self._next_pub = max(self._next_pub + self._pub_period, now)

    def _advance(self, sample: bool = True):
        """Plant to now (valve switches at their instants); with ``sample``, sensors into the devices."""
        with self._plant_lock:
            now = time.monotonic()
            gap = now - self._last
            if gap > self.p["max_catch_up"]:  # a stall: do not replay it all at once
                self.stalls += 1
                self.skipped_s += gap - self.p["max_catch_up"]
                self._last += gap - self.p["max_catch_up"]
                events = self._events  # in place: the CAN thread appends to it meanwhile
                for i, (t, b, t_bus) in enumerate(list(events)):
                    events[i] = (max(t, self._last), b, t_bus)
            plant, events = self.plant, self._events
            while events:
                t_ev, bits, t_bus = events[0]
                if t_ev > now:
                    break
                events.popleft()
                if t_ev > self._last:
                    plant.advance(t_ev - self._last)
                    self._last = t_ev
                # an RPDO the device thread handled after the plant had passed its bus time acts
                # from that time: a real I/O module switches on receipt, not when a thread runs
                plant.set_valves(bits, at=plant.t - (self._last - t_ev))
                delay = plant.params.valves.switching_delay_s
                self.switch_late.append(max(self._last, t_ev + delay) - (t_bus + delay))
            if now > self._last:
                plant.advance(now - self._last)
                self._last = now
            if sample:
                self._push_sensors()

    def _publish_valves(self, bits: int):
        self._last_outputs = bits
        self.pub_valves.publish(UInt8(data=int(bits)))

    def _publish(self, all_topics: bool, stamp=None):
        s = self.plant.state
        stamp = stamp or self.get_clock().now().to_msg()
        self._publish_valves(s.valves)
        if not all_topics:
            return
        js = JointState(name=[JOINT], position=[s.phi], velocity=[s.omega], effort=[s.torque])
        js.header.stamp = stamp
        self.pub_js.publish(js)
        for pub, p in ((self.pub_p1, s.p1), (self.pub_p2, s.p2)):
            msg = FluidPressure(fluid_pressure=p + self.atm, variance=0.0)
            msg.header.stamp = stamp
            pub.publish(msg)

    # --- lockstep ------------------------------------------------------------------------------
    def _init_lockstep(self):
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Header
        self.pub_clock = self.create_publisher(Clock, "/clock", 10)
        self._clock_msg = Clock()
        self._sample_ns = 0  # simulated time of the last sample sent
        self._next_pub_sim = 0.0  # simulated time the sim/ topics are next due
        self._answer = threading.Condition()
        self._taken_ns = -1  # sample stamp of the latest pressure commands the valve driver took (both muscles)
        self._outer_last_ns = -1  # latest sample both muscles' commands answered
        self._outer_period_ns = int(round(self.p["lockstep.outer_period"] * 1e9))
        self._outer_learn = self._outer_period_ns == 0
        self._outer_gaps = collections.deque(maxlen=15)
        self._outer_skipped = False  # the last expected answer timed out: no period from the next gap
        self._following = {"inner": True, "outer": True}  # False after 5 timeouts in a row, until an answer
        self._misses = {"inner": 0, "outer": 0}
        # participant -> [acknowledged simulated time, followed, timeouts in a row] (followed once it spoke)
        self._acks: dict[str, list] = {}
        self.outputs_at = {"open": -1.0, "closed": -1.0}  # simulated time of the last switch to either
        self.fault_at = (-1.0, 0, 0)  # simulated time, outputs then, number of fault changes
        self.lockstep_counts = {"steps": 0, "inner_timeouts": 0, "outer_timeouts": 0, "outer_waits": 0,
                                "ack_timeouts": 0, "ack_waits": 0}
        self._stop_steps = threading.Event()
        self._step_thread = threading.Thread(target=self._step_loop, name="lockstep", daemon=True)
        self.create_subscription(Header, LOCKSTEP_ACK_TOPIC, self._on_ack, 50)

    def _on_outputs_lockstep(self, bits):
        """The I/O module switched: inner_delay after the sample it answers (simulated time); the
        instants of the last switch to open / to all closed are kept (diagnostics, safety tests)."""
        t = self._sample_ns * 1e-9 + self.p["lockstep.inner_delay"]
        self._events.append((t, bits, t))
        self.outputs_at["open" if bits else "closed"] = t

    def _on_commands_taken(self, both):
        """The valve driver took both pressure commands answering the sample stamped ``both`` [ns]
        (what the outer wait waits for: the plant's own subscription could get them before the
        driver does, and the driver would then regulate the next sample on the old set-points)."""
        with self._answer:
            self._taken_ns = both
            if both > self._outer_last_ns:
                if self._outer_learn and self._outer_last_ns > 0 and not self._outer_skipped:
                    # the median of recent periods: one odd gap (a sample dropped as late) must not stick
                    self._outer_gaps.append(both - self._outer_last_ns)
                    learnt = int(np.median(self._outer_gaps))
                    if learnt != self._outer_period_ns:
                        self.get_logger().info(f"lockstep: outer loop period {learnt / 1e6:.1f} ms (gaps "
                                               f"{[g / 1e6 for g in self._outer_gaps]} ms)")
                    self._outer_period_ns = learnt
                self._outer_last_ns = both
                self._outer_skipped = False
                self._following["outer"], self._misses["outer"] = True, 0
            self._answer.notify_all()

    def _on_ack(self, msg):
        if msg.frame_id == COMMANDS_TAKEN:
            return self._on_commands_taken(stamp_ns(msg.stamp))
        with self._answer:
            if msg.frame_id not in self._acks:
                self.get_logger().info(f"lockstep: {msg.frame_id} acknowledges simulated time: waiting for it too")
            self._acks[msg.frame_id] = [stamp_ns(msg.stamp), True, 0]
            self._answer.notify_all()

    def _wait_for_acks(self, t_ns):
        """Every participant that follows must have acknowledged t − ack_slack (bounded wait); one
        that stays behind for 5 timeouts in a row is not waited for until it acknowledges again."""
        need = t_ns - int(self.p["lockstep.ack_slack"] * 1e9)

        def behind():
            return [n for n, (ns, followed, _) in self._acks.items() if followed and ns < need]
        with self._answer:
            if not behind():
                return
            self.lockstep_counts["ack_waits"] += 1
            if self._answer.wait_for(lambda: not behind(), self.p["lockstep.timeout"]):
                return
            self.lockstep_counts["ack_timeouts"] += 1
            self.get_logger().info(f"lockstep: at {t_ns / 1e9:.3f} s waited {self.p['lockstep.timeout']} s for "
                                   + ", ".join(f"{n} (at {self._acks[n][0] / 1e9:.3f} s)" for n in behind()),
                                   throttle_duration_sec=1.0)
            for n in behind():
                a = self._acks[n]
                a[2] += 1
                if a[2] >= 5:
                    a[1] = False
                    self.get_logger().warning(f"lockstep: {n} no longer acknowledges simulated time; "
                                              f"going on without waiting for it until it does")

    def _wait(self, kind, cond, predicate) -> bool:
        """Wait (bounded, wall clock) for an answer; a run of 5 timeouts stops the waiting until one comes."""
        with cond:
            ok = cond.wait_for(predicate, self.p["lockstep.timeout"])
        if ok:
            self._misses[kind] = 0
            return True
        self.lockstep_counts[f"{kind}_timeouts"] += 1
        self._misses[kind] += 1
        if self._misses[kind] >= 5:
            self._following[kind] = False
            what = {"inner": "valve outputs", "outer": "pressure commands"}[kind]
            self.get_logger().warning(f"lockstep: no {what} answer the samples; going on without waiting "
                                      f"for them until they do")
        return False

    def _step_loop(self):
        """One sensor period per step: advance, /clock, sample (TIME + TPDOs), wait for the answers."""
        stop = self._stop_steps
        wall0, sim0 = time.monotonic(), 0
        while not stop.is_set():
            rig = self.rig
            if rig is None:
                stop.wait(0.05)
                continue
            period = int(round(rig.pdo_period_s * 1e9))
            t_ns = self._sample_ns + period
            rtf = self.p["lockstep.real_time_factor"]
            if rtf > 0:  # no faster than rtf × real time; behind by more than 0.2 s: re-anchor, no burst
                late = time.monotonic() - (wall0 + (t_ns - sim0) * 1e-9 / rtf)
                if late < 0:
                    stop.wait(-late)
                elif late > 0.2:
                    wall0, sim0 = time.monotonic(), t_ns
            with self._plant_lock:
                self._advance_sim(t_ns * 1e-9)
                self._sample_ns = t_ns
                self.lockstep_counts["steps"] += 1
                set_stamp(self._clock_msg.clock, t_ns)
                self.pub_clock.publish(self._clock_msg)
                due = t_ns * 1e-9 >= self._next_pub_sim
                if due or self.plant.effective_valves() != self._last_outputs:
                    self._publish(due, self._clock_msg.clock)
                    if due:
                        self._next_pub_sim = max(self._next_pub_sim + self._pub_period, t_ns * 1e-9)
                if self._silent_when_open == "armed" and rig.outputs:  # this sample is not sent
                    self._silent_when_open = "caught"
                    rig.sensor_dropout(True)
                    self.fault_at = (t_ns * 1e-9, rig.outputs, self.fault_at[2] + 1)
                self._push_sensors()
            n0 = rig.rpdo_count
            if rig.transmit_sample(t_ns) and (self._following["inner"] or rig.rpdo_count > n0):
                self._following["inner"] = True
                if not self._wait("inner", rig.rpdo_received, lambda: rig.rpdo_count > n0):
                    self.get_logger().info(f"lockstep: no valve outputs answered the sample at {t_ns / 1e9:.3f} s "
                                           f"within {self.p['lockstep.timeout']} s", throttle_duration_sec=1.0)
            # the answer due is the one a period after the last (on the controller's own phase, not
            # this sample's: answers still in flight when this started following, or a controller
            # acting on every other sample, must not make it wait for a sample nobody answers)
            with self._answer:
                due_ns = self._outer_last_ns + self._outer_period_ns - period // 2
                expect = (self._following["outer"] and self._outer_period_ns > 0 and self._outer_last_ns > 0
                          and t_ns >= due_ns)
            if expect:
                self.lockstep_counts["outer_waits"] += 1
                if not self._wait("outer", self._answer, lambda: self._taken_ns >= due_ns):
                    self.get_logger().info(f"lockstep: no pressure commands answered the sample at {t_ns / 1e9:.3f} s "
                                           f"within {self.p['lockstep.timeout']} s (latest answer "
                                           f"{self._taken_ns / 1e9:.3f} s)",
                                           throttle_duration_sec=1.0)
                    with self._answer:  # skip this one: expect the next period's, on the same phase
                        self._outer_last_ns = max(self._outer_last_ns + self._outer_period_ns, self._taken_ns)
                        self._outer_skipped = True
            # the set-points for this time must be out: their nodes lag when starved
            self._wait_for_acks(t_ns)

    def _advance_sim(self, t_s: float):
        """Lockstep: the plant to simulated time t_s, the valve switches at their (simulated) instants."""
        plant, events = self.plant, self._events
        while events and events[0][0] <= t_s:
            t_ev, bits, _ = events.popleft()
            if t_ev > plant.t:
                plant.advance(t_ev - plant.t)
            plant.set_valves(bits)
        if t_s > plant.t:
            plant.advance(t_s - plant.t)

    # --- run-time parameters -----------------------------------------------------------------
    def on_param_change(self, name, value):
        if name == "payload_kg":
            self.plant.payload_kg = self.actuator.load.payload_kg if value < 0 else value
        elif name == "external_torque":
            self.plant.external_torque_nm = value
        elif name == "fault.pressure_tpdo_silent_when_open":  # its time is when it catches (_step_loop)
            self._silent_when_open = "armed" if value else "off"
            self._apply_rig_faults()
        elif name.startswith("fault."):
            self._apply_plant_faults()
            self._apply_rig_faults()
            if self.lockstep:  # when (simulated time) and with which outputs driven a fault came in
                self.fault_at = (self._sample_ns * 1e-9, self.rig.outputs if self.rig is not None else 0,
                                 self.fault_at[2] + 1)

    def _apply_plant_faults(self):
        from ..plant import PlantFaults
        p = self.p
        self.plant.faults = PlantFaults(
            pressure_dropout_1=p["fault.pressure_dropout_1"], pressure_dropout_2=p["fault.pressure_dropout_2"],
            pressure_bias_1_pa=p["fault.pressure_bias_1"], pressure_bias_2_pa=p["fault.pressure_bias_2"],
            encoder_loss=p["fault.encoder_loss"], valve_stuck_open=p["fault.valve_stuck_open"],
            valve_stuck_closed=p["fault.valve_stuck_closed"], leak_1_m3_s_pa=p["fault.leak_1"],
            leak_2_m3_s_pa=p["fault.leak_2"], supply_loss=p["fault.supply_loss"])

    def _apply_rig_faults(self):
        rig, p = self.rig, self.p
        if rig is None:
            return
        silent = p["fault.heartbeat_silence"]
        rig.silence_heartbeat(silent in ("io", "both"), node="io")
        if not p["fault.encoder_loss"]:
            rig.silence_heartbeat(silent in ("encoder", "both"), node="encoder")
        if p["fault.encoder_loss"] != getattr(self, "_encoder_lost", False):
            rig.encoder_loss(p["fault.encoder_loss"])
            self._encoder_lost = p["fault.encoder_loss"]
        rig.sensor_dropout(p["fault.pressure_tpdo_silent"] or self._silent_when_open == "caught")
        bad = p["fault.malformed_pdo"]
        rig.malformed_pdos("pressure", 3 if bad in ("pressure", "both") else 0)
        rig.malformed_pdos("encoder", 3 if bad in ("encoder", "both") else 0)

    def active_faults(self) -> list[str]:
        out = []
        for prm in FAULT_PARAMS:
            if self.p[prm.name] != prm.default:
                out.append(prm.name[len("fault."):])
        return out

    # --- diagnostics / shutdown --------------------------------------------------------------
    def diagnostics(self):
        if self.rig is not None and self.rig.thread_priority == "refused" and not self._rt_warned:
            self._rt_warned = True  # once, at the first status (not on the 250 Hz timer)
            self.get_logger().warning(f"device_thread_priority: SCHED_FIFO {self.p['device_thread_priority']} "
                                      f"refused; the emulated devices run at normal priority ({realtime.HOWTO})")
        with self._plant_lock:  # one snapshot: a stall skipped between the reads would count twice
            s, skipped, stalls = self.plant.state, self.skipped_s, self.stalls
            wall = time.monotonic() - self._t0
        faults = self.active_faults()
        values = {"sim_time": s.t, "wall_time": wall, "skipped_s": skipped, "stalls": stalls,
                  "angle_rad": s.phi, "p1_pa": s.p1 + self.atm, "p2_pa": s.p2 + self.atm,
                  "valve_outputs": s.valves, "payload_kg": self.plant.payload_kg,
                  "faults": ",".join(faults) or "none", "lockstep": self.lockstep,
                  **self.switch_late.p50_p99_ms("valve_switch_late"),
                  "valve_switch_late_max_ms": 1e3 * float(np.max(self.switch_late.values())) if len(self.switch_late)
                  else math.nan}
        if self.lockstep:
            values.update({f"lockstep.{k}": v for k, v in self.lockstep_counts.items()})
            values["lockstep.outer_period_ms"] = self._outer_period_ns / 1e6
            values["lockstep.last_command_s"] = self._taken_ns * 1e-9 if self._taken_ns >= 0 else -1.0
            values["lockstep.outputs_opened_s"] = self.outputs_at["open"]
            values["lockstep.outputs_closed_s"] = self.outputs_at["closed"]
            (values["lockstep.fault_at_s"], values["lockstep.outputs_at_fault"],
             values["lockstep.fault_changes"]) = self.fault_at
            values["lockstep.real_time_factor"] = s.t / wall if wall > 0 else 0.0
        if self.rig is not None:
            st = self.rig.states
            values.update({"io_state": st["io"], "encoder_state": st["encoder"],
                           "master_heartbeat_lost": self.rig.heartbeat_lost_count,
                           "rt.device_thread_priority": self.rig.thread_priority,
                           **{f"device_errors.{k}": n for k, n in self.rig.errors.items()}})
        if self.rig is None:
            return ERROR, self.bus_error or "bus not open", values
        if self.rig.errors:
            return ERROR, f"emulated devices survived exceptions ({self.rig.errors}): a plant bug, see the log", values
        if faults:
            return WARN, f"faults injected: {', '.join(faults)}", values
        return OK, "running", values

    def on_exit(self):
        if self.lockstep:
            self._stop_steps.set()
            self._step_thread.join(2.0)
        if self.rig is not None:
            try:
                self.rig.close()
            finally:
                self.rig = None


def main(args=None):
    raise SystemExit(run(SimulatedPlant, args))


if __name__ == "__main__":
    main()
