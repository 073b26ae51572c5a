"""simulated_plant as a separate process behind the python-can-remote bridge: the master helpers
stand in for valve_driver/sensor_bridge, a probe node reads the sim/ ground truth.

What is proven: valve bits written over RPDO1 reach the plant and fill the muscles (truth and
transducer TPDOs agree within noise + one LSB), heartbeat loss closes every valve in the plant
(the emulated module's error behaviour drives the physics), faults and payload change at run
time through parameters, a bad parameter value is refused without harming the node.
"""
import time

import pytest
from test_bus_emulated import wait_for
from test_valve_driver import RosProbe, start_node, stop_node

from pam_actuator_ros.bus.bridge import start_bridge, stop_bridge
from pam_actuator_ros.bus.interfaces import open_bus
from pam_actuator_ros.bus.master import NmtMaster, SensorReceiver

ATM = 101325.0
DIAG = "/pam/simulated_plant"


@pytest.fixture
def setup(bin_dir, tmp_path):
    bproc, url = start_bridge()
    node = start_node(bin_dir, "simulated_plant", url, tmp_path / "sp.log", "publish_rate:=200.0")
    master = NmtMaster(open_bus("remote", url))  # stands in for the valve_driver
    readings = []
    rx = SensorReceiver(open_bus("remote", url), lambda p1, p2, t: readings.append((t, p1, p2)), lambda c, t: None)
    probe = RosProbe()
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import UInt8
    topics = {"js": probe.subscribe(JointState, "sim/joint_states"),
              "p1": probe.subscribe(FluidPressure, "sim/muscle_1/pressure"),
              "p2": probe.subscribe(FluidPressure, "sim/muscle_2/pressure"),
              "valves": probe.subscribe(UInt8, "sim/valve_outputs")}
    master.start_heartbeat()

    # the emulated devices boot when the node is up: wait for their heartbeats, then start them
    assert wait_for(lambda: None not in master.heard_state.values(), 20), open(tmp_path / "sp.log").read()

    def operational():
        master.ensure_operational(time.monotonic(), 0.2)
        return all(s == 0x05 for s in master.heard_state.values())  # heartbeat state OPERATIONAL
    assert wait_for(operational, 10)
    assert wait_for(lambda: len(topics["js"]) > 5 and len(topics["valves"]) > 0, 10)
    yield master, readings, probe, topics
    probe.close()
    rx.close()
    master.close()
    stop_node(node)
    stop_bridge(bproc)
    log = open(tmp_path / "sp.log").read()
    assert "Traceback" not in log.split("KeyboardInterrupt")[0], log


def set_params(probe, **values):
    """SetParameters on the node; returns the list of (successful, reason)."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    cli = probe.node.create_client(SetParameters, f"{DIAG}/set_parameters")
    assert cli.wait_for_service(timeout_sec=10)
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    fut = cli.call_async(req)
    assert wait_for(fut.done, 10)
    return [(r.successful, r.reason) for r in fut.result().results]


def test_valves_fill_muscles_and_truth_matches_transducers(setup):
    master, readings, probe, topics = setup
    js = topics["js"][-1]
    assert js.name == ["pam_joint"] and len(js.position) == len(js.velocity) == len(js.effort) == 1
    assert topics["p1"][-1].fluid_pressure == pytest.approx(ATM, abs=1.0)  # starts vented (absolute Pa)
    def drive(bits):
        return drive_bits(master, topics, bits)

    assert wait_for(lambda: drive(0x05), 10)  # both inlets: both muscles fill, the arm stays centred
    assert wait_for(lambda: drive(0x05) and topics["p1"][-1].fluid_pressure > ATM + 550e3 and readings
                    and readings[-1][1] > ATM + 540e3, 10)
    assert wait_for(lambda: drive(0x00), 5)  # hold
    time.sleep(0.1)
    truth = topics["p1"][-1].fluid_pressure
    n = len(readings)
    assert wait_for(lambda: len(readings) > n + 20, 5)
    meas = [r[1] for r in readings[-20:]]
    # transducer noise 1 kPa (σ) + one LSB: the mean of 20 readings is within ~1 kPa of the truth
    assert sum(meas) / len(meas) == pytest.approx(truth, abs=1.5e3)


def drive_bits(master, topics, bits):
    """Keep writing like the valve driver does (a module that lost our heartbeat under CPU
    starvation is started again), then report whether the plant drives ``bits``."""
    master.ensure_operational(time.monotonic(), 0.2)
    master.write_outputs(bits)
    return topics["valves"][-1].data == bits


def test_heartbeat_loss_closes_valves_in_the_plant(setup):
    master, readings, probe, topics = setup
    master.write_outputs(0x09)  # fill 1, vent 2
    assert wait_for(lambda: topics["valves"][-1].data == 0x09, 5)
    master.stop_heartbeat()  # the I/O module's consumer (100 ms) must close everything
    assert wait_for(lambda: topics["valves"][-1].data == 0, 5)
    p_a = topics["p1"][-1].fluid_pressure
    time.sleep(0.8)
    # no more air in: still filling, muscle 1 would be at the supply (600 kPa) by now; closed,
    # its pressure only changes with the volume as the arm swings out (tens of kPa)
    p_b = topics["p1"][-1].fluid_pressure
    assert p_b < ATM + 560e3 and abs(p_b - p_a) < 70e3


def test_runtime_faults_and_payload(setup):
    master, readings, probe, topics = setup
    assert set_params(probe, **{"fault.valve_stuck_closed": 1, "payload_kg": 1.0}) == [(True, ""), (True, "")]
    master.write_outputs(0x01)  # inlet 1 commanded but stuck closed
    time.sleep(0.3)
    assert topics["valves"][-1].data == 0
    assert topics["p1"][-1].fluid_pressure < ATM + 5e3
    assert wait_for(lambda: probe.diag.get(DIAG, (0, "", {}))[2].get("payload_kg") == "1", 5)
    level, msg, values = probe.diag[DIAG]
    assert level == 1 and "valve_stuck_closed" in msg  # WARN while a fault is injected
    # real time without drift: the plant is advanced by the measured elapsed time, so simulated
    # time + skipped stalls trails wall time by at most one tick (plus the diagnostics' own lag)
    lag = float(values["wall_time"]) - float(values["sim_time"]) - float(values["skipped_s"])
    assert -1e-3 <= lag < 0.25
    ok, reason = set_params(probe, **{"fault.valve_stuck_open": 99})[0]
    assert not ok and "fault.valve_stuck_open" in reason
    assert set_params(probe, **{"fault.valve_stuck_closed": 0}) == [(True, "")]
    # keep writing, as the test above does: a fresh-clone CI run failed here once after a single
    # write (cause not proven; the likely one is the module losing our heartbeat under load and
    # going pre-operational with its outputs at 0)
    assert wait_for(lambda: drive_bits(master, topics, 0x01), 5)
    assert wait_for(lambda: drive_bits(master, topics, 0x01) and topics["p1"][-1].fluid_pressure > ATM + 100e3, 5)


def test_device_heartbeat_silence_and_encoder_loss(setup):
    """The CAN-side faults act on the emulated devices: the master stops hearing them."""
    master, readings, probe, topics = setup
    assert set_params(probe, **{"fault.heartbeat_silence": "io"}) == [(True, "")]
    # io silent for 0.3 s while the encoder was heard within it: one condition, not two reads. (Two
    # reads failed in a fresh clone, encoder 0.36 s: a 0.3-s stall of this process's receive path
    # ages both, and the first read then returned on the stall, not on the fault.)
    assert wait_for(lambda: master.heartbeat_age("io", time.monotonic()) > 0.3
                    and master.heartbeat_age("encoder", time.monotonic()) < 0.3, 5), \
        (master.heartbeat_age("io", time.monotonic()), master.heartbeat_age("encoder", time.monotonic()))
    assert set_params(probe, **{"fault.heartbeat_silence": "none", "fault.encoder_loss": True}) == [(True, "")] * 2
    assert wait_for(lambda: master.heartbeat_age("io", time.monotonic()) < 0.1, 5)
    assert wait_for(lambda: master.heartbeat_age("encoder", time.monotonic()) > 0.3, 5)
    ok, reason = set_params(probe, **{"fault.heartbeat_silence": "sometimes"})[0]
    assert not ok and "heartbeat_silence" in reason
