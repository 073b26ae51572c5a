"""Static model of the actuator: muscle force F(p, κ), kinematics, torque, stiffness, inverse map.

Pure numpy, no ROS. SI at every API: gauge pressure in Pa, contraction as a fraction (0.25 =
25 %), angle in rad, torque in N·m, stiffness in N·m/rad. Only the coefficients a1…a6 keep the
paper's units (kPa, percent), as stored in the YAML muscle file.
"""
from .actuator import InverseResult, RotaryActuator
from .muscle import Muscle
from .params import LoadParams, MuscleParams, RigParams, load_load, load_muscle, load_rig

__all__ = ["MuscleParams", "RigParams", "LoadParams", "load_muscle", "load_rig", "load_load",
           "Muscle", "RotaryActuator", "InverseResult"]
