"""valve_driver in pressure mode (a separate process) against the emulated I/O module in this one:
the pressure loop reads the module's pressure TPDO off the bus and drives the valves towards
muscle_N/pressure_command; safety rules of this mode (over-pressure vent, command timeout, a
stalled stream of pressure samples, valves/command refused, mode switch closes every valve)."""
import time

import pytest
from sensor_msgs.msg import FluidPressure
from test_bus_emulated import wait_for
from test_valve_driver import RosProbe, start_node, stop_node

ATM = 101325.0
DIAG = "/pam/valve_driver"


class PressureCommander:
    """Publishes the two pressure commands (gauge Pa given, absolute sent) at 100 Hz from the
    probe's spin thread while ``set_points`` is not None."""

    def __init__(self, probe):
        self.set_points = None
        self.age = 0.0  # the stamp is this much in the past [s]
        self.pubs = [probe.node.create_publisher(FluidPressure, f"muscle_{i}/pressure_command", 10) for i in (1, 2)]
        probe.node.create_timer(0.01, self._send)
        self.node = probe.node

    def _send(self):
        if self.set_points is None:
            return
        from rclpy.duration import Duration
        stamp = (self.node.get_clock().now() - Duration(nanoseconds=int(self.age * 1e9))).to_msg()
        for pub, p in zip(self.pubs, self.set_points):
            msg = FluidPressure(fluid_pressure=p + ATM)
            msg.header.stamp = stamp
            pub.publish(msg)


def outputs_seen(rig):
    seen = []
    rig.add_output_callback(seen.append)
    return seen


def safe(bits):
    return not (bits & 1 and bits & 2) and not (bits & 4 and bits & 8)


@pytest.fixture
def pressure_driver(rig, bin_dir, bridge, tmp_path):
    """The driver in pressure mode with its devices OPERATIONAL; yields (probe, commander, the
    outputs the module drove since). The emulated pressures do not follow the valves and are set
    by hand, in steps: the plausibility and the reading-step checks are off here."""
    proc = start_node(bin_dir, "valve_driver", bridge, tmp_path / "vd.log", "mode:=pressure",
                      "plausibility.timeout:=0.0", "sensor.step:=1000000.0", "max_open_time:=0.03",
                      "watchdog_period:=0.005")
    probe = RosProbe()
    try:
        cmd, seen = PressureCommander(probe), outputs_seen(rig)
        assert wait_for(lambda: rig.states == {"io": "OPERATIONAL", "encoder": "OPERATIONAL"}, 15)
        yield probe, cmd, seen
        assert all(safe(b) for b in seen), "inlet and outlet of one muscle open together"
    finally:
        probe.command = None
        probe.close()
        stop_node(proc)


def test_pressure_loop_fills_exhausts_and_holds(rig, pressure_driver):
    probe, cmd, _ = pressure_driver
    rig.set_pressures(300e3 + ATM, 300e3 + ATM)
    cmd.set_points = (400e3, 200e3)  # muscle 1 up, muscle 2 down
    assert wait_for(lambda: rig.outputs == 0x09, 10), f"outputs 0x{rig.outputs:02X}"
    rig.set_pressures(400e3 + ATM, 200e3 + ATM)  # reached: hold, every valve closed
    assert wait_for(lambda: rig.outputs == 0x00, 3)
    rig.set_pressures(420e3 + ATM, 180e3 + ATM)  # both beyond: muscle 1 out, muscle 2 in
    assert wait_for(lambda: rig.outputs == 0x06, 3), f"outputs 0x{rig.outputs:02X}"
    # the diagnostics carry the loop's figures; their size is the host's (beside two CPU hogs a
    # fresh-clone run read 48 Hz and failed the "> 100 Hz" this asserted). The node's first status
    # goes out when the probe matched, before any sample: its rate is 0 (a fresh-clone run beside
    # two hogs read that one here), so the check waits for a status of the running loop
    def figures():
        d = probe.diag.get(DIAG, (0, "", {}))[2]
        return d.get("mode") == "pressure" and float(d.get("pressure_sample_rate_hz", 0)) > 0 \
            and float(d.get("inner_latency_p99_ms", "nan")) > 0
    assert wait_for(figures, 5), probe.diag.get(DIAG)
    # valves/command is refused in pressure mode, and counted
    probe.command = 0x0F
    assert wait_for(lambda: int(probe.diag.get(DIAG, (0, "", {}))[2]
                                .get("rejected.valves_command_in_pressure_mode", 0)) > 0, 5)
    probe.command = None
    # a command above p_max is clamped to it and counted
    cmd.set_points = (900e3, 200e3)
    assert wait_for(lambda: int(probe.diag.get(DIAG, (0, "", {}))[2]
                                .get("rejected.muscle_1_pressure_command_clamped", 0)) > 0, 5)
    assert wait_for(lambda: abs(float(probe.diag[DIAG][2]["p1_set_point_kpa_gauge"]) - 600.0) < 1e-6, 5)
    # commands stop: the command timeout closes every valve
    rig.set_pressures(300e3 + ATM, 300e3 + ATM)
    assert wait_for(lambda: rig.outputs & 0x1, 3)
    cmd.set_points = None
    t0 = time.monotonic()
    assert wait_for(lambda: rig.outputs == 0, 3)
    print(f"pressure commands stopped -> all closed after {1000 * (time.monotonic() - t0):.0f} ms")


def test_over_pressure_vents_and_a_stalled_sample_stream_closes(rig, pressure_driver):
    probe, cmd, _ = pressure_driver
    rig.set_pressures(660e3 + ATM, 300e3 + ATM)  # above pressure_limit (640 kPa)
    cmd.set_points = (590e3, 300e3)  # asks for more than there is: vent wins
    assert wait_for(lambda: rig.outputs == 0x02, 10), f"outputs 0x{rig.outputs:02X}"
    seen = outputs_seen(rig)
    time.sleep(0.3)
    # venting goes on; a sample stream stalled past max_open_time closes it meanwhile (seen on a
    # loaded host: the outputs at one instant were 0), but nothing else is ever written
    assert set(seen) <= {0x02, 0x00} and rig.outputs in (0x02, 0x00), seen
    assert wait_for(lambda: rig.outputs == 0x02, 3), f"outputs 0x{rig.outputs:02X}"
    rig.set_pressures(400e3 + ATM, 300e3 + ATM)  # below the limit and the set-point: filled again
    assert wait_for(lambda: rig.outputs == 0x01, 3)
    rig.sensor_dropout(True)  # the pressure TPDO stops; pressure commands go on
    t0 = time.monotonic()
    assert wait_for(lambda: rig.outputs == 0, 2), "a valve stayed open without pressure samples"
    print(f"pressure samples stopped -> all closed after {1000 * (time.monotonic() - t0):.0f} ms "
          f"(max_open_time 30 ms)")
    assert wait_for(lambda: int(probe.diag.get(DIAG, (0, "", {}))[2].get("held_for_late_samples", 0)) >= 1, 3)
    rig.sensor_dropout(False)  # samples resume: regulated again
    assert wait_for(lambda: rig.outputs == 0x01, 3)


def test_direct_mode_is_chosen_at_start_only(rig, pressure_driver):
    """A run-time switch into direct mode is refused (any valves/command publisher could then
    drive the valves); regulation goes on unchanged."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    probe, cmd, seen = pressure_driver
    rig.set_pressures(300e3 + ATM, 300e3 + ATM)
    cmd.set_points = (400e3, 300e3)
    assert wait_for(lambda: rig.outputs == 0x01, 10)
    cli = probe.node.create_client(SetParameters, "valve_driver/set_parameters")
    assert cli.wait_for_service(timeout_sec=10)
    fut = cli.call_async(SetParameters.Request(parameters=[Parameter("mode", value="direct").to_parameter_msg()]))
    assert wait_for(lambda: fut.done(), 10)
    res = fut.result().results[0]
    assert not res.successful and "at start only" in res.reason
    probe.command = 0x04
    time.sleep(0.3)
    assert rig.outputs == 0x01  # still regulating: valves/command refused


def test_switching_mode_closes_every_valve_first(rig, bin_dir, bridge, tmp_path):
    """Started in direct mode, a switch to pressure mode closes every valve first."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    probe = RosProbe()
    seen = outputs_seen(rig)
    proc = start_node(bin_dir, "valve_driver", bridge, tmp_path / "vd.log")  # mode:=direct
    try:
        assert wait_for(lambda: rig.states["io"] == "OPERATIONAL", 15)
        probe.command = 0x04
        assert wait_for(lambda: rig.outputs == 0x04, 10)
        cli = probe.node.create_client(SetParameters, "valve_driver/set_parameters")
        assert cli.wait_for_service(timeout_sec=10)
        n = len(seen)
        fut = cli.call_async(SetParameters.Request(parameters=[Parameter("mode", value="pressure").to_parameter_msg()]))
        assert wait_for(lambda: fut.done(), 10) and fut.result().results[0].successful
        assert wait_for(lambda: 0 in seen[n:], 3)  # closed at the switch
        assert rig.outputs == 0
        time.sleep(0.3)  # valves/command is now refused, no pressure command yet: closed
        assert rig.outputs == 0
    finally:
        probe.command = None
        probe.close()
        stop_node(proc)


def test_pressure_commands_are_clamped_to_p_max_and_the_pressure_limit(rig, bin_dir, bridge, tmp_path):
    """A command above min(p_max, pressure_limit) is clamped there and counted: with the limit at
    300 kPa and the muscle at 300 kPa, a 500 kPa command opens no inlet (unclamped it would)."""
    proc = start_node(bin_dir, "valve_driver", bridge, tmp_path / "vd.log", "mode:=pressure",
                      "plausibility.timeout:=0.0", "sensor.step:=1000000.0", "pressure_limit:=300000.0",
                      # the emulated pressures stay put whatever the valves do: without these the air
                      # balance would close every valve (an unclamped command went unseen so)
                      "drift.leak_error:=10000000.0", "drift.rise_error:=10000000.0")
    probe = RosProbe()
    try:
        cmd, seen = PressureCommander(probe), outputs_seen(rig)
        assert wait_for(lambda: rig.states == {"io": "OPERATIONAL", "encoder": "OPERATIONAL"}, 15)
        rig.set_pressures(299e3 + ATM, 200e3 + ATM)
        cmd.set_points = (500e3, 200e3)
        assert wait_for(lambda: int(probe.diag.get(DIAG, (0, "", {}))[2]
                                    .get("rejected.muscle_1_pressure_command_clamped", 0)) > 0, 5)
        # the node's first status goes out once the probe matched, possibly with the first command,
        # before the loop had settled on the 299 kPa samples (a fresh-clone run saw an inlet
        # opening after it): the window starts once the inlet is closed; unclamped it reopens at once
        assert wait_for(lambda: not rig.outputs & 0x01, 3), f"inlet open: 0x{rig.outputs:02X}"
        n = len(seen)
        time.sleep(0.5)
        assert not any(b & 0x01 for b in seen[n:]) and not rig.outputs & 0x01  # held at the limit
        cmd.set_points = (250e3, 200e3)  # below: the muscle is let out to it
        assert wait_for(lambda: rig.outputs & 0x02, 5)
    finally:
        cmd.set_points = None
        probe.close()
        stop_node(proc)


def test_a_command_older_than_the_timeout_is_ignored(rig, pressure_driver):
    """A pressure command whose stamp (the sample it answers) is older than command_timeout when it
    is handled (it waited in a queue while a process was starved) does not count as fresh."""
    probe, cmd, seen = pressure_driver
    rig.set_pressures(300e3 + ATM, 300e3 + ATM)
    cmd.age = 0.3
    cmd.set_points = (400e3, 300e3)
    assert wait_for(lambda: int(probe.diag.get(DIAG, (0, "", {}))[2].get("rejected.late_pressure_command", 0)) > 10, 5)
    assert rig.outputs == 0 and not any(seen)  # never opened
    cmd.age = 0.0  # fresh again: regulated
    assert wait_for(lambda: rig.outputs == 0x01, 5)


def test_the_inner_latency_window_keeps_the_last_values_in_memory_taken_at_start():
    """The valve driver's latency window (LatestValues): the last n values, a copy for the
    percentiles, and its array the same size empty and full (no growth while it fills)."""
    from pam_actuator_ros.nodes._runtime import LatestValues
    w = LatestValues(3)
    size = w._a.nbytes
    assert len(w) == 0 and w.values().size == 0
    for x in (1.0, 2.0, 3.0, 4.0, 5.0):
        w.append(x)
    assert len(w) == 3 and sorted(w.values()) == [3.0, 4.0, 5.0]
    w.values()[0] = 99.0
    assert 99.0 not in w.values() and w._a.nbytes == size


def test_a_leak_warning_gone_before_its_line_is_still_logged():
    """The pressure loop (the CAN thread) can count a leak WARN and clear it again between two of
    the node's _log_faults calls: it is still logged, from the check's last detection; one still
    standing is logged as it stands."""
    from types import SimpleNamespace

    from pam_actuator_ros.control.pressure_loop import PressureLoop
    from pam_actuator_ros.nodes.valve_driver import ValveDriver

    class Loop(SimpleNamespace):
        fault_counts = PressureLoop.fault_counts  # the real counts, of the fake checks below

    lines = []
    logger = SimpleNamespace(error=lambda m: lines.append(("ERROR", m)), warning=lambda m: lines.append(("WARN", m)))
    drift = SimpleNamespace(detections=1, last=(3.25, "muscle 1: leak 6.1 kPa/s"), verdict=[None, None])
    loop = Loop(drift=drift, plausibility=SimpleNamespace(trips=0),
                reading=SimpleNamespace(detections=0, faults=[], last=None), faults=[])
    node = SimpleNamespace(loop=loop, _faults_seen=(0, 0, 0), get_logger=lambda: logger)
    ValveDriver._log_faults(node)
    assert lines == [("WARN", "muscle 1: leak 6.1 kPa/s (detected at 3.250 s, gone again since)")]
    lines.clear()
    ValveDriver._log_faults(node)  # nothing new: no line
    assert lines == []
    standing = ("WARN", "muscle 2: leaking, pressure falls 7.0 kPa/s with its valves closed (the loop holds)")
    drift.detections, drift.last, drift.verdict = 2, (4.0, "muscle 2: leak 7.0 kPa/s"), [None, standing]
    loop.faults = [standing]
    ValveDriver._log_faults(node)
    assert lines == [standing]
    # muscle 1's WARN came and went while muscle 2's stands: both said
    lines.clear()
    drift.detections, drift.last = 3, (5.5, "muscle 1: leak 6.4 kPa/s")
    ValveDriver._log_faults(node)
    assert lines == [standing, ("WARN", "muscle 1: leak 6.4 kPa/s (detected at 5.500 s, gone again since)")]
