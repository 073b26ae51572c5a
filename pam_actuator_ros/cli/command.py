"""`pam-actuator command`: command a running graph without the `ros2` CLI (the venv has none).

--angle DEG and --stiffness N·m/rad are published on target_angle / target_stiffness once a
subscriber has matched; --method NAME sets stiffness_manager's `method` and --payload KG sets
`payload_kg` on every node that reads it, through their set_parameters services (a refused value
is reported with the node's reason); --watch prints the measured state (joint_states, the muscle
pressures, the valve state) at 2 Hz until Ctrl-C.
"""
from __future__ import annotations

import math
import time

from ..nodes.signals import catch_signals, close_ros, spin_once
from .main import UsageError

PAYLOAD_NODES = ("simulated_plant", "stiffness_manager", "feedforward", "position_controller")


def add_arguments(p):
    p.add_argument("--angle", type=float, metavar="DEG", help="target angle [°] (published in rad)")
    p.add_argument("--stiffness", type=float, metavar="NM_PER_RAD", help="target joint stiffness [N·m/rad]")
    p.add_argument("--method", choices=("stiffness", "antagonistic", "passive_spring", "stiff"),
                   help="stiffness_manager's method")
    p.add_argument("--payload", type=float, metavar="KG",
                   help="payload_kg on the simulated plant (if any) and the control nodes")
    p.add_argument("--namespace", default="/pam")
    p.add_argument("--watch", action="store_true", help="print the measured state at 2 Hz until Ctrl-C")
    p.add_argument("--timeout", type=float, default=10.0, help="wait this long for subscribers and services [s]")


def _publish_when_matched(node, executor, msg_type, topic, value, timeout) -> None:
    pub = node.create_publisher(msg_type, topic, 10)
    deadline = time.monotonic() + timeout
    while pub.get_subscription_count() == 0:
        if time.monotonic() > deadline:
            raise UsageError(f"no node subscribes to {node.get_namespace()}/{topic} (is the graph running?)")
        spin_once(executor, 0.05)
    pub.publish(msg_type(data=value))
    end = time.monotonic() + 0.2  # let it go out before the process ends
    while time.monotonic() < end:
        spin_once(executor, 0.02)


def _set_parameter(node, executor, target, name, value, timeout) -> str:
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    cli = node.create_client(SetParameters, f"{target}/set_parameters")
    deadline = time.monotonic() + timeout
    while not cli.service_is_ready():
        if time.monotonic() > deadline:
            return f"{target}: not running (no set_parameters service)"
        spin_once(executor, 0.05)
    fut = cli.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
    while not fut.done():
        if time.monotonic() > deadline:
            return f"{target}: no answer"
        spin_once(executor, 0.05)
    res = fut.result().results[0]
    return f"{target}: {name} = {value}" if res.successful else f"{target}: {name} refused: {res.reason}"


def run(args) -> int:
    if not any(v is not None for v in (args.angle, args.stiffness, args.method, args.payload)) and not args.watch:
        raise UsageError("nothing to do: give --angle, --stiffness, --method, --payload or --watch")
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Float64

    from ..nodes._runtime import network_defaults
    network_defaults()
    rclpy.init(**catch_signals())
    node = rclpy.create_node("pam_command", namespace=args.namespace)
    executor = EventsExecutor()
    executor.add_node(node)
    failed = False
    try:
        if args.method is not None:
            line = _set_parameter(node, executor, "stiffness_manager", "method", args.method, args.timeout)
            print(line)
            failed |= "refused" in line or "not running" in line
        if args.payload is not None:
            for target in PAYLOAD_NODES:
                line = _set_parameter(node, executor, target, "payload_kg", float(args.payload),
                                      args.timeout if target != "simulated_plant" else 2.0)
                print(line)
                failed |= "refused" in line
        if args.stiffness is not None:
            _publish_when_matched(node, executor, Float64, "target_stiffness", float(args.stiffness), args.timeout)
            print(f"target_stiffness {args.stiffness:g} N·m/rad published")
        if args.angle is not None:
            _publish_when_matched(node, executor, Float64, "target_angle", math.radians(args.angle), args.timeout)
            print(f"target_angle {args.angle:g}° published")
        if args.watch:
            _watch(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):  # Ctrl-C or SIGTERM
        pass
    finally:
        close_ros(executor, [node])
    return 1 if failed else 0


def _watch(node, executor):
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import UInt8

    from ..bus.codec import ATMOSPHERIC_PA
    state = {"phi": None, "p1": None, "p2": None, "valves": None}
    node.create_subscription(JointState, "joint_states",
                             lambda m: state.update(phi=m.position[0] if m.position else None), 10)
    node.create_subscription(FluidPressure, "muscle_1/pressure", lambda m: state.update(p1=m.fluid_pressure), 10)
    node.create_subscription(FluidPressure, "muscle_2/pressure", lambda m: state.update(p2=m.fluid_pressure), 10)
    node.create_subscription(UInt8, "valves/state", lambda m: state.update(valves=m.data), 10)
    while True:
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            spin_once(executor, 0.05)
        phi = "-" if state["phi"] is None else f"{math.degrees(state['phi']):+7.2f}°"
        p = ["-" if v is None else f"{(v - ATMOSPHERIC_PA) / 1e3:6.1f}" for v in (state["p1"], state["p2"])]
        v = "-" if state["valves"] is None else f"0x{state['valves']:02X}"
        print(f"angle {phi}  p1 {p[0]} kPa  p2 {p[1]} kPa (gauge)  valves {v}", flush=True)
