"""Emulated devices against the master helpers, across the python-can-remote bridge (no ROS)."""
import time

import can
import pytest

from pam_actuator_ros.bus.bridge import free_port, start_bridge, stop_bridge
from pam_actuator_ros.bus.codec import EncoderScale
from pam_actuator_ros.bus.interfaces import open_bus
from pam_actuator_ros.bus.master import Connector, NmtMaster, SensorReceiver


def wait_for(pred, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.002)
    return pred()


@pytest.fixture(scope="module")
def bridge():
    """One bridge for the module (conftest's is per test)."""
    proc, url = start_bridge()
    yield url
    stop_bridge(proc)


@pytest.fixture
def master(bridge):
    m = NmtMaster(open_bus("remote", bridge))
    yield m
    m.close()


def drive_outputs(rig, master, bits):
    """Heartbeat on, the I/O module OPERATIONAL, ``bits`` driven."""
    master.start_heartbeat()
    assert wait_for(lambda: master.heard_state["io"] is not None)
    master.ensure_operational(time.monotonic(), 0.0)
    assert wait_for(lambda: rig.states["io"] == "OPERATIONAL")
    master.write_outputs(bits)
    assert wait_for(lambda: rig.outputs == bits)


def test_master_starts_devices_and_drives_outputs(rig, master):
    assert rig.states == {"io": "PRE-OPERATIONAL", "encoder": "PRE-OPERATIONAL"}
    master.start_heartbeat()
    assert wait_for(lambda: master.heard_state["io"] is not None and master.heard_state["encoder"] is not None)
    master.ensure_operational(time.monotonic(), 0.0)
    assert wait_for(lambda: rig.states == {"io": "OPERATIONAL", "encoder": "OPERATIONAL"})
    assert wait_for(lambda: master.state("io") == "OPERATIONAL")
    master.write_outputs(0x09)
    assert wait_for(lambda: rig.outputs == 0x09)
    assert master.nodes["io"].sdo[0x6200][1].raw == 0x09  # driven outputs readable by SDO


def test_an_exception_in_a_plant_callback_is_counted_and_the_device_keeps_running(rig, master, caplog):
    def broken(bits):
        raise ZeroDivisionError("plant bug")
    rig.add_output_callback(broken)
    drive_outputs(rig, master, 0x01)
    master.write_outputs(0x04)
    assert wait_for(lambda: rig.outputs == 0x04)  # still driven after the exception
    assert rig.errors == {"output callback": 2}
    assert sum("plant bug" in (r.exc_text or "") or "ZeroDivisionError" in str(r.exc_info) for r in caplog.records) == 1


def test_heartbeat_loss_closes_outputs_and_drops_to_preop(rig, master):
    drive_outputs(rig, master, 0x05)
    seen = []
    rig.add_output_callback(seen.append)
    master.stop_heartbeat()
    stopped = time.monotonic()
    assert wait_for(lambda: rig.outputs == 0, timeout=2.0)
    print(f"outputs 0 after {1000 * (time.monotonic() - stopped):.1f} ms (consumer {rig.consumer_timeout_s * 1000:.0f} "
          "ms)")
    assert seen[-1] == 0 and rig.heartbeat_lost_count == 1
    # the promise on the device's own clock: the outputs go 0 at its first check after the
    # consumer time has run out since the last heartbeat (not merely "eventually")
    loss, consumer = rig.heartbeat_loss, rig.consumer_timeout_s
    assert loss["previous_check_at"] - loss["heartbeat_at"] <= consumer < loss["detected_at"] - loss["heartbeat_at"]
    assert rig.output_time == loss["detected_at"]
    assert rig.states["io"] == "PRE-OPERATIONAL"
    master.write_outputs(0x05)  # ignored until the master starts it again
    time.sleep(0.05)
    assert rig.outputs == 0
    master.start_heartbeat()
    assert wait_for(lambda: master.heard_state["io"] == 0x7F)
    master.ensure_operational(time.monotonic(), 0.0)
    assert wait_for(lambda: rig.states["io"] == "OPERATIONAL")
    master.write_outputs(0x05)
    assert wait_for(lambda: rig.outputs == 0x05)


def test_the_consumer_counts_the_devices_own_clock(bridge, master):
    """Lockstep gives the module the simulated clock: a master silent while the simulation stands
    still (a stalled host holds both) is no loss; once that clock has moved past the consumer
    time, the outputs go 0 at the next check."""
    from pam_actuator_ros.bus.emulated import EmulatedRig
    sim_now = [0.0]
    rig = EmulatedRig(bridge, clock=lambda: sim_now[0])
    try:
        drive_outputs(rig, master, 0x05)
        master.stop_heartbeat()
        time.sleep(3 * rig.consumer_timeout_s)  # wall time passes, the device's time does not
        assert rig.outputs == 0x05 and rig.heartbeat_lost_count == 0
        sim_now[0] += rig.consumer_timeout_s + 0.001
        assert wait_for(lambda: rig.outputs == 0)
        assert rig.heartbeat_lost_count == 1 and rig.heartbeat_loss["detected_at"] == sim_now[0]
        assert rig.states["io"] == "PRE-OPERATIONAL"
    finally:
        rig.close()


def test_sdo_configures_consumer_time_and_pdo_period(rig, master):
    io = master.nodes["io"]
    io.sdo[0x1016][1].raw = (0x01 << 16) | 40
    assert rig.consumer_timeout_s == pytest.approx(0.040)
    io.sdo[0x1801][5].raw = 5
    assert rig.io.tpdo[2].event_timer == 5
    assert io.sdo[0x6206][1].raw == 0xFF and io.sdo[0x6207][1].raw == 0


def test_sensors_reach_the_receiver_and_bad_frames_are_counted(rig, master, bridge):
    got = {"p": None, "c": None}
    rx = SensorReceiver(open_bus("remote", bridge), lambda p1, p2, t: got.__setitem__("p", (p1, p2)),
                        lambda c, t: got.__setitem__("c", c))
    try:
        rig.set_pressures(101325.0 + 3.0e5, 101325.0 + 1.5e5)
        rig.set_angle(0.25)
        master.start_heartbeat()
        assert wait_for(lambda: master.heard_state["io"] is not None)
        master.ensure_operational(time.monotonic(), 0.0)
        assert wait_for(lambda: got["p"] is not None and got["c"] is not None)
        assert got["p"][0] == pytest.approx(101325.0 + 3.0e5,
                                            abs=31) and got["p"][1] == pytest.approx(101325.0 + 1.5e5, abs=31)
        assert EncoderScale().counts_to_angle(got["c"]) == pytest.approx(0.25, abs=2e-3)
        before = dict(rx.counters)
        rig.send_malformed("pressure", 3)
        rig.send_malformed("encoder", 2)
        assert wait_for(lambda: rx.counters["bad_length"] >= before["bad_length"] + 2)
        rig.set_raw_pressures(-5000, 100)
        assert wait_for(lambda: rx.counters["out_of_range"] > before["out_of_range"])
        assert got["p"][0] > 101325.0  # the bad values never reached the callback
    finally:
        rx.close()


def test_emulated_module_counts_wrong_length_rpdo(rig, master):
    master.start_heartbeat()
    assert wait_for(lambda: master.heard_state["io"] is not None)
    master.ensure_operational(time.monotonic(), 0.0)
    assert wait_for(lambda: rig.states["io"] == "OPERATIONAL")
    master.write_outputs(0x01)
    assert wait_for(lambda: rig.outputs == 0x01)
    master.network.send_message(0x210, b"\x04\x00")
    assert wait_for(lambda: rig.counters["rpdo_bad_length"] == 1)
    assert rig.outputs == 0x01


def test_connector_reports_once_then_recovers():
    port = free_port()
    errors, infos = [], []
    c = Connector("remote", f"ws://127.0.0.1:{port}/", None, errors.append, infos.append, 0.01, 0.05)
    t = 0.0
    for _ in range(6):
        assert c.poll(t) is None
        t += 0.1
    assert len(errors) == 1 and "remote" in errors[0] and "python-can-remote server" in errors[0]
    assert c.failures == 6
    proc, url = start_bridge(port)
    try:
        bus = c.poll(t + 1.0)
        assert bus is not None and infos
        bus.shutdown()
    finally:
        stop_bridge(proc)


def test_a_dead_bus_is_not_read_in_a_tight_loop():
    """A bus whose every read fails at once (a closed remote connection, a SocketCAN interface
    down): the receive thread pauses after each failure instead of spinning a core, which at
    SCHED_FIFO kept the node's executor from closing the bus (both cores spun for minutes once a
    killed bridge's clients ran at FIFO). An upper bound on reads: a slower host makes fewer."""
    from pam_actuator_ros.bus.master import _ErrorSink, _network, notifier_fault

    class DeadBus(can.BusABC):
        def __init__(self):
            super().__init__(channel="dead")
            self.reads = 0

        def _recv_internal(self, timeout):
            self.reads += 1
            raise can.CanOperationError("connection closed")

        def send(self, msg, timeout=None):
            raise can.CanOperationError("connection closed")

    bus = DeadBus()
    net = _network(bus)
    try:
        time.sleep(0.5)
        assert notifier_fault(net) is not None  # reported to the node as before
        assert bus.reads <= 0.5 / _ErrorSink.BACKOFF_S + 2, bus.reads
    finally:
        net.notifier.stop(1.0)


def test_the_bridge_runs_at_real_time_priority_where_allowed():
    """The CAN bridge stands in for the kernel's bus: its server and the thread serving each client
    run at SCHED_FIFO bridge.PRIORITY when this host allows it (as root here), else normally."""
    import os
    import subprocess
    import sys

    from pam_actuator_ros.bus import bridge as br
    may = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                          "os.sched_param(1))"], capture_output=True).returncode == 0
    proc, url = start_bridge()
    bus = open_bus("remote", url)
    try:
        bus.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))  # the client is served
        tids = [int(t) for t in os.listdir(f"/proc/{proc.pid}/task")]
        assert len(tids) >= 2, tids  # the server and the connected client's handler (at least)
        policies = {(os.sched_getscheduler(t), os.sched_getparam(t).sched_priority) for t in tids}
        assert policies == ({(os.SCHED_FIFO, br.PRIORITY)} if may else {(os.SCHED_OTHER, 0)}), policies
    finally:
        bus.shutdown()
        stop_bridge(proc)


def test_a_killed_client_leaves_the_bridge_channel():
    """python-can-remote 0.3.0's server kept a killed client's virtual bus on the channel, where
    every later frame queued for good (bus.can_remote_server mends it). After three clients killed
    with frames flowing, 10 000 frames more must not grow the server: kept, they would be 3 × 10 000
    messages, about 12 MB."""
    import subprocess
    import sys

    import psutil

    proc, url = start_bridge()
    server = psutil.Process(proc.pid)
    tx, rx = open_bus("remote", url), open_bus("remote", url)
    client = [sys.executable, "-c", "import can, sys, time; bus = can.Bus(interface='remote', channel=sys.argv[1]); "
              "print('up', flush=True); time.sleep(60)", url]

    def send(n, pause=0.0):
        for _ in range(n):
            tx.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))
            time.sleep(pause)
    try:
        for _ in range(3):
            c = subprocess.Popen(client, stdout=subprocess.PIPE, text=True)
            assert c.stdout.readline().strip() == "up"
            send(500, 0.001)
            c.kill()
            c.wait()
            send(500, 0.001)  # the server writes to the dead socket: the send error that lost the bus in 0.3.0
        rss = server.memory_info().rss
        send(10000)
        tx.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))  # the server has handled all before it
        while (msg := rx.recv(10.0)) is not None and msg.arbitration_id != 0x7FF:
            pass
        assert msg is not None
        grown = server.memory_info().rss - rss
        assert grown < 4e6, f"the server grew {grown / 1e6:.1f} MB: a killed client's bus still queues frames"
    finally:
        tx.shutdown()
        rx.shutdown()
        stop_bridge(proc)


def test_the_emulated_devices_run_at_their_thread_priority_where_allowed(bridge, master):
    """The emulated devices stand in for the modules' own firmware: the device thread (sensor
    cadence) and the receive thread (output switching) run at SCHED_FIFO ``thread_priority``
    when this host allows it, else normally, and ``thread_priority`` says which."""
    import os
    import subprocess
    import sys
    import threading

    from pam_actuator_ros.bus.emulated import EmulatedRig
    may = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                          "os.sched_param(1))"], capture_output=True).returncode == 0
    rig = EmulatedRig(bridge, thread_priority=45)
    try:
        drive_outputs(rig, master, 0x01)  # the receive thread has handled a frame
        threads = [t for t in threading.enumerate() if t is rig._thread or t is rig.network.notifier._readers[0]]
        assert len(threads) == 2, threading.enumerate()
        policies = {(os.sched_getscheduler(t.native_id), os.sched_getparam(t.native_id).sched_priority)
                    for t in threads}
        assert policies == ({(os.SCHED_FIFO, 45)} if may else {(os.SCHED_OTHER, 0)}), policies
        assert rig.thread_priority == ("SCHED_FIFO 45" if may else "refused")
        mine = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        assert mine == (os.SCHED_OTHER, 0)  # the caller's own thread is not touched
    finally:
        rig.close()
    normal = EmulatedRig(bridge)  # the default: normal scheduling, nothing asked of the OS
    try:
        assert normal.thread_priority == "normal"
        sched = os.sched_getscheduler(normal._thread.native_id)
        assert sched == os.SCHED_OTHER
    finally:
        normal.close()


def test_a_device_cycle_that_keeps_failing_does_not_spin(bridge, monkeypatch):
    """At SCHED_FIFO a device thread that never waits holds a core: a cycle that fails every time
    (here the consumer check) still waits MIN_WAIT_S between tries. The bound is the waits' own
    (a slower machine makes fewer tries), so it does not depend on the machine's speed."""
    from pam_actuator_ros.bus import emulated
    tries = [0]

    def failing(self, now):
        tries[0] += 1
        raise RuntimeError("a plant bug")
    rig = emulated.EmulatedRig(bridge)
    try:
        monkeypatch.setattr(emulated.EmulatedRig, "_check_consumer", failing)
        time.sleep(0.05)
        tries[0] = 0
        time.sleep(0.3)
        n = tries[0]
    finally:
        monkeypatch.undo()
        rig.close()
    assert 0 < n <= 0.3 / emulated.MIN_WAIT_S * 1.5, n
