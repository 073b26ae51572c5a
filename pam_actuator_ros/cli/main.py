"""`pam-actuator <subcommand>`: demo, bringup, command, calibrate, identify, bench and more (SUBCOMMANDS).

Each subcommand lives in its own module with ``add_arguments(parser)`` and ``run(args) -> int``;
they are imported lazily so `pam-actuator calibrate` does not pay for rclpy.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from ..bringup.graph import ParamsFileError

SUBCOMMANDS = {
    "demo": "run the full node graph against the simulated plant, drive a scenario, report metrics",
    "calibrate": "fit the muscle model a1…a6 to a measured force map (CSV)",
    "characteristics": "plot the paper's characteristics (Fig. 3, 5, 6, 7) from the configured model",
    "bringup": "start the node graph (--sim or --hardware)",
    "identify": "measure the rig's valves, volumes and arm; write them as a parameter overlay",
    "bench": "benchmarks: model, can, plant, control, loop, soak, safety",
    "command": "command a running graph (angle, stiffness, method, payload) and watch it, without the ros2 CLI",
    "bag-info": "topics, counts and duration of a recording (rosbag2), without the ros2 CLI",
    "fault-trace": "judge the valve driver's record of a detection: replay it, its samples, its closed stretches",
}


class UsageError(Exception):
    """Bad input: printed as one line, exit code 2."""


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="pam-actuator", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    modules = {}
    argv = sys.argv[1:] if argv is None else argv
    for name, help_text in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        # only import the module being run (plus cheap argument definitions for --help)
        if argv and argv[0] == name:
            modules[name] = importlib.import_module(f"pam_actuator_ros.cli.{name.replace('-', '_')}")
            modules[name].add_arguments(p)
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args) or 0)
    except (UsageError, ParamsFileError) as e:
        print(f"pam-actuator {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
