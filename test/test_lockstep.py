"""The lockstep simulation: the node graph's control judged on simulated time (independent of the
host's load), and the valve driver's command timeout asserted end to end on the plant's clock."""
import contextlib
import json
import math
import subprocess
import sys
import textwrap
import time

import pytest
from _infra import FAST_STATUS, GraphNotReady, ready  # noqa: E402

from pam_actuator_ros.bus.codec import decode_time_of_day, encode_time_of_day

pytestmark = pytest.mark.simtime  # lockstep: simulated time, whatever the host's load

# a short scenario the controller was not tuned on: a hold, two steps of different size and sign.
# Each step is held 2 s, so its steady state (the segment's last 0.5 s) is judged 1.5-2 s after it:
# early in a hold the integral still moves the arm out of friction's grip in hops (one 2-ms pulse
# moves it 0.2-0.5 deg). Judged 1-1.5 s after the step, 7 of 144 headless holds (3 plants, 4
# scenarios) were beyond 0.3 deg and CI failed on one at 0.33 deg; 1.5-2 s after it, 0 of 144
# (docs/performance.md, "The steady-state window")
STEPS = textwrap.dedent("""\
    description: lockstep check, two steps
    duration: 5.0
    events:
      - {t: 0.0, angle_deg: 0.0, stiffness: 20.0, method: stiffness}
      - {t: 1.0, angle_deg: 15.0}
      - {t: 3.0, angle_deg: -10.0}
    """)


@pytest.mark.core
def test_time_of_day_carries_simulated_time_exactly():
    day_ns = 86_400 * 10 ** 9
    for t_ns in (0, 2_000_000, 123_456_000_000, day_ns + 4_000_000, 3 * day_ns):
        assert decode_time_of_day(encode_time_of_day(t_ns)) == t_ns
    assert encode_time_of_day(day_ns + 4_000_000) == bytes([4, 0, 0, 0, 1, 0])  # 4 ms, day 1 (hand-encoded)
    assert decode_time_of_day(encode_time_of_day(1_999_999)) == 2_000_000  # ms resolution, rounded
    assert decode_time_of_day(b"\0" * 5) is None


def _demo(tmp_path, config):
    scenario = tmp_path / "steps.yaml"
    scenario.write_text(STEPS)
    out = tmp_path / "demo"
    res = subprocess.run([str(_bin("pam-actuator")), "demo", "--lockstep", "--config", config, "--scenario",
                          str(scenario), "--out", str(out), "--no-bag", "--quiet", "--json"],
                         capture_output=True, text=True, timeout=900)
    if res.returncode != 0 and "graph not ready" in res.stderr:  # keep each process's log tail in the report
        logs = "\n".join(f"--- {f.name}\n" + "\n".join(f.read_text(errors="replace").splitlines()[-15:])
                         for f in sorted((out / "logs").glob("*.log")))
        raise GraphNotReady(res.stderr[-1500:] + "\n" + logs)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def _bin(name):
    from pathlib import Path
    return Path(sys.executable).parent / name


@pytest.mark.parametrize("config", ["processes", "composed"])
def test_lockstep_graph_meets_the_step_targets(tmp_path, config):
    """Every real node (processes: and the CAN bridge) in lockstep: the steps settle into ±0.5°
    within 0.5 s and hold within 0.3° (the project's quiet-host goals), whatever the host's load."""
    m = _demo(tmp_path, config)
    # the plant stepped in lockstep (its count is from the last 1-Hz status the demo received, so
    # it trails the run: beside two hogs it trailed by 1 s); that the record covers
    # the scenario shows in the step figures below (each needs its segment's last 0.5 s)
    assert m["lockstep"] is True and m["loop"]["lockstep"]["steps"] > 0
    print("lockstep counters:", m["loop"]["lockstep"], "wall s:", round(m["loop"]["wall_s"], 1),
          "host steal %:", round(m["loop"]["host_cpu_steal_pct"], 1))
    steps = [s for s in m["segments"] if s["kind"] == "step"][1:]  # [0] is the initial hold
    assert len(steps) == 2
    for s in steps:
        print({k: s.get(k) for k in ("t_start", "settling_s", "overshoot_pct", "ss_error_max_deg",
                                     "limit_cycle_pp_deg")})
        assert s["settling_s"] is not None and s["settling_s"] <= 0.5
        assert s["ss_error_max_deg"] <= 0.3
        assert s["limit_cycle_pp_deg"] <= 0.5
    assert m["safety"]["inlet_outlet_overlaps"] == 0


@contextlib.contextmanager
def _leaky_graph(config="composed"):
    """The graph in lockstep (composed, or every node its own process over the CAN bridge), a leak
    on muscle 1 (the pressure loop keeps pulsing its inlet at a hold), a probe holding 0.2 rad;
    yields (graph, probe, plant(key) -> float). Statuses at 5 Hz: the checks read the plant's
    figures from them."""
    import tempfile

    from pam_actuator_ros.bringup import NodeGraph
    from pam_actuator_ros.paths import config_file
    from pam_actuator_ros.reliability.probe import GraphProbe
    # ~150 kPa/s: the valve driver would report it as a large leak and close every valve (its
    # drift check); here the leak only keeps the inlet pulsing, so that check is set out of reach
    leak = {"simulated_plant": {"fault.leak_1": 5e-10}, "valve_driver": {"drift.leak_error": 1e7}}
    logs = tempfile.TemporaryDirectory(prefix="lockstep-leak-")  # each process's log, for a failure's report
    if config == "composed":
        g = NodeGraph(config_file("sim.yaml"), nodes=("composed_rig", "stiffness_manager", "feedforward",
                                                      "position_controller"),
                      bridge=False, overlay={**FAST_STATUS, "can.interface": "virtual", "can.channel": "lockstep_leak"},
                      node_args=leak, lockstep=True, log_dir=logs.name)
    else:
        g = NodeGraph(config_file("sim.yaml"), node_args=leak, lockstep=True, overlay=FAST_STATUS,
                      log_dir=logs.name)
    g.start()
    probe = GraphProbe()

    def plant(key):
        return float(probe.diag_value("simulated_plant", key, "-1"))
    try:
        probe.spin_until(lambda: plant("lockstep.last_command_s") > 1.0, timeout=60, each=probe.paced(0.2))
        ready(plant("lockstep.last_command_s") > 1.0, f"the graph did not come up: {probe.diag}")
        probe.spin_for(1.0, each=probe.paced(0.2))
        # the arm at the hold, its muscles filled: the checks below rely on the loop pulsing against
        # the leak. (Twice in about fifteen full runs, fresh-clone run FH and a run by hand on
        # 2026-12-22, the timeout check found both muscles at atmospheric pressure and the arm at 0,
        # as if no set-point had reached the controller; not reproduced in 15 runs of the case alone.
        # Every node's last status goes into the failure's report.)
        if not probe.spin_until(lambda: abs(plant("angle_rad") - 0.2) < 0.03 and plant("p1_pa") > 2e5, 20,
                                each=probe.paced(0.2)):
            raise AssertionError("the arm never reached the 0.2-rad hold:\n" + _report(g, probe, sorted(probe.diag)))
        yield g, probe, plant
    finally:
        probe.close()
        g.stop()
        logs.cleanup()


def _report(g, probe, nodes) -> str:
    """For a failure: what ``nodes`` last reported, who exited, each process's log tail."""
    return "\n".join([f"{n}: {probe.diag.get(n)}" for n in nodes] + [f"exited: {g.exited()}"]
                     + [f"--- {n}{g._tail(n, 15)}" for n in g.procs])


@pytest.fixture
def leaky_graph():
    with _leaky_graph() as g:
        yield g


PERIOD, HOP = 0.002, 0.0005  # PDO period, lockstep.inner_delay (simulated s)


@pytest.mark.parametrize("config,killed", [("composed", "position_controller"), ("processes", "sensor_bridge")])
def test_command_timeout_closes_the_valves_on_simulated_time(config, killed):
    """kill -9 of the position controller, or of sensor_bridge (the controller then has no sample
    to answer): the I/O module's outputs go all closed within command_timeout (+ one sample, + the
    CAN hop) of the last pressure command the valve driver took, on the plant's simulated clock;
    and the valves were still switching after that command (so it is the timeout that closed them,
    not a quiet hold)."""
    with _leaky_graph(config) as (g, probe, plant):
        g.kill_node(killed)
        _closed_by_the_command_timeout(g, probe, plant)


def _closed_by_the_command_timeout(g, probe, plant):
    # half a simulated second past the last command: the timeout has long closed the valves
    done = lambda: plant("sim_time") > plant("lockstep.last_command_s") + 0.5 > 0.5  # noqa: E731

    def why():
        return _report(g, probe, ("simulated_plant", "valve_driver"))
    assert probe.spin_until(done, timeout=120), why()
    last_cmd, opened, closed = (plant(k) for k in ("lockstep.last_command_s", "lockstep.outputs_opened_s",
                                                    "lockstep.outputs_closed_s"))
    timeout = 0.1  # sim.yaml command_timeout
    print(f"last command {last_cmd:.4f} s, last opening {opened:.4f} s, all closed {closed:.4f} s (simulated)")
    assert opened > last_cmd + 0.5 * timeout, why()  # the loop kept pulsing against the leak after the kill
    assert opened < closed <= last_cmd + timeout + 2 * PERIOD + HOP + 1e-6


def test_max_open_time_closes_valves_a_stalled_sample_stream_left_open(leaky_graph):
    """The I/O module stops sending pressure samples while a valve is open (the plant's stall armed
    to start at the first sample with an output driven): the valve driver closes it within
    max_open_time (+ its watchdog period, + a sample, + the CAN hop), simulated time."""
    g, probe, plant = leaky_graph
    max_open, watchdog = 0.012, 0.01  # sim.yaml max_open_time, watchdog_period
    before = plant("lockstep.fault_changes")  # (a count: simulated time may stand still meanwhile)
    res = probe.set_params("simulated_plant", **{"fault.pressure_tpdo_silent_when_open": True})
    assert all(ok for ok, _ in res), res
    # the leak keeps the inlet pulsing, so the stall catches one within a second or so
    assert probe.spin_until(lambda: plant("lockstep.fault_changes") > before, 30), probe.diag.get("simulated_plant")
    fault_at, bits = plant("lockstep.fault_at_s"), int(plant("lockstep.outputs_at_fault"))
    assert bits, "the stall started with no output driven"
    assert probe.spin_until(lambda: plant("lockstep.outputs_closed_s") > fault_at, 30), probe.diag
    closed = plant("lockstep.outputs_closed_s")
    print(f"stall at {fault_at:.4f} s with outputs 0x{bits:02X}, all closed {closed:.4f} s (simulated)")
    assert closed <= fault_at + max_open + watchdog + PERIOD + HOP + 1e-6
    assert all(ok for ok, _ in probe.set_params("simulated_plant", **{"fault.pressure_tpdo_silent_when_open": False}))


def test_a_pressure_bias_arriving_closes_that_muscle_until_it_is_gone():
    """+30 kPa on muscle 1's transducer at a moving target, in lockstep (the samples' times are the plant's
    own: the valve driver's reading-step check is on): ERROR naming muscle 1, its valves closed in
    every write while muscle 2 is still driven; bias off: reported no more, muscle 1 driven again."""
    from pam_actuator_ros.control.valves import M1_IN, M1_OUT, M2_IN, M2_OUT
    with _leaky_graph() as (g, probe, plant):
        assert all(ok for ok, _ in probe.set_params("simulated_plant", **{"fault.leak_1": 0.0}))
        hold = probe.paced(lambda now: 0.2 + 0.05 * math.sin(2 * math.pi * 0.5 * now))  # valves switch
        probe.spin_for(1.0, each=hold)
        assert probe.diag_value("valve_driver", "reading_check") == "on"
        t_inj = time.monotonic()
        assert all(ok for ok, _ in probe.set_params("simulated_plant", **{"fault.pressure_bias_1": 30e3}))

        def reported():
            vd = probe.diag.get("valve_driver")
            return bool(vd and vd[3] > t_inj and vd[0] == 2 and "muscle 1: pressure reading off by +" in vd[1])
        assert probe.spin_until(reported, 60, each=hold), probe.diag.get("valve_driver")
        t_rep = time.monotonic()
        probe.spin_for(1.5, each=hold)
        during = [b for t, b in probe.valve_state if t > t_rep]
        assert during and all(b & (M1_IN | M1_OUT) == 0 for b in during), sorted(set(during))
        assert any(b & (M2_IN | M2_OUT) for b in during), "muscle 2 is no longer regulated"
        assert all(ok for ok, _ in probe.set_params("simulated_plant", **{"fault.pressure_bias_1": 0.0}))
        t_off = time.monotonic()
        back = lambda: probe.diag.get("valve_driver", (0, "", {}, 0))[3] > t_off + 0.5 and \
            "reading off" not in probe.diag["valve_driver"][1]  # noqa: E731
        assert probe.spin_until(back, 60, each=hold), probe.diag.get("valve_driver")
        probe.spin_for(1.0, each=hold)
        assert any(b & (M1_IN | M1_OUT) for t, b in probe.valve_state if t > t_off), "muscle 1 not driven again"
