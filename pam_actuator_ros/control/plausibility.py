"""Pressure plausibility: does a muscle's measured pressure follow its valves?

A transducer that reads atmospheric (signal lost), a lost supply (an open inlet drains) or a
valve stuck open all show as a muscle whose inlet (outlet) has been commanded open for a long
time in total without the measured pressure rising (falling). Without this check the regulator
keeps the valve open on the false reading. A tripped muscle's valves are closed (it is no longer
driven) until ``retry`` seconds later, when the check is re-armed and the muscle driven again.

Near the ends of the physically possible range the pressure cannot follow (filling close to the
supply ≈ p_max, exhausting close to atmospheric), so there the accumulation is off (``margin``).
Pure: time is an argument, pressures are gauge Pa.
"""
from __future__ import annotations


class _Muscle:
    def __init__(self):
        self.reset()

    def reset(self):
        self.open_time = [0.0, 0.0]  # [fill, exhaust] open time since the pressure last followed
        self.ref = [None, None]  # lowest (fill) / highest (exhaust) pressure since then
        self.tripped_at = None
        self.reason = ""


class PressurePlausibility:
    """``timeout``: open time without following [s] (0: off); ``min_change``: rise/fall that
    counts as following [Pa]; ``margin``: distance to p_max / atmospheric inside which the
    direction is not checked [Pa]; ``retry``: re-arm delay [s] (0: latched until reset()). The tuned
    values live in control/params.py's REGULATOR_PARAMS (``from_params``), not here."""

    def __init__(self, p_max: float, *, timeout: float, min_change: float, margin: float, retry: float):
        self.p_max, self.timeout, self.min_change, self.margin, self.retry = p_max, timeout, min_change, margin, retry
        self.m = [_Muscle(), _Muscle()]
        self.trips = 0
        self._t = None
        self._prev = (0, 0)

    @classmethod
    def from_params(cls, p_max: float, p: dict) -> "PressurePlausibility":
        """From a validated REGULATOR_PARAMS dict (the valve driver's parameters)."""
        return cls(p_max, timeout=p["plausibility.timeout"], min_change=p["plausibility.min_change"],
                   margin=p["plausibility.margin"], retry=p["plausibility.retry"])

    def reset(self, latched: bool = False):
        """Forget what the valves did; with ``latched`` a tripped muscle stays tripped (its retry
        runs on)."""
        for m in self.m:
            if not (latched and m.tripped_at is not None):
                m.reset()
        self._t = None
        self._prev = (0, 0)

    @property
    def faults(self) -> list[str]:
        """One message per tripped muscle."""
        return [m.reason for m in self.m if m.tripped_at is not None]

    def tripped(self, i: int) -> bool:
        return self.m[i].tripped_at is not None

    def update(self, t: float, actions: tuple[int, int], pressures: tuple[float, float]) -> tuple[int, int]:
        """``actions``: the regulators' +1 fill / 0 hold / -1 exhaust for this sample; returns them
        with a tripped muscle's set to 0. The previous sample's actions were open until ``t``."""
        dt = 0.0 if self._t is None else min(max(t - self._t, 0.0), 0.05)
        self._t = t
        out = list(actions)
        for i, m in enumerate(self.m):
            p = pressures[i]
            if m.tripped_at is not None:
                if self.retry > 0 and t - m.tripped_at >= self.retry:
                    m.reset()
                else:
                    out[i] = 0
                    continue
            if self.timeout <= 0:
                continue
            prev = self._prev[i]
            for k, sign in ((0, 1), (1, -1)):
                ref = m.ref[k]
                in_range = p < self.p_max - self.margin if sign > 0 else p > self.margin
                if not in_range:
                    m.open_time[k], m.ref[k] = 0.0, None
                    continue
                if ref is None:
                    m.ref[k] = ref = p
                if sign * (p - ref) > self.min_change:  # followed: start again from here
                    m.open_time[k], m.ref[k] = 0.0, p
                    continue
                m.ref[k] = min(ref, p) if sign > 0 else max(ref, p)
                if prev == sign:
                    m.open_time[k] += dt
                if m.open_time[k] > self.timeout:
                    what = "inlet open, pressure not rising" if sign > 0 else "outlet open, pressure not falling"
                    m.tripped_at = t
                    m.reason = f"pressure not following valves (muscle {i + 1}: {what})"
                    self.trips += 1
                    out[i] = 0
                    break
        self._prev = tuple(out)
        return tuple(out)
