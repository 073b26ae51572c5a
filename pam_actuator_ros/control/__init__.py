"""Control laws of the actuator: stiffness methods, feed-forward, set-point shaping, PID, the pressure
regulator (run by the valve driver).

Pure Python/numpy, no rclpy, no clocks: every law takes the time as an argument so it runs the
same in a node, in the headless closed-loop runner (closed_loop.py) and in unit tests.
Pressures are GAUGE Pa here; the nodes convert to/from the absolute Pa carried on topics.
"""
from .controller import Controller
from .feedforward import FeedForward, FeedForwardResult
from .params import CONTROLLER_PARAMS, FEEDFORWARD_PARAMS, LOAD_PARAMS, STIFFNESS_PARAMS
from .pid import PID
from .shaping import SetPointShaper, min_jerk
from .stiffness import METHODS, StiffnessCommand, StiffnessManager
from .valves import M1_IN, M1_OUT, M2_IN, M2_OUT, PressureRegulator, bits_of, safe_bits

__all__ = ["METHODS", "StiffnessCommand", "StiffnessManager", "FeedForward", "FeedForwardResult",
           "SetPointShaper", "min_jerk", "PID", "PressureRegulator", "bits_of",
           "safe_bits", "M1_IN", "M1_OUT", "M2_IN", "M2_OUT", "Controller", "CONTROLLER_PARAMS",
           "FEEDFORWARD_PARAMS", "STIFFNESS_PARAMS", "LOAD_PARAMS"]
