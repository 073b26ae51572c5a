"""Pneumatics that two sides use: ISO 6358 valve flow, the muscle's braid volume and the
polytropic pressure rate (pure functions, SI, no ROS).

The simulated plant integrates them with its true parameters; the valve driver's pressure
regulator predicts with its own estimates (``ChamberModel``, from its parameters or from
identification). Neither reads the other's parameter file.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

R_AIR = 287.05  # J/(kg·K)
RHO0 = 1.185  # kg/m³, ANR reference density (ISO 8778) used by ISO 6358 conductances
T0 = 293.15  # K


def iso6358_mass_flow(conductance: float, b: float, p_up: float, p_down: float, t_up: float = T0) -> float:
    """Mass flow [kg/s] from p_up to p_down (absolute Pa, p_up ≥ p_down) through conductance C."""
    if p_up <= 0.0:
        return 0.0
    x = p_down / p_up
    if x <= b:
        psi = 1.0
    elif x >= 1.0:
        return 0.0
    else:
        y = (x - b) / (1.0 - b)
        psi = math.sqrt(1.0 - y * y)
    return conductance * RHO0 * p_up * math.sqrt(T0 / t_up) * psi


def braid_volume(kappa, rest_volume_m3: float, braid_angle_rest_deg: float):
    """Muscle chamber volume [m³] at contraction κ (fraction), ideal braid, V(0) = rest volume."""
    beta2 = 1.0 / math.cos(math.radians(braid_angle_rest_deg)) ** 2
    u = 1.0 - np.asarray(kappa, dtype=float)
    return rest_volume_m3 * (beta2 - u * u) * u / (beta2 - 1.0)


@dataclass(frozen=True)
class ChamberModel:
    """One muscle with its two valves, as a pressure regulator sees it: dp/dt of an opening.

    Pressures gauge [Pa] at the API; the volume is the braid volume at κ plus the dead volume."""

    inlet_conductance_m3_s_pa: float = 0.4e-8
    outlet_conductance_m3_s_pa: float = 0.4e-8
    critical_pressure_ratio: float = 0.3
    supply_pressure_pa: float = 600e3
    atmospheric_pressure_pa: float = 101325.0
    polytropic_index: float = 1.2
    temperature_k: float = 293.15
    rest_volume_m3: float = 0.96e-4
    braid_angle_rest_deg: float = 30.0
    dead_volume_m3: float = 10e-6

    def volume(self, kappa: float) -> float:
        beta2 = 1.0 / math.cos(math.radians(self.braid_angle_rest_deg)) ** 2
        u = 1.0 - kappa
        return self.rest_volume_m3 * (beta2 - u * u) * u / (beta2 - 1.0) + self.dead_volume_m3

    def carried(self, p_gauge: float, v_then: float, v_now: float) -> float:
        """Gauge pressure of closed air that was at ``p_gauge`` in ``v_then``, now in ``v_now``
        (polytropic): how the checks remove the arm's motion from a pressure change."""
        atm = self.atmospheric_pressure_pa
        return (p_gauge + atm) * (v_then / v_now) ** self.polytropic_index - atm

    def rate(self, p_gauge: float, kappa: float, action: int) -> float:
        """dp/dt [Pa/s] with the inlet (action +1) or the outlet (-1) open; 0 for a hold."""
        if action == 0:
            return 0.0
        atm = self.atmospheric_pressure_pa
        p = p_gauge + atm
        if action > 0:
            q = iso6358_mass_flow(self.inlet_conductance_m3_s_pa, self.critical_pressure_ratio,
                                  self.supply_pressure_pa + atm, p, self.temperature_k)
        else:
            q = -iso6358_mass_flow(self.outlet_conductance_m3_s_pa, self.critical_pressure_ratio, p, atm,
                                   self.temperature_k)
        return self.polytropic_index * R_AIR * self.temperature_k * q / self.volume(kappa)

    def advance(self, p_gauge: float, kappa: float, action: int, dt: float, scale: float = 1.0,
                step: float = 0.0005) -> float:
        """Gauge pressure after ``dt`` seconds of ``action`` (explicit sub-steps, never past the
        port); ``scale`` multiplies the flow (a correction learnt on the rig)."""
        if action == 0 or dt <= 0.0:
            return p_gauge
        n = max(1, int(math.ceil(dt / step)))
        h = dt * scale / n
        p = p_gauge
        for _ in range(n):
            p += self.rate(p, kappa, action) * h
        return min(p, self.supply_pressure_pa) if action > 0 else max(p, 0.0)
