"""`pam-actuator demo`: the whole node graph against the simulated plant, driven by a scenario.

Starts the six nodes as separate processes (plus the CAN bridge), publishes the scenario's
set-points, records every topic to an MCAP rosbag2, and evaluates the run on the plant's ground
truth (sim/ topics): metrics.json, four plots and, with --json, one JSON line at the end.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from ..benchmarks.hoststeal import StealMeter
from ..bringup.graph import node_file_params
from ..nodes.signals import catch_signals, close_ros, spin_once
from ..paths import config_file
from .bringup import composed_cpu, composed_nodes, composed_overlay, config_process, plant_file_arg
from .main import UsageError


def add_arguments(p):
    p.add_argument("--scenario", default="scenarios/default.yaml",
                   help="scenario YAML (a path, or a name in config/; default: scenarios/default.yaml)")
    p.add_argument("--out", default="out/demo", help="output directory for plots, metrics and the bag")
    p.add_argument("--params", default="sim.yaml", help="parameter file of the graph (default: config/sim.yaml)")
    p.add_argument("--overlay", action="append", default=[], metavar="FILE",
                   help="parameter file loaded after --params (repeatable), e.g. the output of `identify --out`")
    p.add_argument("--plant-file", default=None,
                   help="plant parameter file for the simulated plant (a path, or a name in config/, e.g. "
                        "plants/plant_slow_valves.yaml; default: the params file's plant_file)")
    p.add_argument("--namespace", default="/pam")
    p.add_argument("--json", action="store_true", help="last stdout line: the metrics as one JSON object")
    p.add_argument("--no-bag", action="store_true", help="do not write the rosbag2 recording")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--config", choices=("composed", "composed_arm", "processes"), default="composed",
                   help="composed (default): valve_driver + sensor_bridge + plant in one process on an in-process "
                        "bus, the control nodes as processes; composed_arm: every node in one process (the "
                        "lowest CPU); processes: every node its own process over the "
                        "python-can-remote CAN bridge (saturates a 2-core machine together with the recorder: "
                        "docs/performance.md)")
    p.add_argument("--lockstep", action="store_true",
                   help="the plant steps in lockstep with the controllers on a simulated /clock (use_sim_time): "
                        "results independent of the host's load; the run may be slower than real time")
    p.add_argument("--foxglove", action="store_true",
                   help="serve the topics live to Foxglove Studio (ws://127.0.0.1:PORT)")
    p.add_argument("--foxglove-port", type=int, default=8765, help="port of the Foxglove server (0: any free port)")
    p.add_argument("--ready-timeout", type=float, default=60.0, help="seconds to wait for the graph to come up")


class _Collector:
    """Ground-truth traces and loop timing, appended by the recorder's callbacks."""

    def __init__(self, atm_pa: float, lockstep: bool = False):
        self.atm = atm_pa
        self.lockstep_run = lockstep
        self.t0_ns = None
        self.angle = []  # (t, phi)
        self.p1 = []
        self.p2 = []
        self.valves = []
        self.cmd = []
        self.latency = []
        self.meas_angle = None
        self.last_js_stamp_ns = None
        self.setpoints = []
        self.inner_p99_ms = None  # the valve driver's own figure (diagnostics)
        self.command_age_ms = None  # (p50, p99) of the pressure commands' age as the valve driver takes them
        self.sample_age_ms = None  # (p50, p99) of joint_states' age as the controller takes them
        self.plant_late_ms = None  # (p50, p99, max) of how late the plant's valves acted against their RPDOs
        self.fault_reports = {}
        self.controller_faults = {}  # position_controller's torque check
        self.inner_samples = 0
        self.lockstep = {}  # the plant's lockstep counters (diagnostics)
        self.status = {}  # node -> its last diagnostics message

    def rel(self, t_ns):
        return (t_ns - self.t0_ns) * 1e-9 if self.t0_ns is not None else None

    # ground truth at the plant's own stamps (in lockstep the simulated time of the state)
    def on_truth_js(self, msg, t_ns):
        if msg.position and self.t0_ns is not None:
            self.angle.append((self.rel(_stamp_ns(msg)), msg.position[0]))

    def on_p(self, which):
        def cb(msg, t_ns):
            if self.t0_ns is not None:
                (self.p1 if which == 1 else self.p2).append((self.rel(_stamp_ns(msg)), msg.fluid_pressure - self.atm))
        return cb

    def on_valves(self, msg, t_ns):
        if self.t0_ns is not None:
            self.valves.append((self.rel(t_ns), int(msg.data)))

    def on_js(self, msg, t_ns):
        if msg.position:
            self.meas_angle = msg.position[0]
        self.last_js_stamp_ns = _stamp_ns(msg)

    def on_set_point(self, msg, t_ns):
        if self.t0_ns is not None and len(msg.data) >= 3:
            self.setpoints.append((self.rel(t_ns), msg.data[1] - self.atm, msg.data[2] - self.atm))

    def on_cmd(self, msg, t_ns):
        """A pressure command: the outer loop's latency is its arrival − the stamp of the
        joint_states sample it answers (which it carries)."""
        if self.t0_ns is None:
            return
        if self.lockstep_run:  # the plant waited for it: the period is the stamps', there is no latency
            self.cmd.append(self.rel(_stamp_ns(msg)))
            return
        self.cmd.append(self.rel(t_ns))
        lat = (t_ns - _stamp_ns(msg)) * 1e-9
        if 0 <= lat < 1.0:
            self.latency.append(lat)

    def on_diagnostics(self, msg, t_ns):
        for st in msg.status:
            self.status[st.name.rsplit("/", 1)[-1]] = st.message
            if st.name.endswith("/simulated_plant"):
                vals = {kv.key: kv.value for kv in st.values}
                if "valve_switch_late_p99_ms" in vals:  # the emulation's own lateness (simulated_plant.py)
                    self.plant_late_ms = tuple(float(vals[f"valve_switch_late_{k}_ms"]) for k in ("p50", "p99", "max"))
                if vals.get("lockstep") == "True":
                    self.lockstep = {k[len("lockstep."):]: float(v)
                                     for k, v in vals.items() if k.startswith("lockstep.")}
            if st.name.endswith("/position_controller"):
                vals = {kv.key: kv.value for kv in st.values}
                if "torque_check_trips" in vals:
                    self.controller_faults = {"torque_check_trips": int(vals["torque_check_trips"])}
                    if "torque_residual_peak_nm" in vals:  # how close a clean run came to a trip (threshold 0.5)
                        self.controller_faults["torque_residual_peak"] = float(vals["torque_residual_peak_nm"])
                if "sample_age_p99_ms" in vals:
                    self.sample_age_ms = (float(vals["sample_age_p50_ms"]), float(vals["sample_age_p99_ms"]))
            if st.name.endswith("/valve_driver"):
                vals = {kv.key: kv.value for kv in st.values}
                if "inner_latency_p99_ms" in vals:
                    self.inner_p99_ms = float(vals["inner_latency_p99_ms"])
                    self.inner_samples = int(vals.get("inner_latency_samples", 0))
                if "command_age_p99_ms" in vals:
                    self.command_age_ms = (float(vals["command_age_p50_ms"]), float(vals["command_age_p99_ms"]))
                # the pressure loop's fault checks (leak, stuck valve, pressure not following, reading
                # step): a fault-free run must end with none
                self.fault_reports = {k: int(vals[k]) for k in ("drift_detections", "plausibility_trips",
                                                                "reading_steps") if k in vals}
                if "reading_step_peak" in vals:  # how close a clean reading came to a step (1: one)
                    self.fault_reports["reading_step_peak"] = float(vals["reading_step_peak"])


def _stamp_ns(msg) -> int:
    from ..nodes._runtime import stamp_ns
    return stamp_ns(msg.header.stamp)


def _parameter_client(node, target_node: str):
    """The (cached) SetParameters client of another node."""
    from rcl_interfaces.srv import SetParameters
    clients = node.__dict__.setdefault("_param_clients", {})
    if target_node not in clients:
        clients[target_node] = node.create_client(SetParameters, f"{target_node}/set_parameters")
    return clients[target_node]


def _set_remote_parameter(node, target_node: str, name: str, value):
    """Set a parameter of another node through its set_parameters service (fire and forget; the
    service was found before the timed loop, so this never waits)."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    if not isinstance(value, str):
        value = float(value)  # the run-time parameters set here are doubles or strings
    return _parameter_client(node, target_node).call_async(
        SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))


def _check_parameter_sets(param_sets, executor, say, timeout: float = 3.0) -> list[dict]:
    """The scenario's parameter changes as the nodes answered them (waited for after the timed
    loop, so a slow answer never stalls it): each refusal or silence is said and returned."""
    deadline = time.monotonic() + timeout
    while any(not f.done() for *_, f in param_sets) and time.monotonic() < deadline:
        spin_once(executor, 0.01)
    refused = []
    for t, target, name, value, f in param_sets:
        result = f.result().results[0] if f.done() and f.result() is not None else None
        if result is None or not result.successful:
            why = "no answer" if result is None else result.reason
            refused.append({"t": round(t, 3), "node": target, "parameter": name, "value": value, "reason": why})
            say(f"[demo] WARNING: {target} did not take {name}={value} at t={t:.1f} s: {why}")
    return refused


def model_files(params_file) -> tuple[Path, Path]:
    """The (muscle, rig) files the simulated plant loads with ``params_file``: its ``/**`` section,
    then a ``…/simulated_plant`` section, else the node defaults. The metrics (stiffness, feasible
    range) and the angle-limit check must use the model the plant simulates, not config/'s files."""
    files = {"muscle_file": "muscle_mas20.yaml", "rig_file": "rig.yaml"}  # as nodes/_runtime.MODEL_PARAMS
    files.update({k: v for k, v in node_file_params(params_file, "simulated_plant").items() if k in files})
    return config_file(files["muscle_file"]), config_file(files["rig_file"])


def make_graph(args, params_file: Path, plant_file: Path | None):
    """The demo's NodeGraph (not started); ``plant_file`` reaches the simulated_plant node through a
    ``/**/simulated_plant`` section of the overlay, so also inside the composed_rig process."""
    from ..bringup import NodeGraph
    ns, out = args.namespace.rstrip("/"), Path(args.out)
    node_args = {"simulated_plant": {"plant_file": str(plant_file)}} if plant_file else None
    overlays = [config_file(f) for f in getattr(args, "overlay", [])]
    if args.config != "processes":
        return NodeGraph(params_file, namespace=ns, log_dir=out / "logs", bridge=False, node_args=node_args,
                         nodes=composed_nodes(process=config_process(args.config)),
                         overlay=composed_overlay("pam_demo", composed_cpu(0, [params_file, *overlays])),
                         overlays=overlays, lockstep=getattr(args, "lockstep", False))
    return NodeGraph(params_file, namespace=ns, log_dir=out / "logs", node_args=node_args,
                     overlays=overlays, lockstep=getattr(args, "lockstep", False))


def run(args) -> int:
    from ..model import Muscle, RotaryActuator, load_load, load_muscle, load_rig
    from ..scenario import ScenarioError, load_scenario
    from ..scenario.metrics import Traces, evaluate
    from ..scenario.plots import plot_all

    try:
        scenario = load_scenario(config_file(args.scenario))
    except ScenarioError as e:
        raise UsageError(f"scenario: {e}")
    try:
        params_file = config_file(args.params)
        if not params_file.is_file():
            raise FileNotFoundError(params_file)
    except FileNotFoundError as e:
        raise UsageError(f"parameter file not found: {e}")
    plant_file = plant_file_arg(args.plant_file)
    muscle_path, rig_path = model_files(params_file)
    actuator = RotaryActuator(Muscle(load_muscle(muscle_path)), load_rig(rig_path), load_load(rig_path))
    limit = math.degrees(actuator.rig.max_angle_rad)
    for i, seg in enumerate(scenario.segments):  # segment i is events[i]
        lo_hi = ([seg.angle_deg] if seg.sine is None else
                 [seg.sine.offset_deg - seg.sine.amplitude_deg, seg.sine.offset_deg + seg.sine.amplitude_deg])
        if any(a is not None and abs(a) > limit + 1e-9 for a in lo_hi):
            field = "angle_deg" if seg.sine is None else "sine"
            raise UsageError(f"scenario: events[{i}].{field}: beyond the rig's angle limit ±{limit:.1f}° "
                             f"({rig_path.name} max_angle_rad); the nodes would reject such a target")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "recording"
    if bag.exists():
        shutil.rmtree(bag)

    import rclpy
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Float64

    from ..bringup import GraphError
    from ..recording import TopicRecorder

    ns = args.namespace.rstrip("/")
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    say(f"[demo] scenario {config_file(args.scenario)}: {scenario.duration:.1f} s, {len(scenario.segments)} segments; "
        f"outputs in {out}/")
    if plant_file:
        say(f"[demo] plant file {plant_file}")
    graph = make_graph(args, params_file, plant_file)
    from ..nodes._runtime import network_defaults, set_stamp
    network_defaults()
    rclpy.init(args=["pam_demo"], **catch_signals())
    from rclpy.parameter import Parameter
    # in lockstep the scenario runs on the plant's /clock: its set-points follow simulated time
    node = rclpy.create_node("demo_driver", namespace=ns,
                             parameter_overrides=[Parameter("use_sim_time", value=bool(args.lockstep))])
    executor = EventsExecutor()
    executor.add_node(node)
    col = _Collector(actuator.rig.atmospheric_pressure_pa, args.lockstep)
    recorder = live = None
    try:
        layout = {"composed": "composed rig + 3 control processes",
                  "composed_arm": "every node in one process"}.get(args.config, "6 processes + CAN bridge")
        cpu = graph.overlay.get("cpu_affinity")
        say(f"[demo] starting the node graph ({layout}{f', the composed process on CPU {cpu[0]}' if cpu else ''}) ...")
        graph.start()
        recorder = TopicRecorder(node, None if args.no_bag else bag, prefixes=(ns,))
        if args.foxglove:
            from ..live import FoxgloveBridge
            live = FoxgloveBridge(recorder=recorder, port=args.foxglove_port)
            say(f"[demo] Foxglove: open a Foxglove WebSocket connection to {live.url}")
        recorder.on(f"{ns}/sim/joint_states", col.on_truth_js)
        recorder.on(f"{ns}/sim/muscle_1/pressure", col.on_p(1))
        recorder.on(f"{ns}/sim/muscle_2/pressure", col.on_p(2))
        recorder.on(f"{ns}/sim/valve_outputs", col.on_valves)
        recorder.on(f"{ns}/joint_states", col.on_js)
        recorder.on(f"{ns}/muscle_1/pressure_command", col.on_cmd)
        recorder.on("/diagnostics", col.on_diagnostics)
        recorder.on(f"{ns}/feedforward/set_point", col.on_set_point)
        # the target as a stamped joint_command: the controller shapes from the stamp (the scenario's
        # time), not from when the set-point reached it
        from sensor_msgs.msg import JointState
        pub_angle = node.create_publisher(JointState, "joint_command", 10)
        joint_command = JointState(name=["pam_joint"], position=[0.0])
        pub_k = node.create_publisher(Float64, "target_stiffness", 10)
        ack = None
        if args.lockstep:  # the plant waits for this driver's set-points too (lockstep.ack_slack)
            from std_msgs.msg import Header

            from ..nodes._runtime import END_OF_TIME_NS, LOCKSTEP_ACK_TOPIC
            ack, pub_ack = Header(frame_id="demo"), node.create_publisher(Header, LOCKSTEP_ACK_TOPIC, 10)

        # wait for measured and ground-truth data to flow
        deadline = time.monotonic() + args.ready_timeout
        need = [f"{ns}/sim/joint_states", f"{ns}/joint_states", f"{ns}/muscle_1/pressure_command"]
        while time.monotonic() < deadline:
            spin_once(executor, 0.05)
            graph.check_alive()
            if all(recorder.counts.get(t, 0) > 20 for t in need):
                break
        else:
            missing = [t for t in need if recorder.counts.get(t, 0) <= 20]
            said = "; ".join(f"{n}: {m}" for n, m in sorted(col.status.items())) or "no diagnostics either"
            raise GraphError(f"graph not ready after {args.ready_timeout:.0f} s: no data on {', '.join(missing)} "
                             f"(logs in {out / 'logs'}); the nodes say: {said}")
        # the recorder must not take the control loop's CPU on a small machine: this process and
        # the two slow set-point nodes yield to the loop (plant, sensors, controller, valves)
        # (in lockstep the demo's clock must keep up instead: its set-points follow simulated time)
        if not args.lockstep:
            os.nice(10)
        # the parameter services the scenario will call, found now: discovering one inside the
        # timed loop blocked it (and the recorder) for up to 2 s
        for target in ("stiffness_manager", "feedforward", "position_controller", "simulated_plant"):
            _parameter_client(node, target).wait_for_service(timeout_sec=5.0)
        say("[demo] graph up; running the scenario")

        if ack is not None:
            # lockstep: let the plant fall in step with this process's clock (its /clock backlog worked
            # off, the plant waiting on its acks) for 0.1 s of simulated time before the scenario starts
            # (an ack only when the clock moved: acks in a busy loop flooded the plant's executor,
            # which then published no samples, so the clock stood still and the flood went on)
            synced, start_ns, acked_ns, deadline = False, None, None, time.monotonic() + 10.0
            while not synced and time.monotonic() < deadline:
                spin_once(executor, 0.01)
                now_ns = node.get_clock().now().nanoseconds
                if now_ns != acked_ns:
                    acked_ns = now_ns
                    set_stamp(ack.stamp, now_ns)
                    pub_ack.publish(ack)
                start_ns = now_ns if start_ns is None else start_ns
                synced = now_ns - start_ns > 100_000_000
        first = scenario.segments[0]
        col.t0_ns = node.get_clock().now().nanoseconds
        steal = StealMeter()
        t0 = time.monotonic()
        wall_start = t0
        applied = set()
        next_pub = next_say = next_k = 0.0
        acked_ns = None
        last_k = None
        param_sets = []  # (t, node, name, value, future): each answer is checked after the run
        while True:
            now_ns = node.get_clock().now().nanoseconds
            t = col.rel(now_ns) if args.lockstep else time.monotonic() - t0
            if t >= scenario.duration:
                break
            seg = scenario.segment_at(t)
            if seg.t_start not in applied:
                applied.add(seg.t_start)
                if seg.method and (seg is first or seg.method != scenario.segment_at(seg.t_start - 1e-9).method):
                    param_sets.append((t, "stiffness_manager", "method", seg.method,
                                       _set_remote_parameter(node, "stiffness_manager", "method", seg.method)))
                if seg.payload_kg is not None:
                    # the payload on the arm, and told to the control nodes as a user would
                    for target in ("simulated_plant", "stiffness_manager", "feedforward", "position_controller"):
                        param_sets.append((t, target, "payload_kg", seg.payload_kg,
                                           _set_remote_parameter(node, target, "payload_kg", seg.payload_kg)))
            if t >= next_pub:
                next_pub = t + 0.01  # set-points at 100 Hz: the controller shapes between them
                joint_command.position[0] = math.radians(scenario.angle_deg(t))
                set_stamp(joint_command.header.stamp, now_ns)  # the time this target is for
                pub_angle.publish(joint_command)
                if seg.stiffness != last_k or t >= next_k:  # on change, else at 5 Hz (late joiners)
                    last_k, next_k = seg.stiffness, t + 0.2
                    pub_k.publish(Float64(data=float(seg.stiffness)))
            if t >= next_say:
                next_say = t + 0.5
                tgt = scenario.angle_deg(t)
                if col.angle:
                    ang = math.degrees(col.angle[-1][1])
                    now = f"angle {ang:+6.1f}°  error {ang - tgt:+5.2f}°"
                else:
                    now = "angle    -    error    -  "
                say(f"  t={t:5.1f}/{scenario.duration:.1f} s  {seg.kind:<9} target {tgt:+6.1f}°  {now}  "
                    f"K* {seg.stiffness:.1f} N·m/rad")
                graph.check_alive()
            if ack is not None and now_ns != acked_ns:  # set-points up to now are out
                acked_ns = now_ns
                set_stamp(ack.stamp, now_ns)
                pub_ack.publish(ack)
            spin_once(executor, 0.001)
        wall_s = time.monotonic() - wall_start
        if ack is not None:  # the driver's part is over: the plant no longer waits for it
            set_stamp(ack.stamp, END_OF_TIME_NS)
            pub_ack.publish(ack)
        # the ground truth up to the scenario's end may still be on its way (this process can lag
        # its clock: beside CPU hogs the last 0.6 s were missing from a lockstep run's record)
        deadline = time.monotonic() + 5.0
        while (not col.angle or col.angle[-1][0] < scenario.duration - 0.02) and time.monotonic() < deadline:
            spin_once(executor, 0.01)
        refused = _check_parameter_sets(param_sets, executor, say)
        if args.lockstep:
            say(f"[demo] lockstep: {scenario.duration:.1f} s simulated in {wall_s:.1f} s of wall time")
    except GraphError as e:
        print(f"[demo] error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("[demo] interrupted: the graph is stopped, nothing evaluated", file=sys.stderr)
        return 130
    finally:
        codes = graph.stop()
        if live is not None:
            live.close()
        if recorder is not None:
            recorder.close()
        close_ros(executor, [node])

    def arr(rows, n=2):
        return np.array(rows, float).reshape(-1, n)

    a, p1, p2, v = arr(col.angle), arr(col.p1), arr(col.p2), arr(col.valves)
    if len(a) < 10 or len(p1) < 10 or len(p2) < 10:
        print("[demo] error: too little ground truth was recorded (sim/ topics)", file=sys.stderr)
        return 1
    tr = Traces(t=a[:, 0], phi=a[:, 1], t_p=p1[:, 0], p1_gauge=p1[:, 1],
                p2_gauge=np.interp(p1[:, 0], p2[:, 0], p2[:, 1]), t_valves=v[:, 0], valves=v[:, 1].astype(int),
                t_cmd=np.array(col.cmd), latency_s=np.array(col.latency))
    metrics = evaluate(scenario, tr, actuator)
    # the ground truth as recorded, for one's own analysis (and to compare runs sample by sample)
    np.savez_compressed(out / "traces.npz", t=tr.t, phi_rad=tr.phi, t_p=tr.t_p, p1_gauge_pa=tr.p1_gauge,
                        p2_gauge_pa=tr.p2_gauge, t_valves=tr.t_valves, valves=tr.valves)
    metrics["exit_codes"] = codes
    metrics["parameters_refused"] = refused
    metrics["loop"]["host_cpu_steal_pct"] = steal.percent()  # hypervisor steal during the run: context
    metrics["lockstep"] = bool(args.lockstep)
    metrics["loop"]["wall_s"] = wall_s
    if args.lockstep:
        metrics["loop"]["lockstep"] = col.lockstep
    # the inner loop (pressure PDO on the bus → the driver's valve decision written), as the
    # valve driver measures it over its last 30 000 samples (≈ 60 s at 500 Hz)
    metrics["loop"]["inner_latency_p99_ms"] = col.inner_p99_ms
    # the outer loop (sensor sample on the bus → its pressure command taken by the valve driver),
    # as the driver measures it; latency_* stay the recorder's view, which counts this process's
    # own starvation too (the demo and its recorder run at nice 10)
    if col.command_age_ms is not None and all(math.isfinite(v) for v in col.command_age_ms):
        (metrics["loop"]["outer_latency_median_ms"], metrics["loop"]["outer_latency_p99_ms"]) = col.command_age_ms
    # of it, the sample's way to the controller (bus, sensor bridge, DDS); the rest is the controller's
    # own time and the command's way to the driver
    if col.sample_age_ms is not None and all(math.isfinite(v) for v in col.sample_age_ms):
        (metrics["loop"]["sample_age_median_ms"], metrics["loop"]["sample_age_p99_ms"]) = col.sample_age_ms
    # the simulated plant's valves acting late against their RPDOs' bus time (its process starved):
    # what a real I/O module does not do, and what the control then fights
    if col.plant_late_ms is not None and all(math.isfinite(v) for v in col.plant_late_ms):
        for k, v in zip(("median", "p99", "max"), col.plant_late_ms):
            metrics["loop"][f"plant_valve_late_{k}_ms"] = v
    metrics["safety"]["fault_reports"] = {**col.fault_reports, **col.controller_faults}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    sp = arr(col.setpoints, 3)
    figs = plot_all(scenario, tr, actuator, out / "plots",
                    set_points={"t": sp[:, 0], "p1": sp[:, 1], "p2": sp[:, 2]} if len(sp) else None)
    _print_summary(metrics, say)
    say(f"[demo] plots:     {', '.join(str(f) for f in figs)}")
    say(f"[demo] metrics:   {out / 'metrics.json'} (traces: {out / 'traces.npz'})")
    if not args.no_bag:
        say(f"[demo] recording: {bag} (rosbag2, MCAP storage: ros2 bag info / Foxglove / PlotJuggler)")
    if args.json:
        print(json.dumps(metrics))
    return 0


def _fmt(v, spec=".2f"):
    return "-" if v is None else format(v, spec)


def _print_summary(m, say):
    say("")
    say(f"{'segment':<10}{'t_start':>8}{'settle s':>10}{'overshoot%':>11}{'ss err°':>9}{'ss max°':>9}"
        f"{'cycle pp°':>10}{'rms°':>7}{'K err%':>8}{'drift°':>8}  feasible")
    for i, s in enumerate(m["segments"]):
        kind = "hold" if i == 0 and s["kind"] == "step" else s["kind"]  # the first target: no step to it
        say(f"{kind:<10}{s['t_start']:>8.1f}{_fmt(s.get('settling_s')):>10}{_fmt(s.get('overshoot_pct'), '.1f'):>11}"
            f"{_fmt(s.get('ss_error_deg')):>9}{_fmt(s.get('ss_error_max_deg')):>9}"
            f"{_fmt(s.get('limit_cycle_pp_deg')):>10}{_fmt(s.get('rms_error_deg')):>7}"
            f"{_fmt(s.get('stiffness_error_pct'), '.1f'):>8}{_fmt(s.get('angle_drift_deg')):>8}  {s['feasible']}")
    say("(settle s = settling_s into ±0.5°, cycle pp = limit_cycle_pp_deg, K err = stiffness_error_pct, "
        "drift = angle_drift_deg; names as in metrics.json)")
    g = m["goals"]
    missed = ", ".join(f"{t:g} s" for t in g["steps_missed_at_s"])
    say(f"goals (steps into ±0.5° within 0.5 s, overshoot ≤ max(3 %, 0.3°); sine ≤ 0.5° RMS): steps "
        f"{g['steps_met']} of {g['steps']}{f' (missed: {missed})' if missed else ''}, "
        f"sines {g['sines_met']} of {g['sines']}")
    lp, sf = m["loop"], m["safety"]
    say(f"loop: {_fmt(lp.get('rate_hz'), '.0f')} Hz, period p99 error {_fmt(lp.get('period_p99_error_ms'))} ms, "
        f"latency p99: inner (pressure PDO → valves) {_fmt(lp.get('inner_latency_p99_ms'))} ms, "
        f"outer (sample on the bus → its pressure command at the driver) {_fmt(lp.get('outer_latency_p99_ms'))} ms "
        f"(the sample at the controller {_fmt(lp.get('sample_age_p99_ms'))} ms), "
        f"CPU stolen by the host {_fmt(lp.get('host_cpu_steal_pct'), '.0f')} %")
    opens = ", ".join(f"{k} {v:.1f}" for k, v in sf["valve_openings_per_s"].items())
    say(f"safety: inlet+outlet overlaps {sf['inlet_outlet_overlaps']}, max pressure {sf['max_pressure_kpa']:.0f} kPa, "
        f"valve openings/s: {opens}")
