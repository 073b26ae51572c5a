"""Simulated plant: valves, muscle pneumatics, pulley, arm and sensors (pure Python, no ROS).

What belongs here: the physics and sensor models behind the emulated CAN devices, and a fast
headless loop. Not here: CAN emulation (bus/), ROS (nodes/simulated_plant.py), control.
The API is documented in core.py's docstring; parameters in config/plant.yaml.
"""
from ..pneumatics import R_AIR, RHO0, T0, braid_volume, iso6358_mass_flow
from .core import Measurement, Plant, PlantFaults, PlantState, simulate
from .params import MechanicsParams, PlantParams, PneumaticParams, SensorParams, ValveParams, load_plant_params

__all__ = ["PlantParams", "ValveParams", "PneumaticParams", "MechanicsParams", "SensorParams",
           "load_plant_params", "Plant", "PlantState", "Measurement", "PlantFaults", "simulate",
           "iso6358_mass_flow", "braid_volume", "R_AIR", "RHO0", "T0"]
