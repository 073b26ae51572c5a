"""`bench safety [--trials N] [--config processes|composed]`: wall-clock time from a fault to all
valves closed, in the real-time graph against the simulated plant, as percentiles over N trials.

Cases, each on a moving target (5° at 0.5 Hz) that keeps the valves switching:
- ``kill_<node>``: kill -9 of a node, then it is started again (the graph is not restarted);
- ``stop_position_controller``: SIGSTOP of the controller (its commands stop: the valve driver's
  command timeout), then SIGCONT.
"Closed" is the first all-closed sample on the plant's ``sim/valve_outputs`` after which the
outputs stay closed for ``HOLD_S``; a trial where they do not close within ``WAIT_S`` counts as
not closed. Killing feedforward or stiffness_manager does not close the valves: the controller
holds their last output, by design. These are wall-clock figures (the simulated-time promise is
asserted in test_lockstep); they include the DDS hop of the observing topic.
Benchmark: prints, asserts nothing."""
from __future__ import annotations

import math
import os
import signal
import tempfile
import time
from pathlib import Path

import numpy as np

from ..paths import config_file
from .hoststeal import StealMeter

HOLD_S = 0.3
WAIT_S = 3.0
KILLED = {"processes": ("valve_driver", "sensor_bridge", "position_controller", "feedforward", "stiffness_manager"),
          "composed": ("composed_rig", "position_controller", "feedforward", "stiffness_manager")}


def _closed_ms(valves, t_fault, now) -> float | None:
    """ms from t_fault to the first 0 sample followed by zeros only for HOLD_S (None: not closed)."""
    start = None
    for t, b in valves:
        if t <= t_fault:
            continue
        if b:
            start = None
        elif start is None:
            start = t
        if start is not None and t - start >= HOLD_S:
            return (start - t_fault) * 1e3
    if start is not None and now - start >= HOLD_S:
        return (start - t_fault) * 1e3
    return None


def _percentiles(ms: list) -> dict:
    got = [m for m in ms if m is not None]
    out = {"trials": len(ms), "closed": len(got)}
    if got:
        a = np.array(got)
        out.update(median_ms=round(float(np.median(a)), 1), p90_ms=round(float(np.percentile(a, 90)), 1),
                   max_ms=round(float(a.max()), 1))
    return out


def measure(trials: int = 20, config: str = "processes", log_dir=None) -> dict:
    from ..bringup import NodeGraph
    from ..reliability.probe import GraphProbe

    log_dir = Path(log_dir or tempfile.mkdtemp(prefix="pam-bench-safety-"))
    if config == "composed":
        graph = NodeGraph(config_file("sim.yaml"), log_dir=log_dir, bridge=False,
                          nodes=("composed_rig", "stiffness_manager", "feedforward", "position_controller"),
                          overlay={"can.interface": "virtual", "can.channel": f"pam_safety_{os.getpid()}"})
    else:
        graph = NodeGraph(config_file("sim.yaml"), log_dir=log_dir)
    probe = GraphProbe(name="safety_probe")
    state = {"next": 0.0}

    def drive(now):
        if now >= state["next"]:
            state["next"] = now + 0.02
            probe.target(math.radians(5.0) * math.sin(2 * math.pi * 0.5 * now))

    def switching(timeout=30.0) -> bool:
        t = time.monotonic()
        return probe.spin_until(lambda: sum(1 for ts, b in probe.valves if ts > t and b) >= 5, timeout, each=drive)

    def trial(fault, recover) -> float | None:
        if not switching():
            return None
        t_fault = time.monotonic()
        fault()
        probe.spin_until(lambda: _closed_ms(probe.valves, t_fault, time.monotonic()) is not None, WAIT_S, each=drive)
        ms = _closed_ms(probe.valves, t_fault, time.monotonic())
        recover()
        del probe.valves[:-100]
        return ms

    results, steal = {}, StealMeter()
    try:
        graph.start()
        probe.spin_for(5.0, each=drive)
        graph.check_alive()
        for name in KILLED[config]:
            def kill(name=name):
                graph.kill_node(name)

            def restart(name=name):
                graph.start_node(name)
                probe.spin_for(3.0, each=drive)
            results[f"kill_{name}"] = _percentiles([trial(kill, restart) for _ in range(trials)])
        pc = graph.procs["position_controller"]

        def resume():
            pc.send_signal(signal.SIGCONT)
            probe.spin_for(1.0, each=drive)
        results["stop_position_controller"] = _percentiles(
            [trial(lambda: pc.send_signal(signal.SIGSTOP), resume) for _ in range(trials)])
        graph.check_alive()
    finally:
        probe.close()
        graph.stop()
    return {"config": config, "host_steal_pct": steal.percent(), **results, "log_dir": str(log_dir)}


def run(args) -> dict:
    return measure(trials=getattr(args, "trials", 20), config=args.config)
