"""`pam-actuator bringup`: start the node graph and keep it running until Ctrl-C / SIGTERM.

--sim: the six nodes against the simulated plant (config/sim.yaml), plus the CAN bridge.
--hardware: the five rig nodes on SocketCAN (config/hardware.yaml), no simulated plant.
--composed [rig|arm]: rig (the default): the hardware-facing nodes and the plant in one process on
an in-process bus, the control nodes in three more; arm: every node of an arm in one process. Each
composed process is bound to a CPU of its own (cpu_affinity) unless the params set it.
--actuators N: N actuators side by side, namespaces /pam/arm_1 … /pam/arm_N, distinct node-IDs.
--lockstep: the plant steps with the controllers on a simulated clock (/clock; with several arms,
composed only, /pam/arm_K/clock each).
--plant-file FILE: the simulated plant's parameter file (--sim only), e.g. plants/plant_slow_valves.yaml.
--respawn [--respawn-delay S]: a node that exits is started again (launch_ros' respawn), by a spare
process kept ready for it (its imports made, in the DDS domain as <node>_spare); without it
any exit stops the graph: a rig half running is worse than one stopped, and the valve driver and
the I/O module close the valves meanwhile either way.
--hang-timeout S (default 10): a node process that runs but none of whose nodes has been in the
ROS graph for S s is hung (a Fast DDS participant can deadlock: bringup/hang.py): with --respawn
its threads' native stacks go to its log and it is killed, hence started again; without, it is
reported. 0: not watched.
The managed nodes (valve_driver, sensor_bridge) start with autostart off; bringup configures
them, then activates them, through their `~/change_state` services. Shutdown deactivates the valve
drivers first (all valves closed, devices PRE-OPERATIONAL), then stops the processes in the safe
order; exit code 0.
"""
from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

from ..paths import config_file
from .main import UsageError

IO_NODE_ID, ENCODER_NODE_ID, MASTER_NODE_ID = 0x10, 0x20, 0x01
HANG_TIMEOUT_S = 10.0  # --hang-timeout's default


def add_arguments(p):
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--sim", action="store_true", help="against the simulated plant (config/sim.yaml)")
    mode.add_argument("--hardware", action="store_true", help="against the rig (config/hardware.yaml, SocketCAN)")
    p.add_argument("--composed", nargs="?", const="rig", choices=("rig", "arm"), default=None,
                   help="rig: plant + valve_driver + sensor_bridge in one process (low-CPU configuration); "
                        "arm: every node of an arm in one process (lowest CPU); each bound to a CPU; --sim only")
    p.add_argument("--params", default=None, help="parameter file (default: sim.yaml or hardware.yaml)")
    p.add_argument("--overlay", action="append", default=[], metavar="FILE",
                   help="parameter file loaded after --params (repeatable), e.g. the output of `identify --out`")
    p.add_argument("--plant-file", default=None,
                   help="plant parameter file for the simulated plant (a path, or a name in config/, e.g. "
                        "plants/plant_slow_valves.yaml; --sim only; default: the params file's plant_file)")
    p.add_argument("--lockstep", action="store_true",
                   help="--sim only: the plant steps in lockstep with the controllers on a simulated /clock "
                        "(every node with use_sim_time); several actuators need --composed, each arm on its "
                        "own bus and clock (/pam/arm_K/clock)")
    p.add_argument("--actuators", type=int, default=1, help="number of actuators side by side (namespaces /pam/arm_K)")
    p.add_argument("--log-dir", default="out/bringup/logs", help="one log file per node")
    p.add_argument("--foxglove", action="store_true",
                   help="serve the topics to Foxglove Studio (ws://127.0.0.1:PORT, foxglove-sdk)")
    p.add_argument("--foxglove-port", type=int, default=8765, help="port of the Foxglove server (0: any free port)")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds (default: run until Ctrl-C)")
    p.add_argument("--respawn", action="store_true",
                   help="start a node that exits again (launch_ros' respawn), with its parameters, from a spare "
                        "process kept ready for it; without it any exit stops the whole graph")
    p.add_argument("--hang-timeout", type=float, default=HANG_TIMEOUT_S, metavar="S",
                   help="a node process that runs but whose nodes have left the ROS graph for S s is hung: with "
                        "--respawn it is killed and started again, without it is reported (0: not watched)")
    p.add_argument("--respawn-delay", type=float, default=0.5, metavar="S",
                   help="with --respawn: seconds between a node's exit and its new start (launch_ros' respawn_delay)")


def plant_file_arg(name: str | None) -> Path | None:
    """``--plant-file``: None, or the resolved, validated file as an absolute path (the nodes may
    resolve a relative one elsewhere). A missing or bad file is one UsageError line, like --params,
    instead of a simulated_plant node dying in its log after the graph started."""
    if name is None:
        return None
    from ..params import ParamError
    from ..plant.params import load_plant_params
    path = config_file(name)
    if not path.is_file():
        raise UsageError(f"plant file not found: {path}")
    try:
        load_plant_params(path)
    except ParamError as e:
        raise UsageError(f"plant file {path}: {e}")
    return path.resolve()


def graphs_for(args, params_file: Path, plant_file: Path | None = None, managed: bool = False):
    """One NodeGraph per actuator; all share one CAN bus (and one bridge). ``plant_file`` goes to
    every simulated_plant node (a ``/**/simulated_plant`` overlay section: also inside composed_rig).
    ``managed``: the managed nodes wait for their transitions (LifecycleManager) instead of autostarting."""
    from ..bringup.graph import HARDWARE_NODES, NODE_ORDER, NodeGraph
    from ..nodes.registry import MANAGED_NODES
    nodes = NODE_ORDER if args.sim else HARDWARE_NODES
    if args.composed:
        nodes = composed_nodes(nodes, COMPOSED_PROCESS[args.composed])
    out = []
    for k in range(args.actuators):
        ns = "/pam" if args.actuators == 1 else f"/pam/arm_{k + 1}"
        ids = {"can.io_node_id": IO_NODE_ID + k, "can.encoder_node_id": ENCODER_NODE_ID + k}
        # each arm's master has its own heartbeat (0x700 + id): with one shared id, arm 2's heartbeat
        # would keep arm 1's I/O module alive after arm 1's valve driver died
        master = {"can.master_node_id": MASTER_NODE_ID + k}
        node_args = {"valve_driver": {**ids, **master}, "simulated_plant": {**ids, **master},
                     "sensor_bridge": ids} if k else {}
        if plant_file:
            node_args.setdefault("simulated_plant", {})["plant_file"] = str(plant_file)
        if managed:
            for n in MANAGED_NODES:
                node_args.setdefault(n, {})["autostart"] = False
        out.append(NodeGraph(params_file, namespace=ns, nodes=nodes, log_dir=args.log_dir, bridge=False,
                             node_args=node_args, overlays=[config_file(f) for f in getattr(args, "overlay", [])],
                             lockstep=getattr(args, "lockstep", False), spares=getattr(args, "respawn", False),
                             clock="/clock" if args.actuators == 1 else f"{ns}/clock"))
    return out


def composed_cpu(k: int, params_files) -> int | None:
    """The CPU arm ``k``'s (0-based) composed process is bound to (the valve driver's cpu_affinity):
    the CPUs this process may use, from the last one down, in turn; None (unbound) when a params
    file sets cpu_affinity itself. One interpreter lock holds such a process near one core, so
    binding it costs no parallelism, and bound it met the goals far more often: two arms 4 of 4
    soak cycles against 1 of 4, one arm 45 of 48 demo steps against 40 (docs/performance.md,
    "A CPU per arm")."""
    from ..bringup.graph import node_file_params
    if any(node_file_params(f, "valve_driver").get("cpu_affinity") for f in params_files):
        return None
    cpus = sorted(os.sched_getaffinity(0))
    return cpus[-1 - k % len(cpus)]


#: bringup's --composed choice -> the process that hosts the composed nodes
COMPOSED_PROCESS = {"rig": "composed_rig", "arm": "composed_arm"}
#: the graph configurations of demo and the benchmarks (--config) -> bringup's --composed
CONFIGS = {"composed": "rig", "composed_arm": "arm", "processes": None}


def config_process(config: str) -> str | None:
    """The composed process of a --config (composed: composed_rig, composed_arm: composed_arm), or None."""
    return COMPOSED_PROCESS.get(CONFIGS[config])


def composed_nodes(nodes=None, process: str = "composed_rig") -> tuple:
    """``nodes`` (default: the simulated graph's) with those that ``process`` hosts (composed_rig:
    valve_driver, sensor_bridge and the plant; composed_arm: all) replaced by it, in start order."""
    from ..bringup.graph import NODE_ORDER
    from ..nodes.registry import COMPOSED
    return (process,) + tuple(n for n in (nodes or NODE_ORDER) if n not in COMPOSED[process])


def composed_overlay(channel: str, cpu: int | None = None) -> dict:
    """Parameters of a composed process: its own in-process virtual bus ``channel``, the emulated
    devices' threads at SCHED_FIFO (the GIL bounds them there; realtime.py), and bound to ``cpu``
    (composed_cpu) unless None."""
    from ..realtime import COMPOSED_DEVICE_PRIORITY
    out = {"can.interface": "virtual", "can.channel": channel, "device_thread_priority": COMPOSED_DEVICE_PRIORITY}
    return out if cpu is None else {**out, "cpu_affinity": [cpu]}


def connect_bus(graphs, params_file: Path, composed: bool):
    """Put the graphs on their bus: one python-can-remote bridge for all of them when the params
    file says ``remote`` (returned, to be stopped with stop_bridge), or each composed process on
    its own in-process virtual bus (None)."""
    from ..bringup.graph import read_bus_settings
    if composed:
        for k, g in enumerate(graphs):
            g.overlay.update(composed_overlay(f"pam_virtual{g.namespace.replace('/', '_')}",
                                              composed_cpu(k, [params_file, *g.overlays])))
        return None
    if read_bus_settings(params_file).get("can.interface") != "remote":
        return None
    from ..bus.bridge import start_bridge
    bridge, channel = start_bridge()
    for g in graphs:
        g.overlay["can.channel"] = channel
    return bridge


def run(args) -> int:
    if args.actuators < 1:
        raise UsageError("--actuators must be >= 1")
    if args.composed and not args.sim:
        raise UsageError("--composed needs --sim (the composed process hosts the simulated plant)")
    if args.plant_file and not args.sim:
        raise UsageError("--plant-file needs --sim (the hardware has no simulated plant)")
    hang_timeout = getattr(args, "hang_timeout", HANG_TIMEOUT_S)
    if hang_timeout < 0:
        raise UsageError("--hang-timeout must be >= 0 (0: not watched)")
    if getattr(args, "lockstep", False) and (not args.sim or (args.actuators > 1 and not args.composed)):
        # each arm's plant sends its simulated time in CANopen TIME frames: on one shared bus the
        # arms' frames would mix; composed, every arm has its own bus (and its own clock topic)
        raise UsageError("--lockstep needs --sim, and --composed for more than one actuator (one bus per arm)")
    params_file = config_file(args.params or ("sim.yaml" if args.sim else "hardware.yaml"))
    if not params_file.is_file():
        raise UsageError(f"parameter file not found: {params_file}")
    plant_file = plant_file_arg(args.plant_file)
    from ..bringup.graph import GraphError
    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    live = None
    graphs = graphs_for(args, params_file, plant_file, managed=True)
    bridge = None
    from ..bringup.lifecycle import LifecycleError, LifecycleManager
    manager = LifecycleManager()
    from ..bringup.hang import HangWatch
    watch = HangWatch(hang_timeout)
    try:
        bridge = connect_bus(graphs, params_file, args.composed)
        if bridge is not None:
            print(f"[bringup] CAN bridge (python-can-remote) at {graphs[0].overlay['can.channel']}", flush=True)
        for g in graphs:
            g.start()
            _watch_started(watch, g, g.nodes)
            cpu = g.overlay.get("cpu_affinity")
            bound = f", bound to CPU {cpu[0]}" if cpu else ""
            print(f"[bringup] {g.namespace}: started {', '.join(g.nodes)}{bound} (logs in {args.log_dir})", flush=True)
        for g in graphs:
            driven = _bring_up(manager, g, g.nodes)
            print(f"[bringup] {g.namespace}: {', '.join(driven)} configured and active (lifecycle)", flush=True)
        if args.foxglove:
            live = _start_live(args, graphs[0].env)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        reported: set = set()
        while not stop["now"] and (t_end is None or time.monotonic() < t_end):
            time.sleep(0.05 if args.respawn else 0.2)
            for g in graphs:
                _look_at_graph(watch, manager)  # just before judging: a lifecycle call may have taken 30 s
                _handle_hangs(watch, g, kill=args.respawn, reported=reported)
                if args.respawn:
                    started = g.respawn(args.respawn_delay, say=lambda line: print(line, flush=True))
                    _watch_started(watch, g, started)
                    driven = _bring_up(manager, g, started) if started else []
                    if driven:
                        print(f"[bringup] {g.namespace}: {', '.join(driven)} configured and active (lifecycle)",
                              flush=True)
                else:
                    g.check_alive()
    except (GraphError, LifecycleError) as e:
        print(f"[bringup] error: {e}", flush=True)
        return 1
    finally:
        print("[bringup] stopping: valves closed first, then the nodes", flush=True)
        for g in graphs:
            for why in manager.deactivate(g.namespace, _hosted(g.nodes)):
                print(f"[bringup] {why}: stopping its process closes the valves", flush=True)
        for g in graphs:
            codes = g.stop()
            bad = {n: c for n, c in codes.items() if c not in (0, None)}
            if bad:
                print(f"[bringup] {g.namespace}: non-zero exit codes {bad}", flush=True)
        if live is not None:
            _stop_live(live)
        if bridge is not None:
            from ..bus.bridge import stop_bridge
            stop_bridge(bridge)
        _close_last(manager)
    return 0


#: bringup's own participant can be the one Fast DDS deadlocked (bringup/hang.py); its close then never
#: returns (seen: bringup hung there for good, and the nodes it was still to stop ran on). So it is
#: closed after every process has stopped, and SIGALRM, whose default action ends the process, bounds it.
MANAGER_CLOSE_S = 10


def _close_last(manager):
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.alarm(MANAGER_CLOSE_S)
    manager.close()
    signal.alarm(0)


def _look_at_graph(watch, manager):
    """Tell ``watch`` which nodes bringup's discovery knows now."""
    if watch.timeout > 0:
        now = time.monotonic()
        for name in manager.nodes_in_graph():
            watch.seen(name, now)


def _watch_started(watch, graph, processes):
    ns = graph.namespace.rstrip("/")
    now = time.monotonic()
    for p in processes:
        watch.started((graph.namespace, p), [f"{ns}/{n}" for n in _hosted([p])], now)


def _handle_hangs(watch, graph, kill: bool, reported: set):
    """Processes of ``graph`` that run but have left the ROS graph (HangWatch): with ``kill``
    (--respawn) their native stacks go to their logs and they are killed, so that the respawn
    starts them again; otherwise each absence is reported once (``reported``: those said). A
    spare that left the graph (its placeholder node, <process>_spare) is replaced: taking over, it
    would build its node in a participant no one hears. A spare is watched under its pid."""
    from ..bringup.graph import native_stacks
    now, ns = time.monotonic(), graph.namespace.rstrip("/")
    spares = {(graph.namespace, name, pid): name for name, pid in graph.spare_pids().items()}
    for key, name in spares.items():
        if not watch.watching(key):  # a new spare: watched from its start
            watch.started(key, [f"{ns}/{name}_spare"], now, grace=math.inf)
    for key in watch.hung(now, spares):
        print(f"[bringup] {graph.namespace}: the spare of {key[1]} left the ROS graph {watch.unseen_for(key, now):.1f} "
              f"s ago: hung; its stacks go to its log, another spare follows", flush=True)
        native_stacks(key[2], why="a spare which had left the ROS graph", timeout=10.0)
        graph.replace_spare(key[1])
    alive = [(graph.namespace, n) for n, p in graph.procs.items() if p.poll() is None]
    hung = watch.hung(now, alive)
    reported.intersection_update(hung)  # one seen again may be reported again
    for key in hung:
        name, unseen = key[1], watch.unseen_for(key, now)
        if kill:
            print(f"[bringup] {graph.namespace}: node {name} runs but left the ROS graph {unseen:.1f} s ago: "
                  f"hung; its threads' stacks go to its log, then it is killed and started again", flush=True)
            native_stacks(graph.procs[name].pid, why="which had left the ROS graph", timeout=10.0)
            graph.kill_node(name)
        elif key not in reported:
            reported.add(key)
            print(f"[bringup] {graph.namespace}: node {name} runs but left the ROS graph {unseen:.1f} s ago: "
                  f"hung? (with --respawn it would be killed and started again)", flush=True)


def _hosted(processes) -> list[str]:
    """The node names the given processes host (composed_rig: three, composed_arm: all six)."""
    from ..nodes.registry import COMPOSED
    return [n for p in processes for n in COMPOSED.get(p, (p,))]


def _bring_up(manager, graph, processes) -> list[str]:
    """Configure and activate the managed nodes of ``processes`` (just started) of one graph."""
    return manager.bring_up(graph.namespace, _hosted(processes))


def _start_live(args, env):
    """The Foxglove bridge (pam_actuator_ros.live) as one more process, its output on ours."""
    import subprocess
    import sys

    from ..bringup.graph import child_setup
    return subprocess.Popen([sys.executable, "-m", "pam_actuator_ros.live", "--port", str(args.foxglove_port)],
                            env=env, start_new_session=True, preexec_fn=child_setup())


def _stop_live(proc):
    from ..bringup.graph import interrupt
    interrupt(proc)
