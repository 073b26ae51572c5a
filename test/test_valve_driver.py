"""valve_driver as a separate process, the emulated I/O module in this one, the python-can-remote
bridge in a third: command round trip, safety patterns, timeouts, signals, kill -9, bus absent."""
import os
import signal
import subprocess
import threading
import time

import pytest
from test_bus_emulated import wait_for

from pam_actuator_ros.bringup.graph import interrupt
from pam_actuator_ros.bus.bridge import free_port, start_bridge, stop_bridge
from pam_actuator_ros.bus.emulated import EmulatedRig


class RosProbe:
    """An rclpy node in the test process, spun in a thread with a timed spin_once."""

    def __init__(self, ns="/pam", domain_id=None):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import UInt8
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("probe", namespace=ns, context=self.ctx)
        self.exe = SingleThreadedExecutor(context=self.ctx)
        self.exe.add_node(self.node)
        self.msgs = {}
        self.diag = {}
        self.cmd = self.node.create_publisher(UInt8, "valves/command", 10)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        self.command = None  # when set, published at 100 Hz by the spin thread
        self.node.create_timer(0.01, self._send)

    def subscribe(self, msg_type, topic, depth=50):
        self.msgs[topic] = []
        self.node.create_subscription(msg_type, topic, self.msgs[topic].append, depth)
        return self.msgs[topic]

    def _send(self):
        from std_msgs.msg import UInt8
        if self.command is not None:
            self.cmd.publish(UInt8(data=self.command))

    def _on_diag(self, arr):
        for st in arr.status:
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            self.diag[st.name] = (level, st.message, {kv.key: kv.value for kv in st.values})

    def _spin(self):
        while not self._stop.is_set():
            self.exe.spin_once(timeout_sec=0.02)

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def _die_with_parent():
    """Linux: the child gets SIGTERM if the test process dies (no orphans after a killed run)."""
    import ctypes
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def start_node(bin_dir, name, url, log_path, *params, env=None):
    """A node on the bridge at ``url``; a valve_driver starts in direct mode (valves/command) unless
    ``params`` set the mode."""
    args = [str(bin_dir / name), "--ros-args", "-p", "can.interface:=remote", "-p", f"can.channel:={url}"]
    if name == "valve_driver" and not any(p.startswith("mode:=") for p in params):
        params = ("mode:=direct",) + tuple(params)
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, stdout=open(log_path, "w"), stderr=subprocess.STDOUT,
                            env=env or os.environ.copy(), preexec_fn=_die_with_parent)


def stop_node(proc):
    interrupt(proc, 5)


@pytest.fixture
def probe():
    p = RosProbe()
    yield p
    p.close()


# The tests on this fixture attribute a closure to the driver's own write. Its heartbeat (20 ms)
# runs in a Python thread through the bridge, and on a starved host it has lapsed 108-130 ms
# (measured beside 3 CPU hogs, rig.master_heartbeat_max_gap), so at the shipped 100 ms the
# module's consumer could close first. Here the consumer is a backstop well above the command
# timeout; the kill -9 test below checks the consumer at a tight time of its own.
ISOLATED_CONSUMER = "io_consumer_time:=0.5"


@pytest.fixture
def driver(bin_dir, bridge, tmp_path):
    proc = start_node(bin_dir, "valve_driver", bridge, tmp_path / "vd.log", ISOLATED_CONSUMER)
    yield proc
    stop_node(proc)


DIAG = "/pam/valve_driver"


def test_round_trip_safety_and_command_timeout(rig, probe, driver):
    from std_msgs.msg import UInt8
    states = probe.subscribe(UInt8, "valves/state")
    assert wait_for(lambda: rig.states == {"io": "OPERATIONAL", "encoder": "OPERATIONAL"}, 15)
    assert wait_for(lambda: rig.consumer_timeout_s == pytest.approx(0.5), 3)
    probe.command = 0x05
    assert wait_for(lambda: rig.outputs == 0x05, 10)
    assert wait_for(lambda: any(m.data == 0x05 for m in states))
    probe.command = 0x07  # muscle 1 inlet+outlet: that muscle closed, muscle 2 inlet stays
    assert wait_for(lambda: rig.outputs == 0x04)
    assert wait_for(lambda: int(probe.diag.get(DIAG, (0, "", {}))[2].get("rejected.unsafe_command", 0)) > 0, 3)
    probe.command = 0x0F
    assert wait_for(lambda: rig.outputs == 0x00)
    probe.command = 0x09
    assert wait_for(lambda: rig.outputs == 0x09)
    lost_before = rig.heartbeat_lost_count
    closed = {}
    rig.add_output_callback(lambda b: closed.setdefault("lost_count", rig.heartbeat_lost_count) if b == 0 else None)
    probe.command = None  # commands stop -> command timeout closes all valves
    stopped = time.monotonic()
    assert wait_for(lambda: rig.outputs == 0, 3)
    print(f"command timeout closed the valves after {1000 * (time.monotonic() - stopped):.0f} ms; "
          f"master heartbeat gaps {rig.master_heartbeat_max_gap}, last loss {rig.heartbeat_loss}")
    # it was the driver's own write, not the module's heartbeat consumer
    assert closed["lost_count"] == lost_before, (rig.master_heartbeat_max_gap, rig.heartbeat_loss)
    assert all(not (m.data & 0x01 and m.data & 0x02) and not (m.data & 0x04 and m.data & 0x08) for m in states)


def test_a_second_commander_is_said(rig, probe, driver):
    """Two publishers of valves/command (here a second one in the probe; in the field another
    graph in the same namespace and ROS domain) take turns at the valves: after MANY_COMMANDERS_S
    the driver says so (WARN, ``command_publishers``), and stops saying it when one is gone."""
    from std_msgs.msg import UInt8

    from pam_actuator_ros.nodes.valve_driver import MANY_COMMANDERS_S

    def status():
        level, message, values = probe.diag.get(DIAG, (None, "", {}))
        return level, message, values.get("command_publishers")
    assert wait_for(lambda: rig.states == {"io": "OPERATIONAL", "encoder": "OPERATIONAL"}, 15)
    assert wait_for(lambda: status()[2] == "1", 10), status()
    assert status()[0] == 0, status()  # one publisher: nothing said
    second = probe.node.create_publisher(UInt8, "valves/command", 10)
    assert wait_for(lambda: status()[2] == "2", 10), status()
    seen_two = time.monotonic()
    assert wait_for(lambda: status()[0] == 1, MANY_COMMANDERS_S + 5), status()
    assert time.monotonic() - seen_two >= MANY_COMMANDERS_S - 2.0  # not at once (a diagnostics period early at most)
    assert "2 publishers of /pam/valves/command" in status()[1]
    probe.node.destroy_publisher(second)
    assert wait_for(lambda: status()[0] == 0 and status()[2] == "1", 10), status()


def test_sigterm_writes_all_closed(rig, probe, driver):
    assert wait_for(lambda: rig.states["io"] == "OPERATIONAL", 15)
    assert wait_for(lambda: rig.consumer_timeout_s == pytest.approx(0.5), 3)
    probe.command = 0x06
    assert wait_for(lambda: rig.outputs == 0x06, 10)
    lost_before = rig.heartbeat_lost_count  # a start-up lapse under load counts too
    zero = {}
    rig.add_output_callback(lambda b: zero.setdefault("lost_count", rig.heartbeat_lost_count) if b == 0 else None)
    driver.send_signal(signal.SIGTERM)
    assert driver.wait(10) == 0
    assert wait_for(lambda: rig.outputs == 0)
    # closed by the driver's own write, before the heartbeat consumer fired
    assert zero["lost_count"] == lost_before, (rig.master_heartbeat_max_gap, rig.heartbeat_loss)


def test_kill_9_module_closes_valves_via_heartbeat_consumer(rig, probe, bin_dir, bridge, tmp_path):
    # also: the driver configures the devices by SDO from its parameters
    driver = start_node(bin_dir, "valve_driver", bridge, tmp_path / "vd.log", "io_consumer_time:=0.08",
                        "pdo_period:=0.004")
    try:
        assert wait_for(lambda: rig.states["io"] == "OPERATIONAL", 15)
        assert wait_for(lambda: rig.consumer_timeout_s == pytest.approx(0.08), 3)
        # the two devices are configured one after the other: wait for both
        assert wait_for(lambda: rig.io.tpdo[2].event_timer == 4 and rig.encoder.tpdo[1].event_timer == 4, 5)
        probe.command = 0x05
        assert wait_for(lambda: rig.outputs == 0x05, 10)
        time.sleep(0.2)
        assert wait_for(lambda: rig.outputs == 0x05, 10)  # (again, if a starved heartbeat was late)
        lost_before = rig.heartbeat_lost_count  # a late heartbeat under CPU starvation counts too
        killed = time.monotonic()
        driver.kill()
        driver.wait()
        assert wait_for(lambda: rig.outputs == 0, 3)
        elapsed = time.monotonic() - killed
    finally:
        stop_node(driver)
    print(f"kill -9 -> outputs 0 after {1000 * elapsed:.1f} ms (consumer time {1000 * rig.consumer_timeout_s:.0f} ms)")
    assert rig.heartbeat_lost_count == lost_before + 1  # it was the module's consumer that closed them
    # on the module's own clock: outputs 0 at its first check after the configured consumer time
    # has run out since the driver's last heartbeat
    loss = rig.heartbeat_loss
    assert loss["previous_check_at"] - loss["heartbeat_at"] <= 0.08 < loss["detected_at"] - loss["heartbeat_at"]
    assert rig.output_time == loss["detected_at"]


def test_silent_device_closes_valves_and_reports_error(rig, probe, driver):
    assert wait_for(lambda: rig.states["io"] == "OPERATIONAL", 15)
    probe.command = 0x01
    assert wait_for(lambda: rig.outputs == 0x01, 10)
    probe.diag.pop(DIAG, None)  # a status sent since the silence, not one left from before
    rig.silence_heartbeat(True, node="encoder")
    assert wait_for(lambda: rig.outputs == 0, 3)
    assert wait_for(lambda: probe.diag.get(DIAG, (0, "", {}))[0] == 2 and "no heartbeat" in probe.diag[DIAG][1], 3)
    rig.silence_heartbeat(False, node="encoder")
    assert wait_for(lambda: rig.outputs == 0x01, 3)


def test_bus_unavailable_at_start_then_recovery(bin_dir, probe, tmp_path):
    port = free_port()
    url = f"ws://127.0.0.1:{port}/"
    log = tmp_path / "vd.log"
    proc = start_node(bin_dir, "valve_driver", url, log, "can.retry_initial:=0.1", "can.retry_max:=0.4")
    try:
        assert wait_for(lambda: "cannot open CAN bus" in log.read_text(), 15)
        time.sleep(1.5)  # several retries happen meanwhile
        assert proc.poll() is None  # no crash
        text = log.read_text()
        assert text.count("cannot open CAN bus") == 1, text  # one line, no spam
        assert "interface=remote" in text and "python-can-remote server" in text
        assert wait_for(lambda: probe.diag.get(DIAG, (0, "", {}))[0] == 2, 3)
        bproc, url2 = start_bridge(port)
        try:
            rig = EmulatedRig(url2)
            try:
                probe.command = 0x08
                assert wait_for(lambda: rig.outputs == 0x08, 10)
                assert "open after" in log.read_text()
            finally:
                probe.command = None
                rig.close()
        finally:
            stop_node(proc)
            stop_bridge(bproc)
    finally:
        stop_node(proc)


def test_bridge_restart_mid_run_reconnects(bin_dir, probe, tmp_path):
    port = free_port()
    bproc, url = start_bridge(port)
    log = tmp_path / "vd.log"
    proc = start_node(bin_dir, "valve_driver", url, log, "can.retry_initial:=0.1", "can.retry_max:=0.4")
    rig = EmulatedRig(url)
    try:
        probe.command = 0x05
        assert wait_for(lambda: rig.outputs == 0x05, 15)
        rig.close()
        stop_bridge(bproc)
        assert wait_for(lambda: "lost" in log.read_text(), 5)
        bproc, url = start_bridge(port)
        rig = EmulatedRig(url)
        assert wait_for(lambda: rig.outputs == 0x05, 10)
        text = log.read_text()
        assert proc.poll() is None and "Traceback" not in text and text.count("lost (") == 1, text
    finally:
        probe.command = None
        stop_node(proc)
        rig.close()
        stop_bridge(bproc)
