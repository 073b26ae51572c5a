"""The interface reference (docs/reference.md), generated from the code's own declarations.

`python -m pam_actuator_ros.docs --write docs/reference.md` rewrites the part of the file between
the reference markers; test/test_docs.py fails when it and the code disagree, and checks the topic
table against the publishers and subscriptions of the running graph.
"""
from __future__ import annotations

import argparse
import importlib
import re
import sys
from pathlib import Path

from .nodes.registry import NODES as NODE_CLASSES  # name -> "module:Class"

BEGIN = "<!-- BEGIN GENERATED REFERENCE (python -m pam_actuator_ros.docs --write docs/reference.md) -->"
END = "<!-- END GENERATED REFERENCE -->"


# (node, direction, relative topic, type, meaning); every node also publishes /diagnostics
TOPICS = [
    ("valve_driver", "sub", "muscle_1/pressure_command", "sensor_msgs/msg/FluidPressure",
     "pressure mode: muscle 1 set-point, absolute Pa (clamped to 0…p_max); stamp = the sensor sample it answers"),
    ("valve_driver", "sub", "muscle_2/pressure_command", "sensor_msgs/msg/FluidPressure",
     "pressure mode: muscle 2 set-point, absolute Pa"),
    ("valve_driver", "sub", "valves/command", "std_msgs/msg/UInt8",
     "direct mode: valve bits 0 m1 inlet, 1 m1 outlet, 2 m2 inlet, 3 m2 outlet; inlet+outlet of one muscle → "
     "both closed, rejected; refused (counted) in pressure mode"),
    ("valve_driver", "pub", "valves/state", "std_msgs/msg/UInt8", "outputs as last written to the bus (RPDO1)"),
    ("valve_driver", "pub", "valve_driver/transition_event", "lifecycle_msgs/msg/TransitionEvent",
     "managed node: each lifecycle transition (services `valve_driver/change_state`, `valve_driver/get_state`)"),
    ("sensor_bridge", "pub", "joint_states", "sensor_msgs/msg/JointState",
     "`pam_joint`: position [rad], velocity [rad/s], effort = model torque [N·m]; one per `decimation` encoder PDOs"),
    ("sensor_bridge", "pub", "muscle_1/pressure", "sensor_msgs/msg/FluidPressure",
     "absolute pressure [Pa], stamped on receive"),
    ("sensor_bridge", "pub", "muscle_2/pressure", "sensor_msgs/msg/FluidPressure",
     "absolute pressure [Pa], stamped on receive"),
    ("sensor_bridge", "pub", "sensor_bridge/transition_event", "lifecycle_msgs/msg/TransitionEvent",
     "managed node: each lifecycle transition (services `sensor_bridge/change_state`, `sensor_bridge/get_state`)"),
    ("stiffness_manager", "sub", "target_stiffness", "std_msgs/msg/Float64", "joint stiffness set-point [N·m/rad]"),
    ("stiffness_manager", "sub", "target_angle", "std_msgs/msg/Float64", "arm angle set-point [rad]"),
    ("stiffness_manager", "sub", "joint_command", "sensor_msgs/msg/JointState",
     "alternative angle set-point (position of `pam_joint`)"),
    ("stiffness_manager", "pub", "stiffness/command", "std_msgs/msg/Float64MultiArray",
     "internal: [method, mode, value, fixed_muscle, k_requested, k_min, k_max, clamped, k_expected]"),
    ("feedforward", "sub", "target_angle", "std_msgs/msg/Float64", "arm angle set-point [rad]"),
    ("feedforward", "sub", "joint_command", "sensor_msgs/msg/JointState", "alternative angle set-point"),
    ("feedforward", "sub", "stiffness/command", "std_msgs/msg/Float64MultiArray", "internal, from stiffness_manager"),
    ("feedforward", "pub", "feedforward/set_point", "std_msgs/msg/Float64MultiArray",
     "internal: [target_angle rad, p1 abs Pa, p2 abs Pa, passive_muscle, stiffness_expected, clamped]"),
    ("position_controller", "sub", "joint_states", "sensor_msgs/msg/JointState",
     "measured angle; the loop runs on each sample"),
    ("position_controller", "sub", "muscle_1/pressure", "sensor_msgs/msg/FluidPressure", "measured pressure"),
    ("position_controller", "sub", "muscle_2/pressure", "sensor_msgs/msg/FluidPressure", "measured pressure"),
    ("position_controller", "sub", "feedforward/set_point", "std_msgs/msg/Float64MultiArray",
     "internal, from feedforward"),
    ("position_controller", "sub", "valve_driver/transition_event", "lifecycle_msgs/msg/TransitionEvent",
     "data that ends because the valve driver (it starts and stops the devices) left 'active' is a normal stop "
     "(INFO, not ERROR)"),
    ("position_controller", "sub", "sensor_bridge/transition_event", "lifecycle_msgs/msg/TransitionEvent",
     "the same for the sensor bridge"),
    ("position_controller", "pub", "muscle_1/pressure_command", "sensor_msgs/msg/FluidPressure",
     "muscle 1 pressure set-point, absolute Pa, stamped with the joint_states sample it answers"),
    ("position_controller", "pub", "muscle_2/pressure_command", "sensor_msgs/msg/FluidPressure",
     "muscle 2 pressure set-point, absolute Pa"),
    ("simulated_plant", "pub", "sim/joint_states", "sensor_msgs/msg/JointState",
     "ground truth: angle, velocity, torque"),
    ("simulated_plant", "pub", "sim/muscle_1/pressure", "sensor_msgs/msg/FluidPressure", "ground truth, absolute Pa"),
    ("simulated_plant", "pub", "sim/muscle_2/pressure", "sensor_msgs/msg/FluidPressure", "ground truth, absolute Pa"),
    ("simulated_plant", "pub", "sim/valve_outputs", "std_msgs/msg/UInt8",
     "outputs the emulated I/O module really drives"),
]


def node_class(name: str):
    mod, cls = NODE_CLASSES[name].split(":")
    return getattr(importlib.import_module(mod), cls)


def reference_markdown() -> str:
    from .params import markdown_table
    out = [BEGIN, "", "## Topics (relative to the node's namespace, default `/pam`)", "",
           "| node | dir | topic | type | meaning |", "|---|---|---|---|---|"]
    for node, d, topic, typ, meaning in TOPICS:
        out.append(f"| {node} | {d} | `{topic}` | {typ.replace('/msg/', '/')} | {meaning} |")
    out.append("| every node | pub | `/diagnostics` | diagnostic_msgs/DiagnosticArray | 1 Hz: level, message, rates, "
               "counters, `rejected.<input>` counts |")
    out += ["", "## Parameters", ""]
    for name in NODE_CLASSES:
        cls = node_class(name)
        runtime = sorted(getattr(cls, "RUNTIME_PARAMS", ()))
        out += [f"### {name}", ""]
        if runtime:
            out += ["Changeable at run time: " + ", ".join(f"`{r}`" for r in runtime) + ".", ""]
        out += [markdown_table(cls.PARAMS), ""]
    out.append(END)
    return "\n".join(out)


def replace_section(text: str, section: str) -> str:
    pattern = re.compile(re.escape(BEGIN) + ".*?" + re.escape(END), re.S)
    if not pattern.search(text):
        raise ValueError("no generated-reference markers in the file")
    return pattern.sub(lambda m: section, text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", metavar="FILE", help="rewrite the reference section of this file (docs/reference.md)")
    a = ap.parse_args(argv)
    section = reference_markdown()
    if a.write:
        p = Path(a.write)
        p.write_text(replace_section(p.read_text(), section))
    else:
        print(section)
    return 0


if __name__ == "__main__":
    sys.exit(main())
