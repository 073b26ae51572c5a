"""`bench loop [--config processes|composed|composed_arm] [--rate HZ] [--seconds S]`: the closed loop's timing and CPU,
with the valve driver's real-time options and without them (ratios).

Runs the graph against the simulated plant holding a set-point (with a slow sine so the valves
work) and measures from a probe node: the outer loop's output rate and period jitter, its latency
(muscle_1/pressure_command arrival − the stamp of the joint_states sample it answers, which it
carries; stamped by sensor_bridge on CAN receive), the inner loop's latency (the valve driver's
own figure: pressure PDO on the bus → its valve decision written, from /diagnostics), message
loss, and the CPU of every graph process.

*processes*: every node its own process plus the python-can-remote bridge.
*composed*: valve_driver + sensor_bridge + simulated_plant in one process on an in-process bus
(composed_rig), the three control nodes as processes. *composed_arm*: all six in one process.
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ..paths import config_file
from .hoststeal import StealMeter


def _graph(config: str, rate: float, log_dir: Path, realtime: bool):
    from ..bringup import NODE_ORDER, NodeGraph
    period = 1.0 / rate
    rates = {"valve_driver": {"pdo_period": period, **({} if realtime else {"thread_priority": 0})},
             "simulated_plant": {"publish_rate": 50.0}}
    if config != "processes":  # as bringup --composed [arm] and demo run it
        from ..cli.bringup import composed_cpu, composed_nodes, composed_overlay, config_process
        nodes = composed_nodes(process=config_process(config))
        node_args = {"valve_driver": rates["valve_driver"],
                     "simulated_plant": {**rates["simulated_plant"],
                                         **({} if realtime else {"device_thread_priority": 0})}}
        return NodeGraph(config_file("sim.yaml"), nodes=nodes, log_dir=log_dir, bridge=False, node_args=node_args,
                         overlay=composed_overlay("pam_bench", composed_cpu(0, [config_file("sim.yaml")])
                                                  if realtime else None))
    return NodeGraph(config_file("sim.yaml"), nodes=NODE_ORDER, log_dir=log_dir, node_args=rates)


def _cpu_seconds(pids) -> float:
    import psutil
    total = 0.0
    for pid in pids:
        try:
            t = psutil.Process(pid).cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def measure(config="processes", rate=500.0, seconds=10.0, warmup=4.0, log_dir=None, realtime=True) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    log_dir = Path(log_dir or tempfile.mkdtemp(prefix="pam-bench-loop-"))
    graph = _graph(config, rate, log_dir, realtime)
    from ..nodes._runtime import network_defaults
    from ..nodes.signals import close_ros
    network_defaults()
    rclpy.init(args=["pam_bench_loop"])
    node = rclpy.create_node("bench_loop_probe", namespace="/pam")
    ex = EventsExecutor()
    ex.add_node(node)
    state = {"js": 0, "cmd": 0, "measuring": False, "inner_p99_ms": None, "rt": {}}
    cmd_t, lat = [], []

    def on_js(msg):
        if state["measuring"]:
            state["js"] += 1

    def on_cmd(msg):
        if not state["measuring"]:
            return
        now = node.get_clock().now().nanoseconds
        state["cmd"] += 1
        cmd_t.append(now * 1e-9)
        lat.append((now - (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)) * 1e-9)

    def on_diag(msg):
        for st in msg.status:
            if state["measuring"] and st.name.endswith("/valve_driver"):
                v = {kv.key: kv.value for kv in st.values}
                if "inner_latency_p99_ms" in v:
                    state["inner_p99_ms"] = float(v["inner_latency_p99_ms"])
                state["rt"] = {k[3:]: val for k, val in v.items() if k.startswith("rt.")}

    qos = QoSProfile(depth=100)
    node.create_subscription(JointState, "joint_states", on_js, qos)
    node.create_subscription(FluidPressure, "muscle_1/pressure_command", on_cmd, qos)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    pub = node.create_publisher(Float64, "target_angle", 10)
    try:
        graph.start()
        t0 = time.monotonic()
        cpu0 = wall0 = None
        while True:
            t = time.monotonic() - t0
            if t > warmup + seconds:
                break
            if cpu0 is None and t >= warmup:
                named = {n: p.pid for n, p in graph.procs.items()}
                if graph.bridge:
                    named["can_bridge"] = graph.bridge.pid
                pids = list(named.values())
                per0 = {n: _cpu_seconds([pid]) for n, pid in named.items()}
                cpu0, wall0 = _cpu_seconds(pids), time.monotonic()
                steal = StealMeter()
                state["measuring"] = True
            pub.publish(Float64(data=math.radians(10.0 * math.sin(2 * math.pi * 0.25 * t))))
            end = time.monotonic() + 0.01
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.002)
            graph.check_alive()
        wall = time.monotonic() - wall0
        cpu = (_cpu_seconds(pids) - cpu0) / wall
        per = {n: round((_cpu_seconds([pid]) - per0[n]) / wall, 3) for n, pid in named.items()}
    finally:
        graph.stop()
        close_ros(ex, [node])
    ct = np.array(cmd_t)
    periods = np.diff(ct) if ct.size > 2 else np.array([math.nan])
    achieved = (ct.size - 1) / (ct[-1] - ct[0]) if ct.size > 2 else 0.0
    nominal = float(np.median(periods)) if ct.size > 2 else math.nan  # the PDO rate / the decimations
    lat_ms = np.array(lat) * 1e3
    outer = float(np.percentile(lat_ms, 99)) if lat_ms.size else None
    return {"config": config, "rate_hz": float(achieved),
            "period_p99_error_ms": float(np.percentile(np.abs(periods - nominal), 99) * 1e3),
            "inner_latency_p99_ms": state["inner_p99_ms"], "outer_latency_p99_ms": outer,
            "latency_p99_ms": outer, "latency_median_ms": float(np.median(lat_ms)) if lat_ms.size else None,
            "cpu_cores": float(cpu), "cpu_by_process": per, "host_cpu_steal_pct": steal.percent(), "rt": state["rt"],
            "pdo_rate_hz": float(rate), "joint_states_received": state["js"], "commands_received": state["cmd"],
            "loss_pct": float(max(0.0, 1 - state["cmd"] / max(1, state["js"])) * 100)}


def run(args) -> dict:
    """The graph with the valve driver's real-time options, then without (thread_priority 0): the
    first run's figures, plus the second's latencies and their ratios (with / without)."""
    seconds = args.seconds or 10.0
    on = measure(config=args.config, rate=args.rate, seconds=seconds)
    off = measure(config=args.config, rate=args.rate, seconds=seconds, realtime=False)
    for key in ("inner_latency_p99_ms", "outer_latency_p99_ms", "period_p99_error_ms"):
        on[f"without_rt_{key}"] = off[key]
        on[f"rt_ratio_{key}"] = on[key] / off[key] if on[key] and off[key] else None
    on["without_rt_host_cpu_steal_pct"] = off["host_cpu_steal_pct"]
    return on
