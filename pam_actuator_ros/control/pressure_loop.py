"""The valve driver's pressure loop for both muscles: pressure set-points + each pressure sample
→ the four valve bits, in one call and with no ROS hop (the driver runs it in the CAN receive
callback of the pressure PDO).

Per muscle a ``PressureRegulator`` predicting from valve physics at the muscle's contraction
(from the latest encoder angle), plus the pressure plausibility check: a muscle whose pressure
does not follow its open valves (sensor dropout, lost supply, stuck valve) is no longer driven,
while over-pressure venting stays. Pure: time is an argument, pressures are gauge Pa.
"""
from __future__ import annotations

import math

from .params import chamber_model
from .plausibility import PressurePlausibility
from .valves import PressureRegulator, bits_of, safe_bits


class PressureLoop:
    """``actuator``: RotaryActuator (p_max, geometry); ``p``: REGULATOR_PARAMS values."""

    def __init__(self, actuator, p: dict):
        self.act = actuator
        self.p = dict(p)
        self.p_max = actuator.p_max
        model = chamber_model(p, actuator.rig.rest_length_m, actuator.rig.atmospheric_pressure_pa)
        self.regulators = [PressureRegulator.from_params(model, self.p_max, p) for _ in range(2)]
        self.plausibility = PressurePlausibility.from_params(self.p_max, p)
        self.set_points = None  # (p1, p2) gauge Pa, or None: hold (all closed)
        self.bits = 0

    def set_point(self, p1: float, p2: float):
        """New gauge set-points, clamped to 0…p_max."""
        self.set_points = (min(max(p1, 0.0), self.p_max), min(max(p2, 0.0), self.p_max))

    def reset(self):
        """All closed, no set-point: the next set-point starts from the measured pressures."""
        for r in self.regulators:
            r.reset()
        self.plausibility.reset()
        self.set_points = None
        self.bits = 0

    def update(self, t: float, p1: float, p2: float, phi: float, age: float | None = None) -> int:
        """Valve bits for a pressure sample arriving at ``t``, taken ``age`` seconds earlier."""
        if self.set_points is None or not (math.isfinite(p1) and math.isfinite(p2)):
            self.bits = 0
            return 0
        k1, k2 = self.act.contractions(phi if math.isfinite(phi) else 0.0)
        a1 = self.regulators[0].update(t, self.set_points[0], p1, float(k1), age)
        a2 = self.regulators[1].update(t, self.set_points[1], p2, float(k2), age)
        c1, c2 = self.plausibility.update(t, (a1, a2), (p1, p2))
        limit = self.p["pressure_limit"]
        for i, (a, c, p) in enumerate(((a1, c1, p1), (a2, c2, p2))):
            if c != a and p <= limit:
                self.regulators[i].reset()
        a1 = a1 if p1 > limit else c1
        a2 = a2 if p2 > limit else c2
        self.bits = safe_bits(bits_of(a1, a2))
        return self.bits

    @property
    def flow_corrections(self) -> list[tuple[float, float]]:
        """Learnt (fill, exhaust) flow corrections per muscle."""
        return [(r.scale[1], r.scale[-1]) for r in self.regulators]

    @property
    def valve_openings(self) -> tuple[int, int]:
        return tuple(r.openings for r in self.regulators)
