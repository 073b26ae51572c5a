"""The master side of the bus, used by the valve_driver and sensor_bridge nodes (no rclpy here).

``Connector`` opens the bus with back-off and says once, clearly, why it cannot; ``NmtMaster``
starts the devices, produces the master heartbeat, watches the devices' heartbeats and writes the
valve outputs through RPDO1; ``SensorReceiver`` decodes the sensor TPDOs (checking length and
range, counting what it drops). The PDO layouts come from the same EDS files as the emulation.
"""
from __future__ import annotations

import math
import threading
import time
from typing import Callable

import can
import canopen

from ..paths import config_file
from .codec import TIME_COB_ID, EncoderScale, PressureScale, decode_time_of_day
from .interfaces import open_bus, what_to_check

OPERATIONAL = "OPERATIONAL"


class Connector:
    """Open (interface, channel, bitrate) with exponential back-off. ``poll(now)`` returns a bus
    once it is open; failures are reported through ``log_error`` once per outage (not per retry)."""

    def __init__(self, interface: str, channel: str, bitrate: int | None, log_error: Callable[[str], None],
                 log_info: Callable[[str], None] = lambda s: None, retry_initial_s: float = 0.5,
                 retry_max_s: float = 10.0):
        self.interface, self.channel, self.bitrate = interface, channel, bitrate
        self.log_error, self.log_info = log_error, log_info
        self.retry_initial_s, self.retry_max_s = retry_initial_s, retry_max_s
        self._delay = retry_initial_s
        self._next_try = 0.0
        self._reported = False
        self.failures = 0
        self.last_error = ""

    def poll(self, now: float) -> can.BusABC | None:
        if now < self._next_try:
            return None
        try:
            bus = open_bus(self.interface, self.channel, self.bitrate)
        except Exception as e:  # python-can raises many types (CanError, OSError, ValueError, ImportError)
            self.failures += 1
            self.last_error = f"{type(e).__name__}: {e}".strip()
            if not self._reported:
                self._reported = True
                self.log_error(f"cannot open CAN bus interface={self.interface} channel={self.channel} "
                               f"bitrate={self.bitrate}: {self.last_error}; "
                               f"{what_to_check(self.interface, self.channel)}"
                               f" -- retrying with back-off up to {self.retry_max_s:g} s")
            self._next_try = now + self._delay
            self._delay = min(self._delay * 2.0, self.retry_max_s)
            return None
        if self._reported:
            self.log_info(f"CAN bus {self.interface}:{self.channel} open after {self.failures} failed attempt(s)")
        self._reported = False
        self._delay = self.retry_initial_s
        self.failures = 0
        return bus

    def lost(self, now: float, reason: str):
        """The open bus failed: report once and retry soon."""
        self.last_error = reason
        self.log_error(f"CAN bus {self.interface}:{self.channel} lost ({reason}); "
                       f"{what_to_check(self.interface, self.channel)} -- reconnecting")
        self._reported = True
        self._next_try = now + self.retry_initial_s


class _ErrorSink(can.Listener):
    """Marks a receive-thread error as handled: the notifier keeps it in ``.exception`` (which
    ``broken()`` reports once) instead of printing a thread traceback. python-can's notifier then
    reads on, and a dead bus (a closed remote connection, a SocketCAN interface down) fails each
    read at once: without a pause that thread spins a core until the node closes the bus, and at
    SCHED_FIFO (the valve driver's loop) it can keep the node's own executor from ever doing so."""

    #: the receive thread's pause after a failed read [s]
    BACKOFF_S = 0.05

    def on_message_received(self, msg):
        pass

    def on_error(self, exc):
        time.sleep(self.BACKOFF_S)


def _network(bus: can.BusABC) -> canopen.Network:
    net = canopen.Network(bus)
    net.listeners.append(_ErrorSink())
    net.notifier = can.Notifier(bus, net.listeners, 0.5)
    return net


def notifier_fault(net: canopen.Network) -> str | None:
    """None, or why the network's CAN notifier thread died (the bus connection is broken)."""
    exc = net.notifier.exception if net.notifier is not None else None
    return None if exc is None else f"{type(exc).__name__}: {exc}"


def close_network(net: canopen.Network, bus: can.BusABC):
    try:
        if net.notifier is not None:
            net.notifier.stop(1.0)
    finally:
        try:
            bus.shutdown()
        except Exception:
            # a dead remote connection cannot be closed cleanly; mark it closed so that
            # BusABC.__del__ does not try (and print) again
            bus._is_shutdown = True


class NmtMaster:
    """NMT master for the I/O module and the encoder on an open bus."""

    def __init__(self, bus: can.BusABC, io_node_id: int = 0x10, encoder_node_id: int = 0x20,
                 master_node_id: int = 0x01, heartbeat_period_s: float = 0.02,
                 io_eds: str | None = None, encoder_eds: str | None = None):
        self.bus = bus
        self.network = _network(bus)
        self.master_node_id = master_node_id
        self.heartbeat_period_s = heartbeat_period_s
        self.nodes = {"io": self.network.add_node(io_node_id, str(io_eds or config_file("io_module.eds"))),
                      "encoder": self.network.add_node(encoder_node_id,
                                                       str(encoder_eds or config_file("encoder.eds")))}
        self.nodes["io"].rpdo.read(from_od=True)
        self._rpdo = self.nodes["io"].rpdo[1]
        self.heard_at: dict[str, float | None] = {k: None for k in self.nodes}
        self.heard_state: dict[str, int | None] = {k: None for k in self.nodes}
        self._start_sent_at: dict[str, float] = {k: -1e9 for k in self.nodes}
        self.configured: dict[str, bool] = {k: False for k in self.nodes}
        for name, node in self.nodes.items():
            node.nmt.add_heartbeat_callback(self._heartbeat_cb(name))
        self._hb_task = None
        self.write_listeners: list = []  # called with each valve byte written to the bus

    def _heartbeat_cb(self, name):
        def cb(state):
            self.heard_at[name] = time.monotonic()
            self.heard_state[name] = state
            if state == 0:  # boot-up: the device forgot its SDO configuration
                self.configured[name] = False
        return cb

    def start_heartbeat(self):
        if self._hb_task is None:
            self._hb_task = self.network.send_periodic(0x700 + self.master_node_id, [0x05], self.heartbeat_period_s)

    def stop_heartbeat(self):
        if self._hb_task is not None:
            try:
                self._hb_task.stop()
            finally:
                self._hb_task = None

    def state(self, name: str) -> str:
        return self.nodes[name].nmt.state

    def heartbeat_age(self, name: str, now: float) -> float:
        t = self.heard_at[name]
        return float("inf") if t is None else now - t

    def ensure_operational(self, now: float, retry_s: float = 0.5):
        """Send NMT start to each device not reporting OPERATIONAL (boot-up, pre-op after its
        heartbeat consumer fired, ...), at most once per ``retry_s``."""
        for name, node in self.nodes.items():
            if self.heard_state[name] != 0x05 and now - self._start_sent_at[name] >= retry_s:
                self._start_sent_at[name] = now
                node.nmt.state = "OPERATIONAL"  # NMT start

    def enter_pre_operational(self):
        """NMT "enter PRE-OPERATIONAL" to each device: no PDOs either way (the I/O module ignores
        RPDOs there and applies its error behaviour: outputs 0); the next start is sent at once."""
        for name, node in self.nodes.items():
            node.nmt.state = "PRE-OPERATIONAL"
            self._start_sent_at[name] = -1e9

    def configure(self, name: str, pdo_period_s: float | None = None, heartbeat_period_s: float | None = None,
                  consumer_time_s: float | None = None):
        """Write the communication parameters by SDO (expedited, ~1 ms each): sensor TPDO event
        timer (0x1800/0x1801:05), device heartbeat period (0x1017) and, for the I/O module, the
        heartbeat consumer entry for this master (0x1016:01). None leaves the device default."""
        node = self.nodes[name]
        if pdo_period_s:
            com = 0x1801 if name == "io" else 0x1800
            node.sdo[com][5].raw = max(1, int(round(pdo_period_s * 1000)))
        if heartbeat_period_s:
            node.sdo[0x1017].raw = max(1, int(round(heartbeat_period_s * 1000)))
        if consumer_time_s and name == "io":
            node.sdo[0x1016][1].raw = (self.master_node_id << 16) | max(1, int(round(consumer_time_s * 1000)))
        self.configured[name] = True

    def write_outputs(self, bits: int):
        self._rpdo[0].raw = bits & 0xFF
        self._rpdo.transmit()
        for fn in self.write_listeners:  # e.g. identification records what really went out
            fn(bits & 0xFF)

    def broken(self) -> str | None:
        """None, or why the bus connection is broken (notifier thread died)."""
        return notifier_fault(self.network)

    def close(self, final_outputs: int | None = 0):
        try:
            if final_outputs is not None:
                self.write_outputs(final_outputs)
        except Exception:
            pass
        self.stop_heartbeat()
        close_network(self.network, self.bus)


class MonotonicToClock:
    """A monotonic time [s] → the same instant on another clock [ns] (the system clock, the ROS
    clock), as monotonic + offset. The offset comes from the pair of monotonic reads that brackets
    the other clock's read most tightly, of three, measured again every ``REFRESH_S``. A time
    converted with reads of its own (the other clock now, less the age on the monotonic one) carries
    whatever held the thread between those reads: another thread's turn at the GIL, a preemption.
    Beside two CPU hogs that put milliseconds, in bursts, into the sample times and stamps (run MA)."""

    REFRESH_S = 1.0

    def __init__(self, other_ns, monotonic=time.monotonic):
        self._other_ns, self._mono = other_ns, monotonic
        self._offset_ns = 0
        self._next = -math.inf

    def __call__(self, t_mono: float) -> int:
        now = self._mono()
        if now >= self._next:
            self._next = now + self.REFRESH_S
            self._offset_ns = self._measure()
        return int(round(t_mono * 1e9)) + self._offset_ns

    def _measure(self) -> int:
        best = None
        for _ in range(3):
            m0 = self._mono()
            other = self._other_ns()
            m1 = self._mono()
            if best is None or m1 - m0 < best[0]:
                best = (m1 - m0, other - int(round(0.5 * (m0 + m1) * 1e9)))
        return best[1]


class SensorReceiver:
    """Decodes the pressure TPDO of the I/O module and the position TPDO of the encoder.

    Callbacks run in the CAN notifier thread: ``on_pressures(p1_abs_pa, p2_abs_pa, t)`` and
    ``on_counts(counts, t)`` with t = time.monotonic() at receipt, or with ``sim_time`` the
    simulated time [s] of the last CANopen TIME frame (the lockstep plant sends one before each
    sample, so t is the sample's exact time; no sample is passed on before the first TIME);
    ``last_frame_time`` is the bus timestamp (time.time()) of the frame being handled (either PDO),
    ``last_receipt`` the t it was passed on with.
    With ``network`` it decodes the PDOs of an existing canopen network (every node on the bus sees
    every PDO) instead of opening one. Frames of the wrong length or with values out of range are
    dropped and counted in ``counters``.
    """

    def __init__(self, bus: can.BusABC, on_pressures, on_counts, io_node_id: int = 0x10,
                 encoder_node_id: int = 0x20, pressure_scale: PressureScale = PressureScale(),
                 encoder_scale: EncoderScale = EncoderScale(), io_eds: str | None = None,
                 encoder_eds: str | None = None, network: canopen.Network | None = None,
                 sim_time: bool = False):
        self.bus = bus
        self._own_network = network is None  # the valve driver shares its master's network
        self.network = _network(bus) if network is None else network
        self.pressure_scale, self.encoder_scale = pressure_scale, encoder_scale
        self.on_pressures, self.on_counts = on_pressures, on_counts
        self.counters = {"pressure_frames": 0, "encoder_frames": 0, "bad_length": 0, "out_of_range": 0,
                         "before_time": 0}
        self._lock = threading.Lock()
        self.last_frame_time = self.last_receipt = None
        self._to_wall_ns = MonotonicToClock(time.time_ns)
        self.sim_time = sim_time
        self.time_s = None  # simulated time of the last TIME frame [s] (sim_time only)
        net = self.network
        io = (net[io_node_id] if io_node_id in net
              else net.add_node(io_node_id, str(io_eds or config_file("io_module.eds"))))
        enc = (net[encoder_node_id] if encoder_node_id in net
               else net.add_node(encoder_node_id, str(encoder_eds or config_file("encoder.eds"))))
        io.tpdo.read(from_od=True)
        enc.tpdo.read(from_od=True)
        self._pmap = next(m for m in io.tpdo.map.values() if m.enabled and len(m) and m[0].index == 0x6401)
        self._emap = next(m for m in enc.tpdo.map.values() if m.enabled and len(m) and m[0].index == 0x6004)
        self._plen = self._pmap.length // 8
        self._elen = self._emap.length // 8
        self._pmap.add_callback(self._on_pressure_pdo)
        self._emap.add_callback(self._on_encoder_pdo)
        if sim_time:
            net.subscribe(TIME_COB_ID, self._on_time)

    def _on_time(self, can_id, data, timestamp):
        t_ns = decode_time_of_day(bytes(data))
        if t_ns is None:
            return self._count("bad_length")
        self.time_s = t_ns * 1e-9

    def _time(self):
        return self.time_s if self.sim_time else time.monotonic()

    def wire_delay(self) -> float | None:
        """How long the frame being handled took from the bus to its receipt [s], by its bus
        timestamp (same host; unbounded: a clock step can make it negative), so the receipt less it
        is the bus time on the monotonic clock; None under sim_time (the lockstep plant waits) or
        without a timestamp."""
        if self.sim_time or self.last_frame_time is None or self.last_receipt is None:
            return None
        return self._to_wall_ns(self.last_receipt) * 1e-9 - self.last_frame_time

    def _count(self, key):
        with self._lock:
            self.counters[key] += 1

    def _on_pressure_pdo(self, m):
        t = self.last_receipt = self._time()
        self.last_frame_time = m.timestamp
        if len(m.data) != self._plen:
            return self._count("bad_length")
        if t is None:
            return self._count("before_time")
        raw1, raw2 = m[0].raw, m[1].raw
        if not (self.pressure_scale.valid(raw1) and self.pressure_scale.valid(raw2)):
            return self._count("out_of_range")
        self._count("pressure_frames")
        self.on_pressures(self.pressure_scale.raw_to_abs_pa(raw1), self.pressure_scale.raw_to_abs_pa(raw2), t)

    def _on_encoder_pdo(self, m):
        t = self.last_receipt = self._time()
        self.last_frame_time = m.timestamp
        if len(m.data) != self._elen:
            return self._count("bad_length")
        if t is None:
            return self._count("before_time")
        counts = m[0].raw
        if not self.encoder_scale.valid(counts):
            return self._count("out_of_range")
        self._count("encoder_frames")
        self.on_counts(counts, t)

    def broken(self) -> str | None:
        return notifier_fault(self.network)

    def close(self):
        if self._own_network:
            close_network(self.network, self.bus)
