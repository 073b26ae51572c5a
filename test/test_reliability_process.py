"""Process faults: kill -9 each node of the running graph (and the CAN bridge) in turn, measure
on the plant's ground truth (sim/valve_outputs) how long until every valve is closed, restart
it and measure the angle deviation after the restart.

Times are printed (no timed asserts): goal <= 150 ms. Asserted: the all-closed state is reached,
no inlet+outlet overlap ever appears, the loop comes back after the restart.
To keep the valves working at the moment of the kill, the target is a slow sine and the kill is
sent while the ground-truth outputs are not 0; from the kill on the target is held constant.
"""
from __future__ import annotations

import json
import math
import os
import signal
import time

import pytest
import rclpy  # noqa: E402,F401  (a missing ROS install fails here, never skips)
from _infra import FAST_STATUS, domain_id, rebuild_after_failure  # noqa: E402

from pam_actuator_ros.bringup import NodeGraph  # noqa: E402
from pam_actuator_ros.bus.bridge import start_bridge  # noqa: E402
from pam_actuator_ros.paths import config_file  # noqa: E402
from pam_actuator_ros.reliability.analysis import overlaps, peak_deviation, time_to_closed, value_at  # noqa: E402
from pam_actuator_ros.reliability.probe import GraphProbe  # noqa: E402

OBSERVE_S = 0.6  # window after the kill in which the valves must close
RESUMED_S = 0.1  # the window runs on until samples have been arriving this long after it
RESUME_S = 2.0  # window after the loop is back in which the deviation is measured
RESULTS: dict = {}


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    os.environ["ROS_DOMAIN_ID"] = str(domain_id("reliability_process", module=True))
    g = NodeGraph(config_file("sim.yaml"), log_dir=tmp_path_factory.mktemp("graph"),
                  overlay=FAST_STATUS)  # "loop running" seen sooner
    g.start()
    probe = GraphProbe()
    try:
        yield g, probe
    finally:
        probe.close()
        g.stop()
        out = os.environ.get("PAM_RELIABILITY_OUT")
        if out:
            with open(out, "a") as f:
                f.write(json.dumps({"process_faults": RESULTS}) + "\n")


@pytest.fixture(autouse=True)
def graph_intact(request, graph):
    """A failed test that broke the module's graph fails alone: the graph is rebuilt after it."""
    yield
    rebuild_after_failure(request, *graph)


class Sine:
    """Slow sine target while running; constant (its last value) once held."""

    def __init__(self, probe, amplitude_deg=8.0, freq=0.3):
        self.probe, self.a, self.f = probe, math.radians(amplitude_deg), freq
        self.t0 = time.monotonic()
        self.hold = None
        self._next = 0.0

    def __call__(self, now):
        if now < self._next:
            return
        self._next = now + 0.02
        value = self.hold if self.hold is not None else self.a * math.sin(2 * math.pi * self.f * (now - self.t0))
        self.value = value
        self.probe.target(value)


def loop_running(probe, since):
    """Valve driver driving and controller OK, both reported after ``since``."""
    def ok():
        vd, pc = probe.diag.get("valve_driver"), probe.diag.get("position_controller")
        return bool(vd and pc and vd[3] > since and pc[3] > since and vd[0] == 0 and "regulating" in vd[1]
                    and pc[0] == 0)
    return ok


def graph_view(probe) -> dict:
    """What DDS discovery shows this probe: publishers / subscribers per loop topic."""
    n = probe.node
    return {t: (n.count_publishers(f"/pam/{t}"), n.count_subscribers(f"/pam/{t}"))
            for t in ("feedforward/set_point", "joint_states", "muscle_1/pressure_command", "target_angle")}


def restart(g, name):
    if name == "can_bridge":
        port = int(g.channel.rstrip("/").rsplit(":", 1)[1])
        g.bridge, _ = start_bridge(port)
    else:
        g.start_node(name)


def kill(g, name):
    proc = g.bridge if name == "can_bridge" else g.procs[name]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=5)


# the nodes whose death must close all valves (the loop's data/command path); the other two
# only feed set-points: the loop holds the last valid set-point (by design), valves keep working
SAFETY_PATH = ("valve_driver", "sensor_bridge", "position_controller", "can_bridge")


@pytest.mark.parametrize("name", ["valve_driver", "sensor_bridge", "position_controller", "feedforward",
                                  "stiffness_manager", "can_bridge"])
def test_kill_9_closes_valves_and_restart_resumes(graph, name):
    g, probe = graph
    sine = Sine(probe)
    if not probe.spin_until(loop_running(probe, time.monotonic()), 20, each=sine):
        # a case before this one (or this test's previous try) left the graph broken: start this
        # case from a fresh graph, so that one failure does not fail every later case as well
        print(f"\n[process fault] graph not running before {name}, restarting it: "
              f"{ {k: v[:2] for k, v in probe.diag.items()} }")
        g.stop()
        g.start()
    assert probe.spin_until(loop_running(probe, time.monotonic()), 40, each=sine), \
        f"loop not running before the kill: { {k: v[:2] for k, v in probe.diag.items()} }"
    probe.spin_for(1.0, each=sine)
    # kill while the ground truth shows an open valve
    assert probe.spin_until(lambda: probe.valves and probe.valves[-1][1] != 0, 5, each=sine), "valves never open"
    t_kill = time.monotonic()
    kill(g, name)
    sine.hold = sine.value
    stalls_before = probe.diag_value("simulated_plant", "stalls")
    probe.spin_for(OBSERVE_S, each=sine)
    # the samples are timed on arrival. After a stall of the plant or of this probe (seen in suite
    # runs: none arrived in the last 0.5 s of the window, then one that still showed the valves
    # open: the state before the stall, published or taken in late) the first sample after the
    # window is stale, so the window ends only once samples have been arriving for RESUMED_S
    # after it: the verdict is never drawn before fresh data is in
    t_obs = t_kill + OBSERVE_S
    probe.spin_until(lambda: probe.valves and probe.valves[-1][0] > t_obs, 5.0, each=sine)
    resumed = next((t for t, _ in probe.valves if t > t_obs), t_obs)
    probe.spin_until(lambda: probe.valves[-1][0] > resumed + RESUMED_S, 5.0, each=sine)
    end = max(t_obs, probe.valves[-1][0])
    window = [(t, b) for t, b in probe.valves if t_kill - 0.5 <= t <= end]
    arrivals = [t for t, _ in window if t > t_kill]
    longest_gap = max((b - a for a, b in zip([t_kill] + arrivals, arrivals)), default=None)
    settled, first = time_to_closed(window, t_kill)
    # restart; the deviation is measured against the angle just before the restart
    t_restart = time.monotonic()
    angle_before = value_at(probe.angle, t_restart)
    restart(g, name)
    back = probe.spin_until(loop_running(probe, time.monotonic() + 0.05), 30, each=sine)
    t_back = time.monotonic()
    probe.spin_for(RESUME_S, each=sine)
    dev = peak_deviation(probe.angle, t_restart, t_back + RESUME_S, angle_before)
    g.check_alive()
    res = {"first_all_closed_ms": None if first is None else round(first * 1e3, 1),
           "stays_closed_ms": None if settled is None else round(settled * 1e3, 1),
           "restart_to_loop_s": round(t_back - t_restart, 2), "loop_back": back,
           "angle_before_restart_deg": round(math.degrees(angle_before), 2),
           "target_deg": round(math.degrees(sine.hold), 2),
           "peak_deviation_after_restart_deg": round(math.degrees(dev), 2),
           "longest_arrival_gap_ms": None if longest_gap is None else round(longest_gap * 1e3),
           "plant_stalls": f"{stalls_before} -> {probe.diag_value('simulated_plant', 'stalls')}"}
    RESULTS[name] = res
    print(f"\n[process fault] kill -9 {name}: {res}")
    assert not overlaps(probe.valves), f"inlet+outlet overlap: {overlaps(probe.valves)[:5]}"
    assert first is not None, f"valves never all closed after killing {name}: {window[-10:]}; {res}"
    if name in SAFETY_PATH:
        assert settled is not None, f"valves did not stay closed after killing {name}: {window[-20:]}"
    assert back, (f"loop not back after restarting {name}: { {k: v[:2] for k, v in probe.diag.items()} }; "
                  f"the probe sees {graph_view(probe)}")
