"""Simulated plant: valves, muscle pneumatics, pulley, arm and sensors (pure Python, no ROS).

What belongs here: the physics and sensor models behind the emulated CAN devices, and a fast
headless loop. Not here: CAN emulation (bus/), ROS (nodes/simulated_plant.py), control.
The API is documented in core.py's docstring; parameters in config/plant.yaml.
"""
from .params import (PlantParams, ValveParams, PneumaticParams, MechanicsParams, SensorParams,
                     load_plant_params)
from .core import Plant, PlantState, Measurement, PlantFaults, simulate
from ..pneumatics import iso6358_mass_flow, braid_volume, R_AIR, RHO0, T0

__all__ = ["PlantParams", "ValveParams", "PneumaticParams", "MechanicsParams", "SensorParams",
           "load_plant_params", "Plant", "PlantState", "Measurement", "PlantFaults", "simulate",
           "iso6358_mass_flow", "braid_volume", "R_AIR", "RHO0", "T0"]
