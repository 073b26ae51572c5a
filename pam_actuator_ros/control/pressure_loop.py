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

from .drift import AirBalance, ClosedValveDrift, DriftCheck
from .params import chamber_model
from .plausibility import PressurePlausibility
from .reading import ReadingSteps
from .valves import M1_IN, M1_OUT, M2_IN, M2_OUT, PressureRegulator, actions_of, bits_of, safe_bits


def _open(bits: int) -> tuple[int, int]:
    """Per muscle: 1 if any of its valves is among ``bits`` (ClosedValveDrift counts only closed time)."""
    return int(bool(bits & (M1_IN | M1_OUT))), int(bool(bits & (M2_IN | M2_OUT)))


class PressureLoop:
    """``actuator``: RotaryActuator (p_max, geometry); ``p``: REGULATOR_PARAMS values."""

    def __init__(self, actuator, p: dict):
        self.act = actuator
        self.p = dict(p)
        self.p_max = actuator.p_max
        model = chamber_model(p, actuator.rig.rest_length_m, actuator.rig.atmospheric_pressure_pa)
        self.regulators = [PressureRegulator.from_params(model, self.p_max, p) for _ in range(2)]
        self.plausibility = PressurePlausibility.from_params(self.p_max, p)
        self.drift = DriftCheck(ClosedValveDrift(model, settle=p["drift.settle"], window=p["drift.window"],
                                                 chunk=p["drift.chunk"], z=p["drift.z"]),
                                AirBalance(model, window=p["drift.window"]),
                                leak_warn=p["drift.leak_warn"], leak_error=p["drift.leak_error"],
                                rise_error=p["drift.rise_error"], retry=p["plausibility.retry"])
        self.reading = ReadingSteps(model, step=p["sensor.step"], retry=p["plausibility.retry"])
        self.set_points = None  # (p1, p2) gauge Pa, or None: hold (all closed)
        self.bits = 0  # the loop's last decision
        self.written = 0  # the valves as written (the driver may close or vent what the loop decided)
        self._opened = 0  # every valve bit written since the last sample

    def set_point(self, p1: float, p2: float):
        """New gauge set-points, clamped to 0…p_max."""
        self.set_points = (min(max(p1, 0.0), self.p_max), min(max(p2, 0.0), self.p_max))

    def reset(self, rearm: bool = False):
        """All closed, no set-point: the next set-point starts from the measured pressures. What
        the checks learnt of the valves and pressures stays (a stuck valve, a leak, a suspected
        reading are the hardware's state, not the loop's: a command timeout must neither clear a
        fault that closed valves nor restart the drift check's window, which on a loaded host,
        with timeouts every few seconds, never filled) unless ``rearm`` (the operator's
        configure, or a simulated plant moved to a new state)."""
        if rearm:
            self.reading.reset()
            self.drift.reset()
            self.written = self._opened = 0
        for r in self.regulators:
            r.reset()
        self.plausibility.reset(latched=not rearm)
        self.set_points = None
        self.bits = 0  # the decision; what was written stays until the driver writes again (wrote)

    def wrote(self, t: float, bits: int):
        """The valves as written at ``t``: the loop's decisions are taken as written when made;
        the driver reports what else it writes (its watchdog closing on stalled samples, venting,
        a timeout), so the air balance judges the valves that were in force."""
        self.written = bits
        self._opened |= bits
        self.drift.wrote(t, actions_of(bits))

    def observe(self, t: float, p1: float, p2: float, phi: float, taken: float | None = None) -> tuple[float, float]:
        """Every pressure sample, driven or not: the reading-step check, on ``taken``, when the
        sample was taken (default ``t``; samples that arrive bunched are no fast change). Returns
        the muscles' contractions at ``phi``."""
        k1, k2 = self.act.contractions(self._within_stroke(phi))
        kappas = (float(k1), float(k2))
        stepped = self.reading.update(t if taken is None else taken, (p1, p2), kappas)
        for i in (0, 1):
            if stepped[i]:
                self.drift.forget(i)
        return kappas

    def _within_stroke(self, phi: float) -> float:
        """The angle as the arm can have it: within its end stops (±rig.stroke_angle_rad, where each
        muscle's contraction stays within 0 … max_contraction); 0 when unknown. Beyond them the
        braid volume model goes negative and the checks' polytropic ratio complex."""
        if not math.isfinite(phi):
            return 0.0
        stroke = self.act.rig.stroke_angle_rad
        return min(max(phi, -stroke), stroke)

    def update(self, t: float, p1: float, p2: float, phi: float, age: float | None = None,
               taken: float | None = None, decided: tuple[int, int] | None = None) -> int:
        """Valve bits for a pressure sample arriving at ``t``, ``age`` seconds old as the regulator
        predicts it (typical or measured, bounded), ``taken`` when it was taken (default
        ``t - age``). ``decided``: the regulators' actions given instead of computed (a fault
        trace's replay judges the decisions recorded, through the same checks as here)."""
        k1, k2 = self.observe(t, p1, p2, phi, taken if taken is not None else t - (age or 0.0))
        if self.set_points is None or not (math.isfinite(p1) and math.isfinite(p2)):
            self.bits = 0
            self.wrote(t, 0)
            return 0
        # what the valves did until this sample, judged against what the pressures did
        opened, self._opened = self._opened | self.written, 0
        shut = self.drift.update(t, _open(opened), (p1, p2), (k1, k2))
        shut = (shut[0] or self.reading.suspected(0), shut[1] or self.reading.suspected(1))
        if decided is None:
            a1 = self.regulators[0].update(t, self.set_points[0], p1, k1, age)
            a2 = self.regulators[1].update(t, self.set_points[1], p2, k2, age)
        else:
            a1, a2 = decided
        # the plausibility judges what goes out: a muscle the other checks keep closed is not "open"
        c1, c2 = self.plausibility.update(t, (0 if shut[0] else a1, 0 if shut[1] else a2), (p1, p2))
        limit = self.p["pressure_limit"]
        for i, (a, c, p) in enumerate(((a1, c1, p1), (a2, c2, p2))):
            if c != a and p <= limit:
                self.regulators[i].reset()
        a1 = a1 if p1 > limit else c1
        a2 = a2 if p2 > limit else c2
        self.bits = safe_bits(bits_of(a1, a2))
        self.wrote(t, self.bits)
        return self.bits

    @property
    def fault_counts(self) -> tuple[int, int, int]:
        """(drift detections, plausibility trips, reading steps), each counted since start: a
        change says a check fired (the driver logs it and writes its fault trace)."""
        return self.drift.detections, self.plausibility.trips, self.reading.detections

    @property
    def faults(self) -> list[tuple[str, str]]:
        """(level, message) of every fault the loop sees now: reading steps and plausibility trips
        (ERROR), closed-valve drift (leak WARN, large leak / stuck inlet ERROR)."""
        return ([("ERROR", m) for m in self.reading.faults]
                 + [("ERROR", m + ": its valves closed") for m in self.plausibility.faults]
                + [v for v in self.drift.verdict if v is not None])

    @property
    def flow_corrections(self) -> list[tuple[float, float]]:
        """Learnt (fill, exhaust) flow corrections per muscle."""
        return [(r.scale[1], r.scale[-1]) for r in self.regulators]

    @property
    def valve_openings(self) -> tuple[int, int]:
        return tuple(r.openings for r in self.regulators)
