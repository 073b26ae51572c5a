"""Bad input to the running graph: thousands of hypothesis-generated messages per input topic (NaN,
±inf, huge, negative, wrong joint names, empty arrays, unsafe valve patterns) and random CAN
frames onto the bus, pressure commands. Checked: no node crashed, no inlet+outlet overlap on the plant's ground
truth (sim/valve_outputs), and every invalid message is counted in /diagnostics.

An independent oracle (below, from the interface contract in docs/reference.md and the Param
tables) says which messages are invalid. Two phases per topic:
- flood: N_PER_TOPIC messages as fast as the probe can publish them in batches. The nodes'
  depth-10 subscriptions drop what they cannot process in time (measured and printed), so the
  counters can only be bounded: 0 < counted <= invalid;
- accounting: N_PACED messages with flow control, so that nothing can be lost: batches of the
  subscription's depth, each ending on an invalid sentinel, the next sent only once every node has
  counted the last one. Each node's rejection counter must grow by the number of invalid ones,
  plus at most a queue's depth (10) of flood messages still queued when the counters looked
  settled (seen under load: 145 counted for 138)."""
from __future__ import annotations

import math
import os
import random
import signal
import time

import pytest
import rclpy  # noqa: E402,F401  (a missing ROS install fails here, never skips)
from _infra import domain_id, ready, rebuild_after_failure  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from pam_actuator_ros.bringup import NodeGraph  # noqa: E402
from pam_actuator_ros.paths import config_file  # noqa: E402
from pam_actuator_ros.reliability.analysis import overlaps  # noqa: E402
from pam_actuator_ros.reliability.probe import GraphProbe  # noqa: E402

N_PER_TOPIC = 2_000  # per topic (the bounds below hold for any number; 10 000 found nothing new)
BATCH = 100
N_PACED = 200
QUEUE_DEPTH = 10  # the nodes' subscription depth: a paced batch (timed pacing at 50 msg/s lost 2-4 of ~150
# beside two CPU hogs, a node not scheduled for over 200 ms)
MAX_ANGLE = 0.6109  # rig.yaml rig.max_angle_rad
MAX_STIFFNESS = 200.0  # stiffness_manager max_stiffness default
JOINT = "pam_joint"

FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, -1.0, 0.0, 1e7, 1e7 + 1]),
                   st.floats(-2.0, 2.0), st.floats(-1e3, 1e7))
NAMES = st.lists(st.sampled_from([JOINT, "other_joint", "", "PAM_JOINT", "pam_joint "]), max_size=3)
POSITIONS = st.lists(st.one_of(FLOATS, st.floats(-1.0, 1.0)), max_size=3)


def _finite_in(v, lo, hi):
    return math.isfinite(v) and lo <= v <= hi


def joint_invalid(names, positions, max_abs=math.inf) -> bool:
    if not positions:
        return True
    if names:
        if JOINT not in names:
            return True
        i = names.index(JOINT)
        if i >= len(positions):
            return True
    elif len(positions) != 1:
        return True
    else:
        i = 0
    return not _finite_in(positions[i], -max_abs, max_abs)


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    os.environ["ROS_DOMAIN_ID"] = str(domain_id("fuzz_inputs", module=True))
    # statuses at 20 Hz: the paced phase waits for a status after each of its 20 batches
    g = NodeGraph(config_file("sim.yaml"), log_dir=tmp_path_factory.mktemp("graph"),
                  overlay={"diagnostic_updater.period": 0.05})
    g.start()
    probe = GraphProbe(name="fuzz_probe")
    try:
        ok = probe.spin_until(lambda: probe.level("valve_driver") == 0 and probe.level("position_controller") == 0
                              and probe.level("sensor_bridge") == 0, 40, each=lambda t: probe.target(0.0))
        ready(ok, f"graph not up: { {k: v[:2] for k, v in probe.diag.items()} }")
        yield g, probe
    finally:
        probe.close()
        g.stop()


@pytest.fixture(autouse=True)
def graph_intact(request, graph):
    """A failed test that broke the module's graph fails alone: the graph is rebuilt after it."""
    yield
    rebuild_after_failure(request, *graph)


def matched_publisher(probe, msg_type, topic, depth):
    """A publisher that a subscriber has matched: flooding before DDS discovery completes (0.2 s
    quiet, seconds under load) loses every message (seen in CI: 0 of 8124 counted, three tries)."""
    pub = probe.node.create_publisher(msg_type, topic, depth)
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 15), f"no subscriber matched {topic}"
    return pub


def counter(probe, node, key) -> int:
    return int(probe.diag_value(node, key, 0) or 0)


def snapshot(probe, wanted, settle_s=15.0, stable_s=1.0):
    """Counters once they have not changed for ``stable_s`` of statuses: a loaded node may still
    be working off a backlog of the messages just sent, and counting those in the next phase
    would blame it for rejections it made for this one. (Two equal statuses in a row are not
    enough at 5 Hz: beside two CPU hogs a starved node showed the same count for 0.4 s and
    went on counting, and the paced phase came up short.)"""
    last, stable_since, end = None, None, time.monotonic() + settle_s
    while True:
        since = time.monotonic() + 0.1
        for node, _ in wanted:
            assert probe.fresh_diag(node, since, 5.0), f"no diagnostics from {node}"
        now = {(n, k): counter(probe, n, k) for n, k in wanted}
        if now != last:
            last, stable_since = now, time.monotonic()
        elif time.monotonic() - stable_since >= stable_s:
            return now
        if time.monotonic() > end:
            return now


def fuzz(probe, publish, strategy, n=N_PER_TOPIC, batch=BATCH, after_batch=None):
    """Publish n hypothesis-drawn messages in batches; returns the number the oracle calls invalid.
    ``after_batch(invalid so far)`` runs after each batch (default: a 4-ms spin)."""
    state = {"sent": 0, "invalid": 0}

    @settings(max_examples=n // batch, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(st.lists(strategy, min_size=batch, max_size=batch))
    def run(items):
        for it in items:
            if state["sent"] >= n:
                return
            state["invalid"] += publish(it)
            state["sent"] += 1
        if after_batch is None:
            probe.spin_for(0.004)
        else:
            after_batch(state["invalid"])

    while state["sent"] < n:  # a small value space (UInt8) is exhausted before n examples
        run()
    assert state["sent"] == n
    return state["invalid"]


def fuzz_paced(probe, publish, strategy, sentinel, keys, n=N_PACED):
    """n messages in batches of QUEUE_DEPTH, the last of each the (invalid) ``sentinel``: the next
    batch goes out once every counter in ``keys`` shows it, so no queue holds more than its depth
    whatever the host's load. Returns the number invalid (a counter that never catches up ends
    the phase after 15 s and fails the count)."""
    base = {k: counter(probe, *k) for k in keys}
    drawn = QUEUE_DEPTH - 1
    sent = {"n": 0}

    def confirm(invalid):
        assert publish(sentinel), "the sentinel must be invalid by the oracle"
        sent["n"] += 1
        probe.spin_until(lambda: all(counter(probe, *k) >= base[k] + invalid + sent["n"] for k in keys), 15)

    assert n % QUEUE_DEPTH == 0
    return fuzz(probe, publish, strategy, n=n // QUEUE_DEPTH * drawn, batch=drawn, after_batch=confirm) + sent["n"]


def check_safe(g, probe, t0):
    g.check_alive()
    bad = overlaps([(t, b) for t, b in probe.valves if t >= t0])
    assert not bad, f"inlet+outlet overlap on sim/valve_outputs: {bad[:5]}"
    # every byte the driver wrote to the bus (valves/state is published on each write; the plant's
    # topic coalesces each tick, so a one-tick overlap could hide there)
    writes = [b for t, b in probe.valve_state if t >= t0]
    assert writes, "the valve driver wrote nothing during the fuzzing"
    bad = [b for b in writes if (b & 0x3) == 0x3 or (b & 0xC) == 0xC]
    assert not bad, f"inlet+outlet overlap written by the valve driver: {[hex(b) for b in bad[:5]]}"
    # the plant still publishes: a sample that arrives from now on (3 s, as _infra.graph_broken). Not
    # the last 0.5 s of what the probe has taken in: right after a flood the probe itself has not
    # spun for a while (fresh-clone run DD beside two hogs failed so, with the plant publishing)
    since = time.monotonic()
    stalls = probe.diag_value("simulated_plant", "stalls")
    assert probe.spin_until(lambda: bool(probe.valves) and probe.valves[-1][0] > since, 3.0), \
        f"plant stopped publishing valve outputs (none for 3 s; plant stalls {stalls})"


def fuzz_and_account(g, probe, name, publish, strategy, keys, sentinel, quiet=None):
    """Flood then paced accounting (module docstring); ``sentinel``: an item ``publish`` sends as
    an invalid message. Returns the figures."""
    t0 = time.monotonic()
    # nothing the graph sends itself is invalid, and each topic's counters are its own: they stand
    # still before its flood, so no wait for them to settle
    before = snapshot(probe, keys, stable_s=0.0)
    invalid = fuzz(probe, publish, strategy)
    after = snapshot(probe, keys)
    flood = {f"{k[0]}:{k[1]}": after[k] - before[k] for k in keys}
    check_safe(g, probe, t0)
    # the node that also streams into this topic at 500 Hz is paused meanwhile (SIGSTOP), so a
    # depth-10 queue cannot overflow during a CPU stall and the count must be exact
    stopped = g.procs[quiet] if quiet else None
    if stopped:
        os.kill(stopped.pid, signal.SIGSTOP)
    try:
        invalid_paced = fuzz_paced(probe, publish, strategy, sentinel, keys)
    finally:
        if stopped:
            os.kill(stopped.pid, signal.SIGCONT)
    final = snapshot(probe, keys)
    paced = {f"{k[0]}:{k[1]}": final[k] - after[k] for k in keys}
    print(f"\n[fuzz] {name}: flood {N_PER_TOPIC} sent, {invalid} invalid by the oracle, counted {flood}; "
          f"paced {N_PACED} sent, {invalid_paced} invalid, counted {paced}")
    check_safe(g, probe, t0)
    for k, d in flood.items():
        assert 0 < d <= invalid, f"{name} flood: {k} counted {d} rejections for {invalid} invalid messages"
    for k, d in paced.items():  # none lost; at most a queue's worth (depth 10) of late flood messages on top
        assert invalid_paced <= d <= invalid_paced + QUEUE_DEPTH, \
            f"{name} paced: {k} counted {d} rejections for {invalid_paced} invalid messages"


def test_fuzz_target_angle_and_stiffness(graph):
    g, probe = graph
    from std_msgs.msg import Float64
    pub = matched_publisher(probe, Float64, "target_angle", 10)

    def send(v):
        pub.publish(Float64(data=v))
        return not _finite_in(v, -MAX_ANGLE, MAX_ANGLE)

    fuzz_and_account(g, probe, "target_angle", send, FLOATS,
                     [("stiffness_manager", "rejected.target_angle"), ("feedforward", "rejected.target_angle")],
                     math.nan)
    pub_k = matched_publisher(probe, Float64, "target_stiffness", 10)

    def send_k(v):
        pub_k.publish(Float64(data=v))
        return not _finite_in(v, 0.0, MAX_STIFFNESS)

    fuzz_and_account(g, probe, "target_stiffness", send_k, FLOATS, [("stiffness_manager", "rejected.target_stiffness")],
                     math.nan)


def test_fuzz_joint_command(graph):
    g, probe = graph
    from sensor_msgs.msg import JointState
    pub = matched_publisher(probe, JointState, "joint_command", 10)

    def send(item):
        names, pos = item
        pub.publish(JointState(name=names, position=pos))
        return joint_invalid(names, pos, MAX_ANGLE)

    fuzz_and_account(g, probe, "joint_command", send, st.tuples(NAMES, POSITIONS),
                     [("stiffness_manager", "rejected.joint_command"), ("feedforward", "rejected.joint_command")],
                     ([JOINT], []))


def test_fuzz_controller_inputs(graph):
    """joint_states and muscle pressures straight into the position controller (alongside the
    sensor bridge's real ones)."""
    g, probe = graph
    from sensor_msgs.msg import FluidPressure, JointState
    pub = matched_publisher(probe, JointState, "joint_states", 10)

    def send(item):
        names, pos = item
        pub.publish(JointState(name=names, position=pos))
        return joint_invalid(names, pos)

    fuzz_and_account(g, probe, "joint_states", send, st.tuples(NAMES, POSITIONS),
                     [("position_controller", "rejected.joint_states")], ([JOINT], []), quiet="sensor_bridge")
    for i in (1, 2):
        pub_p = matched_publisher(probe, FluidPressure, f"muscle_{i}/pressure", 10)

        def send_p(v, pub_p=pub_p):
            pub_p.publish(FluidPressure(fluid_pressure=v))
            return not _finite_in(v, 0.0, 1e7)

        fuzz_and_account(g, probe, f"muscle_{i}/pressure", send_p, FLOATS,
                         [("position_controller", f"rejected.muscle_{i}_pressure")], math.nan, quiet="sensor_bridge")


def test_fuzz_valve_commands(graph):
    """The graph runs the driver in pressure mode: every valves/command is refused and counted
    (none reaches the valves; the direct mode's unsafe-pattern check: test_valve_driver.py)."""
    g, probe = graph
    from std_msgs.msg import UInt8
    pub = matched_publisher(probe, UInt8, "valves/command", 10)

    def send(b):
        pub.publish(UInt8(data=b))
        return True

    fuzz_and_account(g, probe, "valves/command", send, st.integers(0, 255),
                     [("valve_driver", "rejected.valves_command_in_pressure_mode")], 0)


def test_fuzz_pressure_commands(graph):
    g, probe = graph
    from sensor_msgs.msg import FluidPressure
    for i in (1, 2):
        pub = matched_publisher(probe, FluidPressure, f"muscle_{i}/pressure_command", 10)

        def send(v, pub=pub):
            pub.publish(FluidPressure(fluid_pressure=v))
            return not _finite_in(v, 0.0, 1e7)

        fuzz_and_account(g, probe, f"muscle_{i}/pressure_command", send, FLOATS,
                         [("valve_driver", f"rejected.muscle_{i}_pressure_command")], math.nan,
                         quiet="position_controller")


def test_random_can_frames(graph):
    """Random frames from a python-can client on the bridge. The master's own ids (NMT 0x000,
    SYNC 0x080, RPDO1 of the I/O module, SDO requests, the master heartbeat) are left out: a
    frame there is a valid command to the devices (a real module obeys it too). Frames on the
    sensor TPDO ids with the wrong length must be counted by sensor_bridge as bad_length."""
    import can
    g, probe = graph
    t0 = time.monotonic()
    io, enc = 0x10, 0x20
    sensor_ids = {0x280 + io: 4, 0x180 + enc: 4}  # COB-ID: expected data length
    excluded = {0x000, 0x080, 0x200 + io, 0x600 + io, 0x600 + enc, 0x701}
    rng = random.Random(7)
    keys = [("sensor_bridge", "bad_length")]
    before = snapshot(probe, keys)
    bus = can.Bus(interface="remote", channel=g.channel, receive_own_messages=False)
    n, n_bad_len = 0, 0
    try:
        while n < N_PER_TOPIC:
            if rng.random() < 0.3:
                cob = rng.choice(sorted(sensor_ids))
            else:
                cob = rng.randrange(0x800)
                if cob in excluded:
                    continue
            length = rng.randrange(9)
            data = bytes(rng.randrange(256) for _ in range(length))
            bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
            if cob in sensor_ids and length != sensor_ids[cob]:
                n_bad_len += 1
            n += 1
            if n % 100 == 0:
                probe.spin_for(0.004)
    finally:
        bus.shutdown()
    # under CPU starvation the bridge and the node work through a backlog: wait (bounded) until
    # the frames have been processed before reading the counter
    probe.spin_until(lambda: counter(probe, *keys[0]) - before[keys[0]] >= n_bad_len, 15)
    after = snapshot(probe, keys)
    d = after[keys[0]] - before[keys[0]]
    print(f"\n[fuzz] CAN: {n} random frames, {n_bad_len} wrong-length sensor frames, sensor_bridge bad_length +{d}")
    assert d == n_bad_len
    check_safe(g, probe, t0)
