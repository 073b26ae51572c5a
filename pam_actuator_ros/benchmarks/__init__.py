"""Benchmarks behind `pam-actuator bench NAME`: one module per benchmark.

Each module has ``add_arguments(parser)`` and ``run(args) -> dict``; the dict is printed as a
table and, with ``--json``, as the last stdout line. Benchmarks print numbers; they never assert.
"""
NAMES = ("model", "can", "plant", "control", "loop", "soak", "safety", "graph_control")
