"""`bench safety [--trials N] [--config processes|composed]`: wall-clock time from a fault to all
valves closed, in the real-time graph against the simulated plant, as percentiles over N trials.

Cases, each on a moving target (5° at 0.5 Hz) that keeps the valves switching:
- ``kill_<node>``: kill -9 of a node, then it is started again (the graph is not restarted);
- ``stop_position_controller``: SIGSTOP of the controller (its commands stop: the valve driver's
  command timeout), then SIGCONT.
- ``respawn_<node>``: at a 10° hold, kill -9 of a node, which the graph starts again from its
  spare after ``RESPAWN_DELAY_S`` (what `bringup --respawn` does): time until the node reports again, peak
  deviation of the true angle from the hold, time to valves closed (if they close), and the
  settling time and overshoot of a 10° step made right after it is back, judged by the demo's
  step goals (is the restarted node in charge?); not for composed_rig, whose restart restarts the
  simulated plant too. ``step_without_respawn``: the same hold and step with nothing killed, the
  layout's own step figure beside which the respawns' steps are read.
"Closed" is the first all-closed sample on the plant's ``sim/valve_outputs`` after which the
outputs stay closed for ``HOLD_S``; a trial where they do not close within ``WAIT_S`` counts as
not closed. Killing feedforward or stiffness_manager does not close the valves: the controller
holds their last output, by design. These are wall-clock figures (the simulated-time promise is
asserted in test_lockstep); they include the DDS hop of the observing topic.
The managed nodes are configured and activated by bringup's lifecycle manager after every start,
as under `bringup --respawn`. Benchmark: prints, asserts nothing."""
from __future__ import annotations

import math
import os
import signal
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ..paths import config_file
from ..reliability.analysis import time_to_closed
from .hoststeal import StealMeter

HOLD_S = 0.3
WAIT_S = 3.0
RESPAWN_DELAY_S = 0.5
HOLD_DEG, STEP_DEG = 10.0, 20.0
BACK_TO_STEP_S = 1.0  # from a respawned node's first report to the step
#: a step whose angle record has a longer gap than this is not judged (the probe, or the graph, stopped)
STEP_GAP_S = 0.2
KILLED = {"processes": ("valve_driver", "sensor_bridge", "position_controller", "feedforward", "stiffness_manager"),
          "composed": ("composed_rig", "position_controller", "feedforward", "stiffness_manager")}


def _closed_ms(valves, t_fault, now) -> float | None:
    """ms from t_fault until the outputs went 0 for good (reliability.analysis.time_to_closed), once
    they have stayed 0 for HOLD_S up to ``now``; None before that, or if they never close."""
    settled, _ = time_to_closed([(t, b) for t, b in valves if t > t_fault - 0.5], t_fault)
    if settled is None or now - (t_fault + settled) < HOLD_S:
        return None
    return settled * 1e3


def _percentiles(ms: list) -> dict:
    got = [m for m in ms if m is not None]
    out = {"trials": len(ms), "closed": len(got)}
    if got:
        a = np.array(got)
        out.update(median_ms=round(float(np.median(a)), 1), p90_ms=round(float(np.percentile(a, 90)), 1),
                   max_ms=round(float(a.max()), 1))
    return out


def _summary(rows: list) -> dict:
    """Per respawn case: the worst of each figure over the trials (None where never seen), how
    many trials met the goals, back within 2 s, within 1° of the hold and with the step after
    within the demo's step goals (the worst alone does not say), and in how many a spare took over
    (the others were cold starts)."""
    out = {"trials": len(rows), "from_spare": sum(1 for r in rows if r["from_spare"]),
           "step_met": sum(1 for r in rows if r["step_met"]), "step_judged": sum(1 for r in rows if r["step_judged"])}
    for key in (k for k in (rows[0] if rows else ()) if k not in ("from_spare", "step_met", "step_judged")):
        vals = [r[key] for r in rows if r[key] is not None]
        out[f"{key}_max"] = round(max(vals), 3) if vals else None
    if rows and "back_s" in rows[0]:  # a respawn (not the step alone)
        out["back_within_2s"] = sum(1 for r in rows if r["back_s"] is not None and r["back_s"] <= 2.0)
        out["held_within_1deg"] = sum(1 for r in rows if r["peak_deviation_deg"] is not None
                                      and r["peak_deviation_deg"] <= 1.0)
        back = [r["back_s"] for r in rows if r["back_s"] is not None]
        out["back_s_median"] = round(statistics.median(back), 3) if back else None
    return out


def _drive(graph, probe, angle):
    """``probe.paced(angle)`` (every 20 ms), tending the graph's spares at each beat as
    bringup --respawn does while it runs."""
    def beat(now):
        graph.tend_spares()
        return angle(now)
    return probe.paced(beat)


def _step(probe, drive, target) -> dict:
    """A step from the hold to STEP_DEG and back after 1.5 s each: its settling time and
    overshoot on the true angle (scenario.metrics, as the demo judges its steps). Not met, with
    no figure, unless the arm was at the hold when it began and the probe received the angle
    throughout (``step_judged``): a graph whose loop had stopped left the arm at the step's
    target, and each later "step" there counted as met, settled in 0 s."""
    from ..scenario.metrics import SETTLE_BAND_DEG, step_meets_goals, step_metrics
    t_step = time.monotonic()
    before = [math.degrees(a) for t, a in probe.angle if t > t_step - 0.2]
    at_hold = bool(before) and max(abs(d - HOLD_DEG) for d in before) <= SETTLE_BAND_DEG
    target["deg"] = STEP_DEG
    probe.spin_for(1.5, each=drive)
    seen = np.array([(t, math.degrees(a)) for t, a in probe.angle if t > t_step], dtype=float).reshape(-1, 2)
    t, deg = seen[:, 0], seen[:, 1]
    received = t.size >= 2 and float(np.max(np.diff(np.concatenate(([t_step], t, [t_step + 1.5]))))) <= STEP_GAP_S
    m = step_metrics(t, deg - STEP_DEG, deg, STEP_DEG, HOLD_DEG, t_step, t_step + 1.5)
    target["deg"] = HOLD_DEG
    probe.spin_for(1.5, each=drive)
    judged = at_hold and received
    return {"step_settle_s": m["settling_s"] if judged else None,
            "step_overshoot_pct": m["overshoot_pct"] if judged else None, "step_judged": judged,
            "step_met": judged and step_meets_goals(m["settling_s"], m["overshoot_pct"], STEP_DEG - HOLD_DEG)}


def respawn_trial(graph, probe, name, bring_up=lambda started: None) -> dict:
    """Hold 10°, kill -9 ``name``, start it again after RESPAWN_DELAY_S (``bring_up``: configure
    and activate what was started, in the background); then a 10° step (_step). Back: its
    diagnostics again, and active where the node is a managed one. ``name`` None: nothing
    killed, the hold and the step alone."""
    target = {"deg": HOLD_DEG}
    drive = _drive(graph, probe, lambda now: math.radians(target["deg"]))
    probe.spin_for(2.0, each=drive)  # settled at the hold
    if name is None:
        step = _step(probe, drive, target)
        del probe.angle[:-100], probe.valves[:-100]
        return {"from_spare": False, **step}
    t_kill, from_spare = time.monotonic(), graph.has_spare(name)
    graph.kill_node(name)
    while not (started := graph.respawn(RESPAWN_DELAY_S, say=lambda line: None)):
        probe.spin_for(0.02, each=drive)
    bring_up(started)

    def reports_active():
        _, _, values, t = probe.diag.get(name, (0, "", {}, 0.0))
        return t > t_kill + RESPAWN_DELAY_S and values.get("lifecycle", "active") == "active"
    back = probe.spin_until(reports_active, 10.0, each=drive)
    t_back = time.monotonic()
    probe.spin_for(BACK_TO_STEP_S, each=drive)
    hold = [abs(math.degrees(a) - HOLD_DEG) for t, a in probe.angle if t > t_kill]
    closed = _closed_ms(probe.valves, t_kill, time.monotonic())
    step = _step(probe, drive, target)
    del probe.angle[:-100], probe.valves[:-100]
    return {"back_s": round(t_back - t_kill, 3) if back else None, "peak_deviation_deg": max(hold, default=None),
            "closed_ms": closed, "from_spare": from_spare, **step}


def measure(trials: int = 20, config: str = "processes", log_dir=None) -> dict:
    from ..bringup import NodeGraph
    from ..bringup.lifecycle import LifecycleManager
    from ..cli.bringup import _bring_up, _hosted, composed_cpu, composed_nodes, composed_overlay
    from ..nodes.registry import MANAGED_NODES
    from ..reliability.probe import GraphProbe

    log_dir = Path(log_dir or tempfile.mkdtemp(prefix="pam-bench-safety-"))
    managed = {n: {"autostart": False} for n in MANAGED_NODES}  # bringup's lifecycle manager drives them
    if config == "composed":  # as bringup --composed and demo run it
        overlay = composed_overlay(f"pam_safety_{os.getpid()}", composed_cpu(0, [config_file("sim.yaml")]))
        graph = NodeGraph(config_file("sim.yaml"), log_dir=log_dir, bridge=False, nodes=composed_nodes(),
                          overlay=overlay, spares=True, node_args=managed)
    else:
        graph = NodeGraph(config_file("sim.yaml"), log_dir=log_dir, spares=True, node_args=managed)
    probe, manager = GraphProbe(name="safety_probe"), LifecycleManager()
    driving: list[threading.Thread] = []

    def bring_up(started):
        """As bringup does after a (re)start, in a thread: the probe keeps spinning meanwhile."""
        for t in driving:
            t.join()
        driving[:] = [threading.Thread(target=_bring_up, args=(manager, graph, started))]
        driving[0].start()

    drive = _drive(graph, probe, lambda now: math.radians(5.0) * math.sin(2 * math.pi * 0.5 * now))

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
        bring_up(graph.nodes)
        probe.spin_for(5.0, each=drive)
        graph.check_alive()
        for name in KILLED[config]:
            def kill(name=name):
                graph.kill_node(name)

            def restart(name=name):
                graph.start_node(name)
                bring_up([name])
                probe.spin_for(3.0, each=drive)
            results[f"kill_{name}"] = _percentiles([trial(kill, restart) for _ in range(trials)])
        respawns = max(1, min(trials, 5))
        results["step_without_respawn"] = _summary([respawn_trial(graph, probe, None) for _ in range(respawns)])
        for name in (n for n in KILLED[config] if n != "composed_rig"):  # the plant restarts with it: no hold to keep
            results[f"respawn_{name}"] = _summary([respawn_trial(graph, probe, name, bring_up)
                                                   for _ in range(respawns)])
        pc = graph.procs["position_controller"]

        def resume():
            pc.send_signal(signal.SIGCONT)
            probe.spin_for(1.0, each=drive)
        results["stop_position_controller"] = _percentiles(
            [trial(lambda: pc.send_signal(signal.SIGSTOP), resume) for _ in range(trials)])
        graph.check_alive()
    finally:
        for t in driving:
            t.join()
        manager.deactivate(graph.namespace, _hosted(graph.nodes))
        manager.close()
        probe.close()
        graph.stop()
    return {"config": config, "host_steal_pct": steal.percent(), **results, "log_dir": str(log_dir)}


def run(args) -> dict:
    if args.config not in KILLED:
        from ..cli.main import UsageError
        raise UsageError(f"safety has no --config {args.config}: that process hosts the simulated plant with every "
                         f"node, so a fault of a node is a fault of the plant too (use composed or processes)")
    return measure(trials=getattr(args, "trials", 20), config=args.config)
