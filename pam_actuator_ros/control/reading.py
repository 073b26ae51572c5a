"""Pressure reading steps: a reading that jumps faster than any valve can move the air.

A muscle's air changes only through its valves (at most the model's wide-open rate) and with its
volume (arm motion: removed with the chamber model, polytropic). A reading that steps by more
than that plus ``step`` between two samples did not come from the air: the transducer's offset
changed (a bias arriving: a shifted reference, a connector) or its signal was lost. The real
pressure would also have moved the arm, which is why the loop may not regulate on it: the
muscle's valves stay closed until the reading steps back (the fault leaving as it came: a step
of the other sign), or for ``retry`` seconds (judged afresh, as the other checks: a false alarm
must not take a muscle out for good). Not "once the reading is back at what the closed air must
hold": a leak drains that air, and a biased reading falling with it crosses that pressure while
the bias is still there (a 150 kPa/s leak: cleared 0.11 s after a +30 kPa step). The bound
assumes a valve wide open whatever was commanded: a valve that closed late, one stuck open, or a
starved simulated plant that applied a closing late all move real air. Samples are compared by
when they were taken (a receive thread that stalled delivers them bunched); across a gap of more
than ``GAP_S`` nothing is judged (a dropped bus, a stalled stream). A step of 30 kPa is seen
while samples come at most about 2 ms apart. A bias that creeps in slower than the valves move
air, one that arrives within a gap, or one present before the first sample is not seen here.
Pure: time is an argument, pressures are gauge Pa.
"""
from __future__ import annotations

import math

from ..pneumatics import ChamberModel


class _Muscle:
    __slots__ = ("prev", "ref", "offset", "sign", "since")

    def __init__(self):
        self.prev: tuple[float, float, float] | None = None  # (t, p, volume) of the previous sample
        self.ref: tuple[float, float] | None = None  # (p, volume) last trusted, while suspected
        self.offset = 0.0  # reading minus the pressure the closed air must have, while suspected
        self.sign = 0.0  # the sign of the step that made it suspected: a step back is of the other
        self.since = 0.0  # when the suspicion began


class ReadingSteps:
    """``model``: the regulator's chamber model; ``step``: Pa a reading may step beyond what the
    valves and the motion explain before it is taken for a sensor fault; ``retry``: seconds a
    suspected muscle stays closed at most (0: until the reading steps back or reset())."""

    #: the plant's valves may flow this much more than the model's (the parameter sets 25 % off,
    #: a smaller dead volume): a bound, not an estimate
    FLOW_MARGIN = 1.5
    #: samples further apart than this are not compared (the air may have moved unseen)
    GAP_S = 0.2

    def __init__(self, model: ChamberModel, *, step: float, retry: float):
        self.model, self.step, self.retry = model, step, retry
        self.enabled = True  # off where the samples' times are not known (the valve driver decides)
        self.detections = 0  # since start
        self.peak = 0.0  # the largest |change| / bound a sample came to (≥ 1: a step): the margin left
        self.last: tuple[float, str] | None = None
        self.reset()

    def reset(self):
        """Forget every suspicion (the operator re-arms: the valve driver's configure)."""
        self.m = [_Muscle(), _Muscle()]

    def suspected(self, i: int) -> bool:
        return self.m[i].ref is not None

    def update(self, t: float, pressures: tuple[float, float], contractions: tuple[float, float]) -> tuple[bool, bool]:
        """One sample, taken at ``t``; returns per muscle whether its reading stepped at this sample
        (a fault arriving, or the reading coming back): what came before is no baseline for the
        other checks."""
        if not self.enabled:
            return False, False
        stepped = [False, False]
        for i, (m, p, k) in enumerate(zip(self.m, pressures, contractions)):
            if not math.isfinite(p):
                m.prev = None
                continue
            v = self.model.volume(k) if math.isfinite(k) else math.nan
            change = self._step(m.prev, t, p, k, v)
            if m.ref is not None:  # suspected: has the reading stepped back, or is the retry due?
                m.offset = p - self._carried(*m.ref, v)
                if change * m.sign < 0 or (self.retry > 0 and t - m.since >= self.retry):
                    m.ref, m.offset, m.sign = None, 0.0, 0.0
                    stepped[i] = True
            elif change:
                m.ref, m.offset, m.sign, m.since = m.prev[1:], change, math.copysign(1.0, change), t
                stepped[i] = True
                self.detections += 1
                self.last = (t, self.message(i))
            m.prev = (t, p, v)
        return stepped[0], stepped[1]

    def _step(self, prev, t, p, k, v) -> float:
        """The reading's change since ``prev`` (motion removed) where it exceeds what the valves
        wide open explain plus ``step``; else 0 (also across a gap, or with no sample before)."""
        if prev is None or t - prev[0] > self.GAP_S:
            return 0.0
        t0, p0, v0 = prev
        change = p - self._carried(p0, v0, v)  # motion removed
        kk = k if math.isfinite(k) else 0.0  # (unknown: the smallest volume, the fastest rate)
        fastest = max(self.model.rate(p0, kk, 1), -self.model.rate(p0, kk, -1))
        bound = self.step + self.FLOW_MARGIN * fastest * max(t - t0, 0.0)
        self.peak = max(self.peak, abs(change) / bound)
        return change if abs(change) > bound else 0.0

    def _carried(self, p, v_then, v_now):
        """ChamberModel.carried; with a volume unknown (no encoder angle), no motion removed."""
        return self.model.carried(p, v_then, v_now) if math.isfinite(v_then) and math.isfinite(v_now) else p

    def message(self, i: int) -> str:
        until = "until the reading steps back" + (f" (at most {self.retry:g} s)" if self.retry > 0 else "")
        return (f"muscle {i + 1}: pressure reading off by {self.m[i].offset / 1e3:+.0f} kPa, stepped faster than its "
                f"valves move air (sensor bias or lost signal): its valves closed {until}")

    @property
    def faults(self) -> list[str]:
        return [self.message(i) for i in (0, 1) if self.suspected(i)]
