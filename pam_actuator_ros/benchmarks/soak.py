"""`bench soak --minutes N`: the whole graph against the simulated plant for N minutes, running
scenarios in a loop (slow sine, steps, stiffness changes), reporting memory (RSS) per process at
start (after warm-up) and end and, per time window, the outer loop (the controller's pressure
commands: period p99, gaps longer than the nominal period + 5 ms) and the inner loop (the valve
driver's own count of pressure samples whose valve decision took > 5 ms, from its diagnostics).
Benchmark: prints, asserts nothing."""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ..paths import config_file

WINDOW_S = 30.0
WARMUP_S = 10.0
MISS_MS = 5.0


def _rss(named: dict) -> dict:
    import psutil
    out = {}
    for n, pid in named.items():
        try:
            out[n] = round(psutil.Process(pid).memory_info().rss / 2 ** 20, 1)
        except psutil.Error:
            out[n] = None
    return out


def scenario_target(t: float):
    """(angle rad, stiffness N·m/rad or None) of the looping scenario at time t (period 30 s)."""
    c = t % 30.0
    if c < 10.0:
        return math.radians(10.0 * math.sin(2 * math.pi * 0.25 * c)), None
    if c < 20.0:
        return math.radians((-15.0, 0.0, 15.0, 5.0)[int((c - 10.0) // 2.5)]), None
    return 0.0, (10.0, 30.0, 60.0, 20.0)[int((c - 20.0) // 2.5)]


def measure(minutes: float = 10.0, rate: float = 500.0, log_dir=None) -> dict:
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float64

    from ..bringup import NodeGraph
    from ..reliability.analysis import overlaps
    from ..reliability.probe import GraphProbe

    log_dir = Path(log_dir or tempfile.mkdtemp(prefix="pam-bench-soak-"))
    graph = NodeGraph(config_file("sim.yaml"), log_dir=log_dir,
                      node_args={"valve_driver": {"pdo_period": 1.0 / rate}})
    probe = GraphProbe(name="soak_probe")
    cmd_t = []
    probe.node.create_subscription(FluidPressure, "muscle_1/pressure_command",
                                   lambda m: cmd_t.append(time.monotonic()), 1000)
    pub_k = probe.node.create_publisher(Float64, "target_stiffness", 10)
    state = {"next": 0.0, "k": None}
    t_start = time.monotonic()

    def drive(now):
        if now < state["next"]:
            return
        state["next"] = now + 0.02
        angle, k = scenario_target(now - t_start)
        probe.target(angle)
        if k is not None and k != state["k"]:
            state["k"] = k
            pub_k.publish(Float64(data=k))

    windows = []
    try:
        graph.start()
        probe.spin_for(WARMUP_S, each=drive)
        graph.check_alive()
        named = {n: p.pid for n, p in graph.procs.items()}
        if graph.bridge:
            named["can_bridge"] = graph.bridge.pid
        rss0 = _rss(named)
        driver = "valve_driver"

        def inner_misses():
            return int(float(probe.diag_value(driver, "inner_deadline_misses", 0)))
        t_end = time.monotonic() + minutes * 60.0
        inner0 = inner_misses()
        while time.monotonic() < t_end:
            w0 = time.monotonic()
            k0 = len(cmd_t)
            probe.spin_for(min(WINDOW_S, t_end - w0), each=drive)
            graph.check_alive()
            ct = np.array(cmd_t[k0:])
            gaps = np.diff(ct) * 1e3 if ct.size > 2 else np.array([math.nan])
            nominal = float(np.median(gaps))  # the PDO period × the decimations
            inner1 = inner_misses()
            windows.append({"t_s": round(w0 - t_start - WARMUP_S, 1),
                            "rate_hz": round(ct.size / (time.monotonic() - w0), 1),
                            "period_p99_ms": round(float(np.percentile(gaps, 99)), 3),
                            "max_gap_ms": round(float(np.max(gaps)), 2),
                            "misses_over_5ms": int(np.sum(gaps > nominal + MISS_MS)),
                            "inner_misses_over_5ms": inner1 - inner0})
            inner0 = inner1
            del cmd_t[:k0]
        rss1 = _rss(named)
        n_overlap = len(overlaps(probe.valves))
    finally:
        probe.close()
        graph.stop()
    growth = {n: (round(100.0 * (rss1[n] - rss0[n]) / rss0[n], 2) if rss0.get(n) and rss1.get(n) else None)
              for n in rss0}
    return {"minutes": minutes, "rss_start_mb": rss0, "rss_end_mb": rss1, "rss_growth_pct": growth,
            "rss_growth_max_pct": max((g for g in growth.values() if g is not None), default=math.nan),
            "windows": windows, "period_p99_ms_max": max(w["period_p99_ms"] for w in windows),
            "deadline_misses_over_5ms": sum(w["misses_over_5ms"] for w in windows),
            "inner_deadline_misses_over_5ms": sum(w["inner_misses_over_5ms"] for w in windows),
            "max_gap_ms": max(w["max_gap_ms"] for w in windows), "valve_overlaps": n_overlap,
            "log_dir": str(log_dir)}


def run(args) -> dict:
    return measure(minutes=args.minutes if args.minutes is not None else 10.0, rate=args.rate)
