"""sensor_bridge as a separate process: emulated sensor PDOs -> pressure and joint_states topics,
stale detection, malformed frames counted and dropped."""
import math
import threading
import time

import pytest
from _infra import domain_id
from test_bus_emulated import wait_for
from test_valve_driver import RosProbe, start_node, stop_node

from pam_actuator_ros.bus.bridge import start_bridge, stop_bridge
from pam_actuator_ros.bus.emulated import EmulatedRig
from pam_actuator_ros.bus.interfaces import open_bus
from pam_actuator_ros.bus.master import NmtMaster
from pam_actuator_ros.nodes._runtime import stamp_ns

ATM = 101325.0
DIAG = "/pam/sensor_bridge"
_MASTER = {}  # the module's stand-in NMT master (setup), for healthy() to restart the devices


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """One bridge, rig and sensor_bridge for the module (startup dominates the cost); its own
    ROS domain, since the per-test domain of conftest is function-scoped."""
    import os
    import sys
    from pathlib import Path
    domain = domain_id(__name__, module=True)
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    bproc, url = start_bridge()
    # This module tests the bridge, not the module's heartbeat consumer: the stand-in master's
    # 20 ms heartbeat, a Python thread of this busy process, has lapsed past 100 ms under load
    # (measured up to 0.19 s), which sent the module PRE-OPERATIONAL mid-test (no PDOs: "stale").
    rig = EmulatedRig(url, consumer_timeout_s=2.0)
    master = NmtMaster(open_bus("remote", url))  # stands in for the valve_driver: starts the devices
    master.start_heartbeat()
    master.ensure_operational(time.monotonic(), 0.0)
    _MASTER["m"] = master
    node = start_node(Path(sys.executable).parent, "sensor_bridge", url, tmp_path_factory.mktemp("sb") / "sb.log",
                      env=env)
    probe = RosProbe(domain_id=domain)
    from sensor_msgs.msg import FluidPressure, JointState
    topics = {t: probe.subscribe(FluidPressure, t) for t in ("muscle_1/pressure", "muscle_2/pressure")}
    # the velocity test sums over every sample: a queue of 50 (0.1 s at 500 Hz) lets a stall of
    # this busy process drop some (a quiet fresh-clone run read a 10 % low mean once)
    topics["joint_states"] = probe.subscribe(JointState, "joint_states", depth=5000)
    assert wait_for(lambda: rig.states == {"io": "OPERATIONAL", "encoder": "OPERATIONAL"}, 15)
    yield rig, probe, topics
    rig.sensor_dropout(False)
    probe.close()
    stop_node(node)
    master.close()
    rig.close()
    stop_bridge(bproc)


def diag(probe):
    return probe.diag.get(DIAG, (None, "", {}))


@pytest.fixture(autouse=True)
def healthy(setup):
    """Every test starts from fresh, plausible sensor data, with the devices OPERATIONAL: a master
    heartbeat starved past the I/O module's consumer time (CPU load in a full run) sends the module
    to PRE-OPERATIONAL, where it sends no PDOs; the real valve driver then starts it again, the
    stand-in master here did not, and every later test of the module failed with no data (seen in
    a fresh-clone CI run: 4 reruns, 2 failures)."""
    rig, probe, topics = setup
    master = _MASTER["m"]

    def operational():
        master.ensure_operational(time.monotonic(), 0.2)
        return rig.states == {"io": "OPERATIONAL", "encoder": "OPERATIONAL"}
    assert wait_for(operational, 10), rig.states
    rig.sensor_dropout(False)
    rig.set_pressures(ATM + 1.0e5, ATM + 1.0e5)
    rig.set_angle(0.0)
    time.sleep(0.05)
    for v in topics.values():
        v.clear()


def test_pressures_and_joint_state_reach_topics(setup):
    from pam_actuator_ros.model import Muscle, RotaryActuator, load_load, load_muscle, load_rig
    from pam_actuator_ros.paths import config_file
    rig, probe, topics = setup
    rig.set_pressures(ATM + 4.0e5, ATM + 2.0e5)
    rig.set_angle(0.2)
    assert wait_for(lambda: len(topics["joint_states"]) > 20 and len(topics["muscle_2/pressure"]) > 20, 15)
    p1, p2, js = topics["muscle_1/pressure"][-1], topics["muscle_2/pressure"][-1], topics["joint_states"][-1]
    lsb = 1.0e6 / 32767
    assert p1.fluid_pressure == pytest.approx(ATM + 4.0e5, abs=lsb) and p2.fluid_pressure == pytest.approx(ATM + 2.0e5,
                                                                                                           abs=lsb)
    assert js.name == ["pam_joint"] and js.position[0] == pytest.approx(0.2, abs=2 * math.pi / 4096)
    # the step itself is a (filtered) velocity spike that decays by tau/(tau + dt) per sample: a
    # still arm reads 0 once it has decayed (~50 samples), not at once
    assert wait_for(lambda: abs(topics["joint_states"][-1].velocity[0]) < 1e-6, 3), topics["joint_states"][-1]
    rp = config_file("rig.yaml")
    act = RotaryActuator(Muscle(load_muscle(config_file("muscle_mas20.yaml"))), load_rig(rp), load_load(rp))
    expected = float(act.torque(p1.fluid_pressure - ATM, p2.fluid_pressure - ATM, js.position[0]))
    assert js.effort[0] == pytest.approx(expected, rel=1e-6, abs=1e-9)
    now = probe.node.get_clock().now().nanoseconds
    stamp = js.header.stamp.sec * 1_000_000_000 + js.header.stamp.nanosec
    assert 0 < now - stamp < 5e9  # stamped with the (recent) receive time
    assert wait_for(lambda: diag(probe)[0] == 0, 3)


def test_velocity_is_the_filtered_derivative(setup):
    """A ramp of a bounded 2 s, judged on the samples stamped within it. (It ran until enough
    samples had come: on a loaded host past π, and the next test's jump back to 0, more than half
    a turn, unwrapped to 2π: "position 6.28" in a later test, run of 2026-12-23.)"""
    rig, probe, topics = setup
    w, seconds = 1.5, 2.0  # rad/s: -0.8 → +2.2 rad, within ±π
    done = threading.Event()
    window = {}

    def ramp():
        t0 = time.monotonic()
        window["start"] = time.time() + 0.3  # the filter's first 0.3 s left out
        while (el := time.monotonic() - t0) < seconds:
            rig.set_angle(-0.8 + w * el)
            time.sleep(0.001)
        window["end"] = time.time() - 0.01
        done.set()
    msgs = topics["joint_states"]
    msgs.clear()
    th = threading.Thread(target=ramp, daemon=True)
    th.start()
    stamp = lambda m: m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec  # noqa: E731  (bus times)
    assert done.wait(30)
    th.join()
    wait_for(lambda: msgs and stamp(msgs[-1]) >= window["end"], 5)  # what was in flight
    msgs = [m for m in list(msgs) if window["start"] <= stamp(m) <= window["end"]]
    assert len(msgs) > 100 and stamp(msgs[-1]) - stamp(msgs[0]) > 1.0, (len(msgs), window)
    sec0 = msgs[0].header.stamp.sec  # times from there, in ns: a float of ~1.8e9 s resolves only 0.2 µs
    t = [((m.header.stamp.sec - sec0) * 1_000_000_000 + m.header.stamp.nanosec) * 1e-9 for m in msgs]
    x, v = [m.position[0] for m in msgs], [m.velocity[0] for m in msgs]
    # the filter (bus/codec.py FilteredDerivative) on consecutive samples, with their stamps (the
    # bus times it differentiates on, plus one offset): v_i = v_(i-1) + (dx - v_(i-1)·dt)/(tau + dt).
    # A pair that does not follow is one with a sample lost in between, or a gap past the bridge's
    # stale_timeout, which resets the filter: 1-3 of 520-740 pairs beside two CPU hogs, 6 runs. A
    # filter of another law, or stamps not its times, misses in nearly every pair (before the
    # stamps were the bus times plus one offset, 3 of 6 runs beside the hogs failed a
    # window-wide identity on them).
    tau = 0.005  # velocity_time_constant default
    follows = [abs(v1 - (v0 + ((x1 - x0) - v0 * (t1 - t0)) / (tau + (t1 - t0)))) <= 1e-5 * (1.0 + abs(v1))
               for v0, v1, x0, x1, t0, t1 in zip(v, v[1:], x, x[1:], t, t[1:])]
    gaps = sorted((t1 - t0 for t0, t1 in zip(t, t[1:])), reverse=True)[:3]
    assert sum(follows) >= 0.95 * len(follows), f"{sum(follows)} of {len(follows)} pairs follow; longest gaps {gaps}"
    # and it is the ramp's rate, over the pairs that follow. Each such pair is tau·(v_i − v_(i−1)) + v_i·dt = dx,
    # so over a run of them Σ v·dt is the distance; over the whole window only if no pair broke. It broke by 5.6 %
    # in a CI run (2026-12-24) while the pairs held, as one gap past stale_timeout (a filter reset) would.
    pairs = [(v1, t1 - t0) for f, v1, t0, t1 in zip(follows, v[1:], t, t[1:]) if f]
    mean = sum(v1 * dt for v1, dt in pairs) / sum(dt for _, dt in pairs)
    assert mean == pytest.approx(w, rel=0.25), (mean, gaps)


def test_stale_data_stops_publishing_and_reports_error(setup):
    """The bridge publishes no joint state more than stale_timeout (on the bus) after the last
    pressure. Judged on the stamps, after a status sent since the dropout: an ERROR left from before
    it (a 1-Hz status, sent in a gap under load) once passed the wait at once, and the 50 ms of
    encoder frames the bridge rightly publishes before it calls the pressures stale came after the
    count was taken (fresh-clone CI, 2026-12-25: 11 then 37)."""
    rig, probe, topics = setup
    js, p1 = topics["joint_states"], topics["muscle_1/pressure"]
    assert wait_for(lambda: len(js) > 10 and len(p1) > 10, 15)
    probe.diag.pop(DIAG, None)
    rig.sensor_dropout(True)  # pressures stop; the encoder keeps sending
    assert wait_for(lambda: diag(probe)[0] == 2 and "stale" in diag(probe)[1], 3)
    time.sleep(0.3)  # what was in flight
    n = len(js)
    time.sleep(0.3)
    assert len(js) == n  # nothing published while stale
    after = (stamp_ns(js[-1].header.stamp) - stamp_ns(p1[-1].header.stamp)) * 1e-9
    assert after <= 0.05 + 1e-6, f"a joint state {1000 * after:.1f} ms after the last pressure (stale_timeout 50 ms)"
    rig.sensor_dropout(False)
    assert wait_for(lambda: len(topics["joint_states"]) > n + 10, 3)
    assert wait_for(lambda: diag(probe)[0] == 0, 3)


def test_malformed_frames_are_counted_and_dropped(setup):
    rig, probe, topics = setup
    rig.set_pressures(ATM + 1.0e5, ATM + 1.0e5)
    assert wait_for(lambda: len(topics["muscle_1/pressure"]) > 10, 15)
    for _ in range(5):
        rig.send_malformed("pressure", 3)
        rig.send_malformed("encoder", 7)
    rig.set_raw_counts(5000)  # beyond the 4096 counts/rev of a single-turn encoder
    rig.set_raw_pressures(-20000, 100)  # below the transducer's valid range
    time.sleep(0.1)
    rig.set_pressures(ATM + 1.0e5, ATM + 1.0e5)
    rig.set_angle(0.1)

    def counted():
        vals = diag(probe)[2]
        return int(vals.get("bad_length", 0)) >= 10 and int(vals.get("out_of_range", 0)) >= 2
    assert wait_for(counted, 4)
    assert all(m.fluid_pressure > ATM for m in topics["muscle_1/pressure"])
    assert all(abs(m.position[0]) < 0.5 for m in topics["joint_states"])
    js = topics["joint_states"]
    assert wait_for(lambda: len(js) > 0 and js[-1].position[0] == pytest.approx(0.1, abs=2e-3), 3)


def test_a_sample_is_timed_when_its_frame_was_on_the_bus():
    """The receipt less the frame's time on the wire (bus timestamp, same host), bounded to 0 … 0.1 s;
    the receipt itself without a frame time or under sim time. Through the websocket CAN bridge a
    frame spends 0.5-7 ms on the way; timed at receipt, the controller took samples for fresher
    than they were (a 10-deg hold of the processes graph rang 4-11 times in 120 s, 1-5 times timed
    on the bus: 3 runs each). The wire time is the receipt's own, on the wall clock by one offset:
    with a clock read of its own, later, it grew by whatever held the thread in between (run LD:
    2 ms; run MA, beside two hogs: a ramp's velocity 23 % off its stamps)."""
    import types

    from pam_actuator_ros.bus.master import SensorReceiver
    from pam_actuator_ros.nodes.sensor_bridge import SensorBridge
    wall_at_100 = 1.8e9  # the wall clock when the monotonic one read 100 s

    def fake(sent, sim=False):  # the node and its receiver, with only what the timing reads
        rx = types.SimpleNamespace(last_frame_time=sent, last_receipt=100.0, sim_time=sim,
                                   _to_wall_ns=lambda t: int(round((t - 100.0 + wall_at_100) * 1e9)))
        rx.wire_delay = types.MethodType(SensorReceiver.wire_delay, rx)
        return types.SimpleNamespace(rx=rx)
    assert SensorBridge._on_bus(fake(wall_at_100 - 0.004), 100.0) == pytest.approx(99.996, abs=1e-6)
    assert SensorBridge._on_bus(fake(wall_at_100 - 5.0), 100.0) == pytest.approx(99.9)  # bounded
    assert SensorBridge._on_bus(fake(wall_at_100 + 1.0), 100.0) == 100.0  # a clock step: never later than receipt
    assert SensorBridge._on_bus(fake(None), 100.0) == 100.0
    assert SensorBridge._on_bus(fake(wall_at_100 - 0.004, sim=True), 100.0) == 100.0
