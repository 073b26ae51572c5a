"""`pam-actuator bench [NAME] [--json]`: run one benchmark, or all (model, can, plant, control, loop);
soak, safety and graph_control only by name."""
from __future__ import annotations

import argparse
import importlib
import json

from ..benchmarks import NAMES

DEFAULT_ALL = ("model", "can", "plant", "control", "loop")  # soak, safety, graph_control take minutes: on request


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("name", nargs="?", choices=NAMES, help="benchmark to run (default: all but soak)")
    p.add_argument("--json", action="store_true", help="last stdout line: one JSON object")
    # options of the individual benchmarks; each module reads the ones it knows
    p.add_argument("--config", choices=("processes", "composed", "composed_arm"), default="processes",
                   help="loop, soak, safety, graph_control: graph configuration")
    p.add_argument("--rate", type=float, default=500.0, help="loop: control rate [Hz]")
    p.add_argument("--seconds", type=float, default=None, help="duration of timed benchmarks [s]")
    p.add_argument("--minutes", type=float, default=10.0, help="soak: duration [min]")
    p.add_argument("--actuators", type=int, default=1,
                   help="soak: arms, one graph each (as bringup: on one bus, or composed on one bus each)")
    p.add_argument("--lockstep", action="store_true",
                   help="soak: every arm's plant steps with its controllers on its own simulated clock, for "
                        "--minutes of simulated time (several arms: --config composed)")
    p.add_argument("--trials", type=int, default=20, help="safety: trials per case; graph_control: demo runs")


def _load(name):
    return importlib.import_module(f"pam_actuator_ros.benchmarks.{name}")


def run(args) -> int:
    names = [args.name] if args.name else list(DEFAULT_ALL)
    results = {}
    for n in names:
        try:
            mod = _load(n)
        except ModuleNotFoundError:
            results[n] = {"error": "not implemented yet"}
            continue
        results[n] = mod.run(args)
    print(f"{'benchmark':<14} {'metric':<28} value")
    for n, res in results.items():
        for k, v in res.items():
            print(f"{n:<14} {k:<28} {v:.6g}" if isinstance(v, float) else f"{n:<14} {k:<28} {v}")
    if args.json:
        print(json.dumps(results[names[0]] if len(names) == 1 else results))
    return 0
