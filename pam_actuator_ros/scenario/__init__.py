"""Demo scenarios: the YAML format, the set-point trajectory it defines, and the metrics.

Pure Python (no ROS): `pam-actuator demo` feeds these set-points to the node graph, records the
plant's ground truth and hands the traces to ``metrics.evaluate``.
"""
from .scenario import METHODS, Scenario, ScenarioError, Segment, load_scenario, parse_scenario

__all__ = ["METHODS", "Scenario", "ScenarioError", "Segment", "load_scenario", "parse_scenario"]
