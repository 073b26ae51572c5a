"""`bench soak --minutes N [--actuators K] [--config composed|processes]`: the whole graph (one per
arm, all on one bus, as `bringup --sim --actuators K`) against the simulated plant for N minutes,
every arm running the same looping scenario (slow sine, steps, stiffness changes). Reports, per
arm and per process: memory (RSS) at start (after warm-up), after each time window and at the end;
per window the outer loop (the controller's pressure commands: period p99, gaps longer than the
nominal period + 5 ms) and the inner loop (the valve driver's own count of pressure samples
whose valve decision took > 5 ms); inlet+outlet overlaps on the ground truth; and the steps of
the first and of the last whole cycle against the demo's targets (settling into ±0.5°,
overshoot, steady-state error), so a control that degrades over time shows. Benchmark: prints,
asserts nothing."""
from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ..paths import config_file
from .hoststeal import StealMeter

WINDOW_S = 30.0
WARMUP_S = 10.0
MISS_MS = 5.0
CYCLE_S = 30.0
STEPS = (-15.0, 0.0, 15.0, 5.0)  # degrees, 2.5 s each from 10 s into a cycle
#: (node, diagnostics key) of the fault checks' counters: a fault-free soak must end with none
FAULT_COUNTERS = (("valve_driver", "drift_detections"), ("valve_driver", "plausibility_trips"),
                  ("valve_driver", "reading_steps"), ("position_controller", "torque_check_trips"))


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
    c = t % CYCLE_S
    if c < 10.0:
        return math.radians(10.0 * math.sin(2 * math.pi * 0.25 * c)), None
    if c < 20.0:
        return math.radians(STEPS[int((c - 10.0) // 2.5)]), None
    return 0.0, (10.0, 30.0, 60.0, 20.0)[int((c - 20.0) // 2.5)]


def cycle_steps(angle: list, t_start: float, cycle: int) -> list[dict]:
    """Step figures of one cycle's step part from (t, φ) ground truth (times as ``t_start``)."""
    from ..scenario.metrics import step_metrics
    if not angle:
        return []
    a = np.array(angle, float)
    t, deg = a[:, 0] - t_start, np.degrees(a[:, 1])
    out = []
    for j, target in enumerate(STEPS):
        t0 = cycle * CYCLE_S + 10.0 + 2.5 * j
        previous = STEPS[j - 1] if j else 0.0  # the sine before the steps ends at 0°
        m = step_metrics(t, deg - target, deg, target, previous, t0, t0 + 2.5)
        out.append({"step_deg": target - previous, **{k: (None if v is None else round(v, 3)) for k, v in m.items()}})
    return out


def _worst(steps: list[dict]) -> dict:
    def worst(key):
        vals = [s[key] for s in steps if s.get(key) is not None]
        return max(vals) if vals else None
    unsettled = sum(1 for s in steps if s["settling_s"] is None)
    return {"settle_worst_s": worst("settling_s"), "unsettled": unsettled,
            "overshoot_worst_pct": worst("overshoot_pct"), "ss_error_max_worst_deg": worst("ss_error_max_deg")}


def measure(minutes: float = 10.0, rate: float = 500.0, log_dir=None, actuators: int = 1,
            config: str = "processes", lockstep: bool = False) -> dict:
    """``lockstep``: every arm's plant steps with its controllers on its own simulated clock, and
    the soak runs ``minutes`` of simulated time; the scenario, the windows' rates and gaps and the
    step figures then all count that time, so they no longer depend on the host's load (two arms
    over-commit the 2 cores of this VM: docs/reliability.md). RSS stays a wall-clock figure."""
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64, Header

    from ..bringup import GraphError
    from ..bus.bridge import stop_bridge
    from ..cli.bringup import CONFIGS, config_process, connect_bus, graphs_for
    from ..nodes._runtime import END_OF_TIME_NS, LOCKSTEP_ACK_TOPIC, set_stamp, stamp_ns
    from ..reliability.analysis import overlaps
    from ..reliability.probe import GraphProbe

    log_dir = Path(log_dir or tempfile.mkdtemp(prefix="pam-bench-soak-"))
    args = argparse.Namespace(sim=True, composed=CONFIGS[config], actuators=actuators, log_dir=str(log_dir),
                              overlay=[], lockstep=lockstep)
    graphs = graphs_for(args, config_file("sim.yaml"))
    bridge = None
    for g in graphs:
        g.node_args.setdefault("valve_driver", {})["pdo_period"] = 1.0 / rate
    probes, cmd_t, angles, pubs_k, acks = [], [], [], [], []
    t_start = [time.monotonic()] * actuators  # each arm's scenario time 0 (on its clock)
    state = [{"next": 0.0, "k": None, "acked": None} for _ in range(actuators)]

    def clock(k) -> float:
        """Arm k's time [s]: its plant's simulated time in lockstep, else the wall clock."""
        return probes[k].node.get_clock().now().nanoseconds * 1e-9 if lockstep else time.monotonic()

    def drive(k):
        now = clock(k)
        st = state[k]
        if lockstep and now != st["acked"]:  # the targets up to now are out: the plant may go on
            st["acked"] = now
            set_stamp(acks[k][0].stamp, int(round(now * 1e9)))
            acks[k][1].publish(acks[k][0])
        if now < st["next"]:
            return
        st["next"] = now + 0.02
        angle, stiffness = scenario_target(now - t_start[k])
        probes[k].target(angle)
        if stiffness is not None and stiffness != st["k"]:
            st["k"] = stiffness
            pubs_k[k].publish(Float64(data=stiffness))

    def spin_until(t_arm: float):
        """Until every arm's scenario time reached ``t_arm`` (the graphs checked once a second)."""
        check = time.monotonic() + 1.0
        while min(clock(k) - t_start[k] for k in range(len(probes))) < t_arm:
            for k, p in enumerate(probes):
                p.ex.spin_once(timeout_sec=0.002)
                drive(k)
            if time.monotonic() > check:
                check = time.monotonic() + 1.0
                for g in graphs:
                    g.check_alive()

    windows = []
    try:
        bridge = connect_bus(graphs, config_file("sim.yaml"), CONFIGS[config] is not None)
        for g in graphs:
            g.start()
        for k, g in enumerate(graphs):
            p = GraphProbe(namespace=g.namespace, name=f"soak_probe_{k + 1}", clock=g.clock if lockstep else None)
            times: list = []
            angle: list = []
            if lockstep:  # the stamps: the simulated time of the sample each answers or shows
                p.node.create_subscription(FluidPressure, "muscle_1/pressure_command",
                                           lambda m, times=times: times.append(stamp_ns(m.header.stamp) * 1e-9), 1000)
                p.node.create_subscription(
                    JointState, "sim/joint_states",
                    lambda m, angle=angle: angle.append((stamp_ns(m.header.stamp) * 1e-9, m.position[0]))
                    if m.position else None, 1000)
                acks.append((Header(frame_id="soak"), p.node.create_publisher(Header, LOCKSTEP_ACK_TOPIC, 10)))
            else:
                p.node.create_subscription(FluidPressure, "muscle_1/pressure_command",
                                           lambda m, times=times: times.append(time.monotonic()), 1000)
            pubs_k.append(p.node.create_publisher(Float64, "target_stiffness", 10))
            probes.append(p)
            cmd_t.append(times)
            angles.append(angle if lockstep else p.angle)
        ready_by = time.monotonic() + 60.0
        while not all(cmd_t) and time.monotonic() < ready_by:  # every arm's controller commands
            for k, p in enumerate(probes):
                p.ex.spin_once(timeout_sec=0.01)
                drive(k)
        if not all(cmd_t):
            raise GraphError(f"no pressure commands from arm(s) {[k + 1 for k, c in enumerate(cmd_t) if not c]} "
                             f"within 60 s (logs in {log_dir})")
        t_start = [clock(k) for k in range(actuators)]  # the scenario's time 0: cycles are counted from here
        for st in state:
            st["next"] = 0.0
        wall0, steal = time.monotonic(), StealMeter()
        spin_until(WARMUP_S)
        for g in graphs:
            g.check_alive()
        named = {}
        for k, g in enumerate(graphs):
            tag = f"arm_{k + 1}:" if actuators > 1 else ""
            named.update({f"{tag}{n}": p.pid for n, p in g.procs.items()})
        rss0 = _rss(named)
        driver = config_process(config) or "valve_driver"

        def inner_misses(p):
            return int(float(p.diag_value("valve_driver", "inner_deadline_misses", 0)))
        t_end = WARMUP_S + minutes * 60.0
        inner0 = [inner_misses(p) for p in probes]
        w0 = WARMUP_S
        while w0 < t_end - 1e-9:
            w1 = min(w0 + WINDOW_S, t_end)
            k0 = [len(c) for c in cmd_t]
            # each arm's own time at the window's start: in lockstep one arm runs ahead of the other
            # (the window ends when the last reaches w1), and counted from w0 its rate read 8 % low
            e0 = [clock(k) for k in range(actuators)]
            spin_until(w1)
            for g in graphs:
                g.check_alive()
            row = {"t_s": round(w0 - WARMUP_S, 1)}
            for k, p in enumerate(probes):
                ct = np.array(cmd_t[k][k0[k]:])
                gaps = np.diff(ct) * 1e3 if ct.size > 2 else np.array([math.nan])
                nominal = float(np.median(gaps))  # the PDO period × the decimations
                inner1 = inner_misses(p)
                row[f"arm_{k + 1}"] = {"rate_hz": round(ct.size / (clock(k) - e0[k]), 1),
                                       "period_p99_ms": round(float(np.percentile(gaps, 99)), 3),
                                       "max_gap_ms": round(float(np.max(gaps)), 2),
                                       "misses_over_5ms": int(np.sum(gaps > nominal + MISS_MS)),
                                       "inner_misses_over_5ms": inner1 - inner0[k]}
                inner0[k] = inner1
                del cmd_t[k][:k0[k]]
            row["rss_mb"] = _rss(named)  # the curve: bounded buffers filling level off, a leak does not
            windows.append(row)
            w0 = w1
        wall_s, steal_pct = time.monotonic() - wall0, steal.percent()
        rss1 = _rss(named)
        arms = {}
        first_cycle = int(math.ceil(WARMUP_S / CYCLE_S))  # the first cycle that began after the warm-up
        for k, p in enumerate(probes):
            last_cycle = int((clock(k) - t_start[k]) // CYCLE_S) - 1
            first = cycle_steps(angles[k], t_start[k], first_cycle)
            last = cycle_steps(angles[k], t_start[k], last_cycle)
            arms[f"arm_{k + 1}"] = {"valve_overlaps": len(overlaps(p.valves)),
                                    "steps_first_cycle": _worst(first), "steps_last_cycle": _worst(last),
                                    "first_cycle": first_cycle, "last_cycle": last_cycle,
                                    "fault_reports": {key: p.diag_value(n, key) for n, key in FAULT_COUNTERS}}
            if lockstep:
                arms[f"arm_{k + 1}"]["real_time_factor"] = round((clock(k) - t_start[k]) / wall_s, 3)
                arms[f"arm_{k + 1}"]["lockstep"] = {key[len("lockstep."):]: v for key, v in
                                                    p.diag.get("simulated_plant", (0, "", {}))[2].items()
                                                    if key.startswith("lockstep.")}
                # this driver's part is over: the plant no longer waits for it
                set_stamp(acks[k][0].stamp, END_OF_TIME_NS)
                acks[k][1].publish(acks[k][0])
    finally:
        for p in probes:
            p.close()
        for g in reversed(graphs):
            g.stop()
        if bridge is not None:
            stop_bridge(bridge)
    growth = {n: (round(100.0 * (rss1[n] - rss0[n]) / rss0[n], 2) if rss0.get(n) and rss1.get(n) else None)
              for n in rss0}

    def over_windows(arm, key, fn):
        return fn(w[arm][key] for w in windows)
    summary = {}
    for arm in arms:
        summary[arm] = {**arms[arm],
                        "period_p99_ms_max": over_windows(arm, "period_p99_ms", max),
                        "deadline_misses_over_5ms": over_windows(arm, "misses_over_5ms", sum),
                        "inner_deadline_misses_over_5ms": over_windows(arm, "inner_misses_over_5ms", sum),
                        "max_gap_ms": over_windows(arm, "max_gap_ms", max),
                        "rate_hz_min": over_windows(arm, "rate_hz", min)}
    return {"minutes": minutes, "actuators": actuators, "config": config, "lockstep": lockstep,
            "time": "simulated" if lockstep else "wall", "wall_s": round(wall_s, 1), "host_steal_pct": steal_pct,
            "driver_process": driver,
            "cpu_affinity": {g.namespace: g.overlay.get("cpu_affinity") for g in graphs},
            "rss_start_mb": rss0, "rss_end_mb": rss1, "rss_growth_pct": growth,
            "rss_growth_max_pct": max((g for g in growth.values() if g is not None), default=math.nan),
            "arms": summary, "windows": windows, "log_dir": str(log_dir)}


def run(args) -> dict:
    return measure(minutes=args.minutes if args.minutes is not None else 10.0, rate=args.rate,
                   actuators=getattr(args, "actuators", 1), config=args.config,
                   lockstep=getattr(args, "lockstep", False))
