"""The pressure loop that runs in the valve driver: a muscle's pressure set-point → its inlet/outlet.

``PressureRegulator`` is a 3-state law (fill / hold / exhaust) that decides on each pressure
sample on the pressure *predicted* from valve physics: the ISO 6358 flow of the valves into the
muscle's volume at its current contraction (``pneumatics.ChamberModel``), integrated over what is
still in flight — the commands of the last valve delay plus the sample's age. A pulse ends when the
predicted pressure reaches the set-point (to within half a sample's rise, so the error is centred);
a valve opens only if the smallest pulse it can make (min_pulse, in whole samples) lands nearer the
set-point than the hold does. Never fill → exhaust directly; the reverse waits until what was in
flight has been seen. A measured pressure above ``pressure_limit`` forces exhaust.

Each short pulse teaches a flow correction per direction (measured rise / predicted rise once the
pulse has settled, clamped to 0.5…2): the valve model need only be roughly right (±25 % conductance
was otherwise enough for fill and exhaust to chase each other around a hold).

A regulator returns -1 (exhaust), 0 (hold) or +1 (fill), so inlet and outlet cannot be commanded
together; ``safe_bits`` is the last line of defence on the byte. Pure: time is an argument,
pressures are gauge Pa.
"""
from __future__ import annotations

import math
from collections import deque

from ..pneumatics import ChamberModel

M1_IN, M1_OUT, M2_IN, M2_OUT = 0x1, 0x2, 0x4, 0x8


def bits_of(action1: int, action2: int) -> int:
    """valves/command bits for the two muscles' actions (+1 fill, 0 hold, -1 exhaust)."""
    b = (M1_IN if action1 > 0 else M1_OUT if action1 < 0 else 0)
    return b | (M2_IN if action2 > 0 else M2_OUT if action2 < 0 else 0)


def actions_of(bits: int) -> tuple[int, int]:
    """The two muscles' actions (+1 fill, 0 hold, -1 exhaust) of valve bits (inverse of bits_of)."""
    def one(inlet, outlet):
        return 1 if bits & inlet and not bits & outlet else -1 if bits & outlet and not bits & inlet else 0
    return one(M1_IN, M1_OUT), one(M2_IN, M2_OUT)


def safe_bits(bits: int) -> int:
    """Last line of defence: a muscle with inlet and outlet both set gets both closed."""
    bits &= 0xF
    if bits & M1_IN and bits & M1_OUT:
        bits &= ~(M1_IN | M1_OUT)
    if bits & M2_IN and bits & M2_OUT:
        bits &= ~(M2_IN | M2_OUT)
    return bits


class PressureRegulator:
    """``model``: the chamber's valve/volume physics (the driver's own estimates); ``valve_delay``:
    switching delay [s]; ``sample_age``: typical age of a pressure sample on arrival [s];
    ``on``: smallest |error| that opens a valve [Pa]; ``min_pulse``: shortest opening [s];
    ``average``: at hold, a valve opens on the mean of up to this many samples (noise);
    ``learning``: gain of the learnt flow correction (0: off). No defaults here: the tuned values
    live in one place, control/params.py's REGULATOR_PARAMS (``from_params``)."""

    def __init__(self, model: ChamberModel, p_max: float, pressure_limit: float, *, valve_delay: float,
                 sample_age: float, on: float, min_pulse: float, average: int, learning: float):
        self.model = model
        self.p_max, self.limit = p_max, pressure_limit
        self.valve_delay, self.sample_age = valve_delay, sample_age
        self.in_flight = valve_delay + sample_age
        self.on, self.min_pulse = on, min_pulse
        self.average = max(1, int(average))
        self.learning = learning
        self.scale = {1: 1.0, -1: 1.0}  # learnt flow corrections (fill, exhaust)
        self.reset()

    @classmethod
    def from_params(cls, model: ChamberModel, p_max: float, p: dict) -> "PressureRegulator":
        """From a validated REGULATOR_PARAMS dict (the valve driver's parameters)."""
        return cls(model, p_max, p["pressure_limit"], valve_delay=p["valve.switching_delay"],
                   sample_age=p["regulator.sample_age"], on=p["regulator.on_threshold"],
                   min_pulse=p["regulator.min_pulse"], average=p["regulator.average"],
                   learning=p["regulator.learning"])

    #: flow corrections are learnt from pulses up to this long (longer ones move the arm more)
    LEARN_MAX_PULSE_S = 0.012
    LEARN_MIN_RISE_PA = 2e3
    LEARN_MAX_CONTRACTION_CHANGE = 3e-4  # ≈ 0.17° of arm motion at the default pulley

    def reset(self):
        """All closed, history forgotten; the learnt flow corrections are kept (they describe the rig)."""
        self.action = 0
        self.t_change = -1e9
        self.history: deque = deque()  # (t, action) as commanded, newest last
        self.openings = 0
        self._t_prev = None
        self._last_open = 0
        self.predicted = math.nan
        self._quiet: list = []  # samples since the valves settled, for the opening decision
        self._pulse = None  # (direction, t_open, pressure before) of the opening under way
        self._learn = None  # (direction, pressure before, predicted rise) of the last short pulse

    def predict(self, t: float, p: float, kappa: float, age: float | None = None) -> float:
        """Gauge pressure once everything commanded up to now has acted, if all closes now; the
        sample is ``age`` old (default: the typical sample_age), so what was commanded since it
        was taken is in flight too."""
        h = self.history
        w = self.valve_delay + (self.sample_age if age is None else age)
        while len(h) > 1 and h[1][0] <= t - w:
            h.popleft()
        t_end, spans = t, []
        for ti, ai in reversed(h):
            t0 = max(ti, t - w)
            if ai and t_end > t0:
                spans.append((ai, t_end - t0))
            t_end = t0
            if ti <= t - w:
                break
        for ai, dt in reversed(spans):  # oldest first
            p = self.model.advance(p, kappa, ai, dt, self.scale[ai])
        return p

    def update(self, t: float, set_point: float, p: float, kappa: float, age: float | None = None) -> int:
        """The action for a pressure sample that arrives at ``t`` and was taken ``age`` earlier."""
        dt = min(max(t - self._t_prev, 1e-4), 0.05) if self._t_prev is not None else 0.002
        self._t_prev = t
        if p > self.limit:
            return self._set(t, -1)  # over-pressure: vent
        sp = min(max(set_point, 0.0), self.p_max)
        pred = self.predicted = self.predict(t, p, kappa, age)
        e = sp - pred
        a = self.action
        if a != 0:
            # keep going while one more sample brings the prediction nearer the set-point
            rise = abs(self.model.rate(pred, kappa, a)) * self.scale[a] * dt
            want = a if a * e > 0.5 * rise else 0
            if want != a and t - self.t_change < self.min_pulse - 1e-6:
                want = a  # a valve cannot make a shorter pulse
        else:
            # a closed muscle's pressure is steady: decide on the mean of the samples since the
            # last pulse had fully acted (sensor noise would otherwise open valves at hold)
            q = self._quiet
            if t - self.t_change >= self.in_flight:
                q.append(p)
                if len(q) > self.average:
                    del q[0]
                e = sp - sum(q) / len(q)
                if self._learn is not None and len(q) >= min(3, self.average):
                    self._learn_scale(sum(q) / len(q), kappa)
            want = 0
            quantum = math.ceil(self.min_pulse / dt - 1e-6) * dt if self.min_pulse > 0 else dt
            for d in (1, -1):
                if d * e > self.on and d * e > 0.5 * abs(self.model.rate(pred, kappa, d)) * self.scale[d] * quantum:
                    want = d
            if want and want != self._last_open and t - self.t_change < self.in_flight:
                want = 0  # the reverse waits until what was in flight has been measured
        if want != a:
            if want:  # an opening starts from the settled pressure (or this sample)
                q = self._quiet
                self._pulse = (want, t, sum(q) / len(q) if q else p, kappa)
            elif self._pulse is not None:
                d, t0, p0, k0 = self._pulse
                self._pulse = None
                rise = self.model.advance(p0, kappa, d, t - t0) - p0  # uncorrected model
                if t - t0 <= self.LEARN_MAX_PULSE_S and abs(rise) >= self.LEARN_MIN_RISE_PA:
                    self._learn = (d, p0, rise, k0)
        return self._set(t, want)

    def _learn_scale(self, p_settled: float, kappa: float):
        d, p0, rise, k0 = self._learn
        self._learn = None
        if abs(kappa - k0) > self.LEARN_MAX_CONTRACTION_CHANGE:
            return  # the arm moved: the volume, not the valve, changed the pressure
        ratio = (p_settled - p0) / rise
        if 0.25 < ratio < 4.0:
            s = self.scale[d] + self.learning * (ratio - self.scale[d])
            self.scale[d] = min(max(s, 0.5), 2.0)

    def _set(self, t, action):
        if action != self.action:
            if action != 0:
                self.openings += 1
            else:
                self._last_open = self.action
            self.action = action
            self.t_change = t
            self.history.append((t, action))
            self._quiet.clear()
        return action
