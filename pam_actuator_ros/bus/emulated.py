"""Emulated rig electronics: the CiA 401 I/O module and the CiA 406 encoder as canopen LocalNodes
built from the same EDS files the master uses, so valve_driver and sensor_bridge run unchanged.

Behaviour of the real devices that is reproduced:
- boot-up message, then PRE-OPERATIONAL with the heartbeat producer (0x1017) running; NMT commands
  from the master move them to OPERATIONAL / STOPPED / PRE-OPERATIONAL;
- I/O module: RPDO1 (0x200+id, 1 byte) drives the digital outputs 0x6200:01 in OPERATIONAL only;
  heartbeat consumer 0x1016:01 (master node-id, time) — canopen's LocalNode has none, so it is
  done here: once the master's heartbeat has been seen, silence longer than the consumer time
  applies the error behaviour (0x6206 error mode / 0x6207 error value: outputs 0 = all valves
  closed) and the module drops to PRE-OPERATIONAL (the master must start it again); leaving
  OPERATIONAL by NMT applies the same error behaviour;
- TPDO2 of the I/O module (0x280+id): 0x6401:01/02 INT16 transducer raw values; TPDO1 of the
  encoder (0x180+id): 0x6004 UINT32 counts; both sent every event timer (0x18xx:05, default 2 ms)
  while OPERATIONAL. SDO writes to 0x1016, 0x1017, 0x18xx:05 take effect.

API for the simulated plant (thread-safe; the rig runs its own threads):

    rig = EmulatedRig(bus_or_channel, io_node_id=0x10, encoder_node_id=0x20, master_node_id=0x01,
                      pressure_scale=PressureScale(), encoder_scale=EncoderScale(),
                      pdo_period_s=None, consumer_timeout_s=None, heartbeat_period_s=None,
                      auto_transmit=True, interface="remote", clock=time.monotonic,
                      thread_priority=0)
    rig.outputs -> int                  valve bits actually driven (0 after heartbeat loss)
    rig.add_output_callback(fn)         fn(bits: int) on every change of the driven outputs
    rig.output_time -> float            time.monotonic() of that change (the RPDO's bus time, at most
                                        10 ms before this emulation's thread got to it)
    rig.output_bus_time -> float        the RPDO's bus time itself, on time.monotonic() (how late the
                                        change acts in a plant is judged against it)
    rig.set_pressures(p1_abs_pa, p2_abs_pa)   absolute Pa -> transducer raw (saturating)
    rig.set_angle(angle_rad)            joint angle -> encoder counts (wraps)
    rig.transmit()                      send the sensor TPDOs now (use with auto_transmit=False)
    rig.transmit_sample(t_ns) -> bool   lockstep: a CANopen TIME frame with t_ns, then both TPDOs;
                                        True when the pressure TPDO went out
    rig.rpdo_count, rig.rpdo_received   RPDO1 frames handled, and a Condition notified on each
    rig.pdo_period_s                    the pressure TPDO's event timer now in force
    rig.states -> {"io": str, "encoder": str}   NMT states
    rig.heartbeat_lost_count, rig.heartbeat_lost_at (on ``clock`` or None)
    rig.heartbeat_loss                  the last loss on the device's clock (``clock``: the
                                        simulated one in lockstep, so the consumer counts the
                                        time the world moved, not the host's stalls): heartbeat_at,
                                        previous_check_at, detected_at (outputs 0 at that check)
    rig.master_heartbeat_max_gap        longest gap between master heartbeats: "on_bus" (frame
                                        timestamps) and "received" (by this emulation)
    rig.consumer_timeout_s -> float     heartbeat consumer time now in force (0x1016:01)
    rig.counters -> {"rpdo_bad_length", "rpdo_ignored_not_operational", "master_heartbeats",
                     "rpdo_late"}: rpdo_late counts the output writes this emulation's thread got to
                     more than LATE_RPDO_S after they were on the bus (a busy host): the outputs
                     switch at the frame's time, but a plant that has run on past it switches late
    rig.thread_priority -> str          what took effect of ``thread_priority`` (SCHED_FIFO for the
                                        devices' two threads, the stand-in for their own firmware,
                                        whose timing does not queue behind the host's processes)
    fault hooks: rig.silence_heartbeat(silent=True, node="both"|"io"|"encoder"),
                 rig.encoder_loss(lost=True), rig.sensor_dropout(dropped=True),
                 rig.send_malformed(kind="pressure"|"encoder", length=3),
                 rig.set_raw_pressures(raw1, raw2), rig.set_raw_counts(counts)
    rig.broken() -> None | str         why the bus connection broke (the owner reopens the rig)
    rig.close()

``bus_or_channel`` is an open python-can bus (not closed by the rig) or a channel string opened
with ``interface`` (a ``ws://`` URL implies "remote") through bus.interfaces.open_bus.
"""
from __future__ import annotations

import logging
import struct
import threading
import time
from typing import Callable

import can
import canopen

from ..paths import config_file
from ..realtime import set_thread_priority
from .codec import TIME_COB_ID, EncoderScale, PressureScale, encode_time_of_day
from .interfaces import open_bus
from .master import MonotonicToClock, _ErrorSink, notifier_fault

OPERATIONAL = "OPERATIONAL"
#: an output write handled this long after its bus time [s] (a sensor period at 500 Hz): the plant,
#: advanced before each sample, may have run past the instant, so the switch lands late
LATE_RPDO_S = 0.002
#: shortest wait of the device thread between its cycles [s]
MIN_WAIT_S = 0.0002


def _u(node: canopen.LocalNode, index: int, sub: int) -> int:
    obj = node.object_dictionary[index]
    if sub is not None and not isinstance(obj, canopen.objectdictionary.ODVariable):
        obj = obj[sub]
    return obj.decode_raw(node.get_data(index, sub if sub is not None else 0))


class EmulatedRig:
    def __init__(self, bus_or_channel, io_node_id: int = 0x10, encoder_node_id: int = 0x20,
                 master_node_id: int = 0x01, pressure_scale: PressureScale = PressureScale(),
                 encoder_scale: EncoderScale = EncoderScale(), pdo_period_s: float | None = None,
                 consumer_timeout_s: float | None = None, heartbeat_period_s: float | None = None,
                 auto_transmit: bool = True, interface: str = "remote",
                 io_eds: str | None = None, encoder_eds: str | None = None,
                 clock: Callable[[], float] = time.monotonic, thread_priority: int = 0):
        if isinstance(bus_or_channel, can.BusABC):
            self._bus, self._own_bus = bus_or_channel, False
        else:
            iface = "remote" if "://" in str(bus_or_channel) else interface
            self._bus, self._own_bus = open_bus(iface, str(bus_or_channel)), True
        self.pressure_scale, self.encoder_scale = pressure_scale, encoder_scale
        self.master_node_id = master_node_id
        self.auto_transmit = auto_transmit
        self.clock = clock  # the heartbeat consumer's time base [s]
        self._priority = thread_priority
        self._rt_threads: set[int] = set()
        self.thread_priority = "normal" if thread_priority <= 0 else "not yet set"
        self._lock = threading.RLock()
        self._callbacks: list[Callable[[int], None]] = []
        self.errors: dict[str, int] = {}  # exceptions the device thread lived through, per place
        self.rpdo_count = 0
        self.rpdo_received = threading.Condition()
        self._outputs = 0
        self._was_operational = False
        self._master_hb_at = None  # consumer armed after the first heartbeat (CiA 301)
        self.heartbeat_lost_count = 0
        self.output_time = self.output_bus_time = time.monotonic()
        self.heartbeat_lost_at = None
        self.heartbeat_loss = None  # {"heartbeat_at", "previous_check_at", "detected_at"} of the last loss
        self._last_check = None
        self._last_hb = None  # (frame timestamp, received monotonic) of the master's last heartbeat
        # the longest gap between two master heartbeats, as sent (frame timestamps) and as received
        # here: tells a starved master from a starved emulation when the consumer fires
        self.master_heartbeat_max_gap = {"on_bus": 0.0, "received": 0.0}
        self.counters = {"rpdo_bad_length": 0, "rpdo_ignored_not_operational": 0, "master_heartbeats": 0,
                         "rpdo_late": 0}
        self._to_wall_ns = MonotonicToClock(time.time_ns)  # one reading of the clock per write
        self._silent = {"io": False, "encoder": False}
        self._encoder_lost = False
        self._sensor_dropout = False
        self._malformed = {"pressure": 0, "encoder": 0}  # wrong TPDO length sent instead (0: off)
        self._raw = [0, 0]
        self._counts = encoder_scale.angle_to_counts(0.0)

        self.network = canopen.Network(self._bus)
        self.io = canopen.LocalNode(io_node_id, str(io_eds or config_file("io_module.eds")))
        self.encoder = canopen.LocalNode(encoder_node_id, str(encoder_eds or config_file("encoder.eds")))
        for node in (self.io, self.encoder):
            self.network.add_node(node)
            node.tpdo.read(from_od=True)
            node.rpdo.read(from_od=True)
            # canopen subscribes a LocalNode's TPDOs for reception too: a foreign frame on the
            # device's own TPDO COB-ID would replace the data it transmits (a real device ignores it)
            for m in node.tpdo.map.values():
                if m.enabled and m.on_message in self.network.subscribers.get(m.cob_id, []):
                    self.network.unsubscribe(m.cob_id, m.on_message)
        if consumer_timeout_s is not None:
            self.io.data_store.setdefault(0x1016, {})[1] = struct.pack(
                "<I", (master_node_id << 16) | int(round(consumer_timeout_s * 1000)))
        if heartbeat_period_s is not None:
            for node in (self.io, self.encoder):
                node.data_store.setdefault(0x1017, {})[0] = struct.pack("<H", int(round(heartbeat_period_s * 1000)))
        self._pressure_pdo = self.io.tpdo[2]
        self._encoder_pdo = self.encoder.tpdo[1]
        if pdo_period_s is not None:
            for m in (self._pressure_pdo, self._encoder_pdo):
                m.event_timer = int(round(pdo_period_s * 1000)) or 1
        self.io.add_write_callback(self._sdo_writer(self._pressure_pdo))
        self.encoder.add_write_callback(self._sdo_writer(self._encoder_pdo))
        self.io.rpdo[1].add_callback(self._on_rpdo)
        self.network.subscribe(0x700 + master_node_id, self._on_master_heartbeat)
        self.network.listeners.append(_ErrorSink())  # a dead bridge: no thread traceback
        self.network.notifier = can.Notifier(self._bus, self.network.listeners, 0.5)
        self._write_sensors()
        for node in (self.io, self.encoder):
            self._boot(node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emulated-rig", daemon=True)
        self._thread.start()

    # --- plant side ----------------------------------------------------------------------
    #: called in the device thread right before a sensor TPDO goes out (the simulated plant
    #: advances its physics to now there, so a TPDO carries the state at its send time)
    before_transmit: Callable[[], None] | None = None

    @property
    def outputs(self) -> int:
        return self._outputs

    @property
    def states(self) -> dict:
        return {"io": self.io.nmt.state, "encoder": self.encoder.nmt.state}

    @property
    def consumer_timeout_s(self) -> float:
        return (_u(self.io, 0x1016, 1) & 0xFFFF) / 1000.0

    def add_output_callback(self, fn: Callable[[int], None]):
        self._callbacks.append(fn)

    def set_pressures(self, p1_abs_pa: float, p2_abs_pa: float):
        self.set_raw_pressures(self.pressure_scale.abs_pa_to_raw(p1_abs_pa),
                               self.pressure_scale.abs_pa_to_raw(p2_abs_pa))

    def set_raw_pressures(self, raw1: int, raw2: int):
        with self._lock:
            self._raw = [int(raw1), int(raw2)]
            self._write_sensors()

    def set_angle(self, angle_rad: float):
        self.set_raw_counts(self.encoder_scale.angle_to_counts(angle_rad))

    def set_raw_counts(self, counts: int):
        with self._lock:
            self._counts = int(counts) & 0xFFFFFFFF
            self._write_sensors()

    def set_raw_inputs(self, raw1: int, raw2: int, counts: int):
        """Both pressures and the encoder count in one write (the plant's per-sample path)."""
        with self._lock:
            self._raw = [int(raw1), int(raw2)]
            self._counts = int(counts) & 0xFFFFFFFF
            self._write_sensors()

    @property
    def pdo_period_s(self) -> float:
        return max(1, self._pressure_pdo.event_timer or 2) / 1000.0

    def transmit(self):
        """Send both sensor TPDOs now (if the devices are OPERATIONAL and not faulted)."""
        self._transmit(self._pressure_pdo)
        self._transmit(self._encoder_pdo)

    def transmit_sample(self, t_ns: int) -> bool:
        """Lockstep: the TIME frame (simulated time of this sample), then both sensor TPDOs, in
        this order on the bus; True when the pressure TPDO went out (an answer is due)."""
        with self._lock:
            try:
                self.network.send_message(TIME_COB_ID, encode_time_of_day(t_ns))
            except (can.CanError, OSError, RuntimeError):
                return False
            sent = self._transmit(self._pressure_pdo)
            self._transmit(self._encoder_pdo)
            return sent

    def _transmit(self, pdo_map) -> bool:
        with self._lock:
            try:
                if pdo_map is self._pressure_pdo:
                    if self.io.nmt.state == OPERATIONAL and not self._sensor_dropout:
                        if self._malformed["pressure"]:
                            self.send_malformed("pressure", self._malformed["pressure"])
                            return False
                        pdo_map.transmit()
                        return True
                elif self.encoder.nmt.state == OPERATIONAL and not self._encoder_lost:
                    if self._malformed["encoder"]:
                        self.send_malformed("encoder", self._malformed["encoder"])
                    else:
                        pdo_map.transmit()
            except (can.CanError, OSError, RuntimeError):
                pass  # a real device does not crash when the bus is gone either
            return False

    # --- fault hooks -----------------------------------------------------------------------
    def silence_heartbeat(self, silent: bool = True, node: str = "both"):
        for name in (("io", "encoder") if node == "both" else (node,)):
            dev = self.io if name == "io" else self.encoder
            self._silent[name] = silent
            if silent:
                dev.nmt.stop_heartbeat()
            else:
                dev.nmt.start_heartbeat(_u(dev, 0x1017, None))

    def encoder_loss(self, lost: bool = True):
        """Encoder unplugged: no heartbeat, no PDOs. On reconnect it boots again (PRE-OPERATIONAL)."""
        with self._lock:
            self._encoder_lost = lost
            if lost:
                self.encoder.nmt.stop_heartbeat()
            else:
                self._boot(self.encoder)

    def sensor_dropout(self, dropped: bool = True):
        """The I/O module stops sending its analog TPDO (heartbeat continues)."""
        self._sensor_dropout = dropped

    def malformed_pdos(self, kind: str = "pressure", length: int = 3):
        """A faulty device: its sensor TPDO goes out ``length`` bytes long instead of the mapped
        length (``length`` 0: correct again). ``kind``: pressure | encoder."""
        self._malformed[kind] = int(length)

    def send_malformed(self, kind: str = "pressure", length: int = 3):
        cob = (self._pressure_pdo if kind == "pressure" else self._encoder_pdo).cob_id
        self.network.send_message(cob, bytes(range(1, length + 1)))

    # --- device internals ------------------------------------------------------------------
    def _boot(self, node):
        node.nmt.state = "INITIALISING"  # sends the boot-up message
        node.nmt.state = "PRE-OPERATIONAL"  # starts the heartbeat producer from 0x1017
        name = "io" if node is self.io else "encoder"
        if self._silent[name]:
            node.nmt.stop_heartbeat()

    def _write_sensors(self):
        raw1, raw2 = (max(-32768, min(32767, r)) for r in self._raw)
        self._pressure_pdo[0].raw = raw1
        self._pressure_pdo[1].raw = raw2
        self._encoder_pdo[0].raw = self._counts
        self.io.data_store.setdefault(0x6401, {}).update({1: struct.pack("<h", raw1), 2: struct.pack("<h", raw2)})
        self.encoder.data_store.setdefault(0x6004, {})[0] = struct.pack("<I", self._counts)

    def _drive(self, bits: int, at: float | None = None, bus: float | None = None):
        with self._lock:
            changed = bits != self._outputs
            self._outputs = bits
            if changed:
                self.output_time = time.monotonic() if at is None else at
                self.output_bus_time = self.output_time if bus is None else bus
            self.io.data_store.setdefault(0x6200, {})[1] = bytes([bits])
        if changed:
            for fn in self._callbacks:
                try:
                    fn(bits)
                except Exception:  # a plant bug must not stop the device
                    self._survived("output callback")

    def _error_behaviour(self, at: float | None = None):
        mode, value = _u(self.io, 0x6206, 1), _u(self.io, 0x6207, 1)
        self._drive((self._outputs & ~mode | value & mode) & 0xFF, at)

    def _realtime(self):
        """SCHED_FIFO ``thread_priority`` for the calling device thread, once per thread (the
        receive thread is python-can's Notifier's, so it is set on its first frame)."""
        tid = threading.get_ident()
        if self._priority <= 0 or tid in self._rt_threads:
            return
        self._rt_threads.add(tid)
        ok, text = set_thread_priority(self._priority)
        self.thread_priority = text if ok else "refused"

    def _on_rpdo(self, pdo_map):
        self._realtime()
        if len(pdo_map.data) != 1:
            self.counters["rpdo_bad_length"] += 1
            return
        if self.io.nmt.state != OPERATIONAL:
            self.counters["rpdo_ignored_not_operational"] += 1
            return
        # the outputs switch when the frame is on the bus (its timestamp, time.time()), not when
        # this emulation's thread gets to it: a real module reacts within microseconds
        ts = pdo_map.timestamp
        now = time.monotonic()
        late = self._to_wall_ns(now) * 1e-9 - ts if ts else 0.0
        if late > LATE_RPDO_S:
            self.counters["rpdo_late"] += 1
        self._drive(pdo_map.data[0], now - min(max(late, 0.0), 0.01), bus=now - max(late, 0.0))
        with self.rpdo_received:
            self.rpdo_count += 1
            self.rpdo_received.notify_all()

    def _on_master_heartbeat(self, can_id, data, timestamp):
        self._realtime()
        self.counters["master_heartbeats"] += 1
        now = time.monotonic()
        if self._last_hb is not None:
            gap = self.master_heartbeat_max_gap
            gap["on_bus"] = max(gap["on_bus"], timestamp - self._last_hb[0])
            gap["received"] = max(gap["received"], now - self._last_hb[1])
        self._last_hb = (timestamp, now)
        self._master_hb_at = self.clock()

    def _sdo_writer(self, pdo_map):
        def on_write(index, subindex, od, data):
            if index == pdo_map.com_record.od.index and subindex == 5:
                pdo_map.event_timer = struct.unpack("<H", data)[0]
        return on_write

    def _check_consumer(self, now: float):
        hb_at, prev, self._last_check = self._master_hb_at, self._last_check, now
        if hb_at is None:
            return
        if now - hb_at > self.consumer_timeout_s:
            self._master_hb_at = None
            self.heartbeat_lost_count += 1
            self.heartbeat_lost_at = now
            # the device's own record of the loss: the last heartbeat, and the check before this
            self.heartbeat_loss = {"heartbeat_at": hb_at, "previous_check_at": prev, "detected_at": now}
            self._error_behaviour(at=now)
            if self.io.nmt.state == OPERATIONAL:
                self.io.nmt.state = "PRE-OPERATIONAL"  # 0x1029 default: communication error -> pre-op

    def _run(self):
        self._realtime()
        next_tx = {id(m): time.monotonic() for m in (self._pressure_pdo, self._encoder_pdo)}
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                self._check_consumer(self.clock())
                op = self.io.nmt.state == OPERATIONAL
                if self._was_operational and not op:
                    self._error_behaviour()
                self._was_operational = op
                if self.auto_transmit:
                    due = [m for m in (self._pressure_pdo, self._encoder_pdo) if now >= next_tx[id(m)]]
                    if due and self.before_transmit is not None:
                        self.before_transmit()  # the devices sample their inputs now (once for both)
                    for m in due:
                        self._transmit(m)
                        period = max(1, m.event_timer or 2) / 1000.0
                        # keep the cadence (a thread woken a little late catches up), but after a
                        # long stall (> 5 periods) restart it instead of bursting
                        nxt = next_tx[id(m)] + period
                        next_tx[id(m)] = nxt if nxt > now - 5 * period else now + period
            except Exception:  # a real device keeps running too: counted and logged, not lost
                self._survived("device cycle")
            wake = min(next_tx.values()) if self.auto_transmit else now + 0.002
            # never a wait of 0: at SCHED_FIFO a cycle that keeps failing before it reschedules
            # would otherwise hold a core
            self._stop.wait(min(0.002, max(MIN_WAIT_S, wake - time.monotonic())))

    def _survived(self, where: str):
        """An exception the device thread lived through: counted (``errors``), the first of each
        place logged with its traceback."""
        self.errors[where] = self.errors.get(where, 0) + 1
        if self.errors[where] == 1:
            logging.getLogger(__name__).exception("emulated device: %s failed (the device keeps running)", where)

    def broken(self) -> str | None:
        """None, or why the bus connection is broken (receive thread died, e.g. bridge gone)."""
        return notifier_fault(self.network)

    def close(self):
        self._stop.set()
        self._thread.join(1.0)
        for node in (self.io, self.encoder):
            try:
                node.nmt.stop_heartbeat()
            except Exception:
                pass
        if self.network.notifier is not None:
            self.network.notifier.stop(1.0)
        if self._own_bus:
            try:
                self._bus.shutdown()
            except Exception:
                self._bus._is_shutdown = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
