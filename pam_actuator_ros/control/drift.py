"""Closed-valve drift: what a muscle's pressure does while both its valves are closed.

With both valves closed the valve states explain no change of pressure but the volume's (arm
motion: corrected for with the chamber model, polytropic), so a steady decay is a leak and a
steady rise an inlet that lets air through (stuck open). The rate is the pooled least-squares
slope over the closed intervals of the last ``window`` seconds (each with its own intercept, so
the pulses in between do not count; a long interval is cut into ``chunk``-second pieces, so the
time before a fault does not outweigh the time after it), skipping ``settle`` seconds after each
closing (the valve's delay and the air's settling), with its standard error from the residuals:
a rate counts only when it stands ``z`` standard errors clear of zero. Pure: time is an argument,
pressures are gauge Pa.
"""
from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque

from ..pneumatics import ChamberModel


class _Interval:
    """One closed interval's sums, times relative to its first sample (numerically tame)."""

    __slots__ = ("t0", "t_end", "n", "st", "sx", "stt", "stx", "sxx", "v0", "x0")

    def __init__(self, t0: float, v0: float, x0: float):
        self.t0, self.t_end, self.v0, self.x0 = t0, t0, v0, x0
        self.n = self.st = self.sx = self.stt = self.stx = self.sxx = 0.0

    def add(self, t: float, x: float):
        u, y = t - self.t0, x - self.x0
        self.n += 1
        self.st += u
        self.sx += y
        self.stt += u * u
        self.stx += u * y
        self.sxx += y * y
        self.t_end = t

    def centred(self) -> tuple[float, float, float]:
        """(Σ(t − t̄)², Σ(t − t̄)(x − x̄), Σ(x − x̄)²) of this interval."""
        if self.n < 2:
            return 0.0, 0.0, 0.0
        return (self.stt - self.st * self.st / self.n, self.stx - self.st * self.sx / self.n,
                self.sxx - self.sx * self.sx / self.n)


class _Muscle:
    def __init__(self):
        self.intervals: deque[_Interval] = deque()
        self.current: _Interval | None = None
        self.last_open = -math.inf


class ClosedValveDrift:
    """``model``: the regulator's chamber model (volume, polytropic index, atmosphere);
    ``settle``: seconds skipped after a valve of the muscle was open; ``window``: seconds of closed
    intervals the rate is pooled over; ``chunk``: longest piece of one interval; ``z``: standard
    errors a rate must stand clear of zero (else it is None: noise cannot be told from drift)."""

    MIN_SAMPLES = 20

    def __init__(self, model: ChamberModel, *, settle: float, window: float, chunk: float, z: float):
        self.model = model
        self.settle, self.window, self.chunk, self.z = settle, window, chunk, z
        self.m = [_Muscle(), _Muscle()]

    def reset(self):
        self.m = [_Muscle(), _Muscle()]

    def update(self, t: float, actions: tuple[int, int], pressures: tuple[float, float],
               volumes: tuple[float, float]):
        """One sample: ``actions`` are the valves' states until this sample (+1 fill, 0 closed, -1
        exhaust), ``pressures`` gauge Pa, ``volumes`` of each muscle at its contraction [m³]."""
        for m, a, p, v in zip(self.m, actions, pressures, volumes):
            if a != 0 or not (math.isfinite(p) and math.isfinite(v)):
                m.last_open = t
                m.current = None
                continue
            if t - m.last_open < self.settle:
                continue
            if m.current is None or t - m.current.t0 >= self.chunk:
                m.current = _Interval(t, v, p)
                m.intervals.append(m.current)
            # the pressure this air would have at the interval's first volume: motion removed
            m.current.add(t, self.model.carried(p, v, m.current.v0))
            while m.intervals and m.intervals[0].t_end < t - self.window:
                m.intervals.popleft()

    def agreeing(self, i: int, threshold: float) -> int:
        """How many of muscle ``i``'s closed intervals in the window show, each on its own, a rate
        beyond ``threshold`` [Pa/s] (below it when negative, above when positive)."""
        n = 0
        for iv in self.m[i].intervals:
            stt, stx, _ = iv.centred()
            if iv.n >= 3 and stt > 0.0:
                r = stx / stt
                n += r <= threshold if threshold < 0 else r >= threshold
        return n

    def evidence(self, i: int) -> tuple[int, int]:
        """(closed intervals, samples) of muscle ``i`` in the window: what a rate of None rests on
        (a moving target's short intervals hold few samples each, diagnostics)."""
        ivs = self.m[i].intervals
        return len(ivs), int(sum(iv.n for iv in ivs))

    def rate(self, i: int) -> float | None:
        """Muscle ``i``'s pooled closed-valve rate [Pa/s] (negative: a decay), or None when it
        is not ``z`` standard errors clear of zero (or too few samples)."""
        stt = stx = sxx = n = 0.0
        for iv in self.m[i].intervals:
            a, b, c = iv.centred()
            stt, stx, sxx, n = stt + a, stx + b, sxx + c, n + iv.n
        dof = n - len(self.m[i].intervals) - 1
        if n < self.MIN_SAMPLES or stt <= 0.0 or dof <= 0:
            return None
        slope = stx / stt
        var = max(sxx - slope * stx, 0.0) / dof  # residual variance (the sensor noise, as seen)
        return slope if abs(slope) >= self.z * math.sqrt(var / stt) else None


class AirBalance:
    """Per muscle over the last ``window`` seconds: the pressure change the open valves explain
    (the chamber model's rate of each valve state as written, integrated over the time it was in
    force) against the measured change (motion removed as above). A muscle that needs its inlet
    open for long to hold, or its outlet to stay level, loses or gains air elsewhere: a large leak,
    a valve stuck open.

    The valve states come from ``wrote()``, with their times: the driver's own watchdog closes
    valves between two samples (a stalled sample stream), and crediting the regulator's decision
    for the whole gap instead made frequent stalls look like a leak or a stuck inlet."""

    #: longest stretch between two samples that is integrated (beyond it the model's rate at the
    #: stretch's first pressure no longer describes the air that moved)
    MAX_STRETCH = 0.05
    #: a window in which a muscle's inlet was open within this share of the supply (gauge) below the
    #: model's supply pressure is not judged: there the predicted inflow is the difference of two
    #: nearly equal pressures. A supply 8 % below the configured one (plant_id_low: 550 kPa for 600)
    #: pins a muscle commanded above it at 550 kPa, its inlet open, while the model still predicts
    #: 0.8–0.9 MPa/s: "loses … kPa/s of air (… supply lost): all valves closed", with no fault.
    SUPPLY_SHARE = 0.15

    def __init__(self, model: ChamberModel, *, window: float):
        self.model, self.window = model, window
        self._supply_band = (1.0 - self.SUPPLY_SHARE) * model.supply_pressure_pa
        self.reset()

    def reset(self):
        self.hist = [deque(), deque()]  # (t, fill, drain, p, volume): cumulative predicted rise / fall
        self._sums = [(0.0, 0.0), (0.0, 0.0)]
        self._prev = [None, None]  # (t, p, κ) of the previous sample
        self._valve = [(-math.inf, 0), (-math.inf, 0)]  # (since when, action) of each muscle's valves
        self._part = [(0.0, 0.0), (0.0, 0.0)]  # (fill, drain) of valve states that ended since the last sample
        self._near_supply = [-math.inf, -math.inf]  # when each muscle last filled close to the supply

    def forget(self, i: int):
        """Start muscle ``i`` afresh (its reading stepped: what came before is another baseline)."""
        self.hist[i].clear()
        self._prev[i] = None
        self._part[i] = (0.0, 0.0)

    def _flow(self, i: int, until: float) -> tuple[float, float]:
        """(fill, drain) the valve state now in force explains from its start (or the last sample)
        to ``until``, within MAX_STRETCH of the last sample."""
        prev = self._prev[i]
        if prev is None:
            return 0.0, 0.0
        t0, p0, k0 = prev
        since, a = self._valve[i]
        span = min(until, t0 + self.MAX_STRETCH) - max(since, t0)
        dp = self.model.rate(p0, k0, a) * span if span > 0.0 else 0.0
        return (dp, 0.0) if dp > 0 else (0.0, dp)

    def wrote(self, t: float, actions):
        """The valves as written at ``t`` (+1 fill, 0 closed, -1 exhaust per muscle)."""
        for i, a in enumerate(actions):
            if a != self._valve[i][1]:
                f, d = self._flow(i, t)
                pf, pd = self._part[i]
                self._part[i] = (pf + f, pd + d)
                self._valve[i] = (t, a)

    def update(self, t, pressures, contractions, volumes):
        """A sample: ``contractions`` κ (the model's flow rate depends on it), ``volumes`` at them [m³]."""
        for i, (p, k, v) in enumerate(zip(pressures, contractions, volumes)):
            if not (math.isfinite(p) and math.isfinite(k)):
                self.reset()
                return
            f, d = self._flow(i, t)
            pf, pd = self._part[i]
            if (f > 0.0 or pf > 0.0) and max(p, self._prev[i][1]) >= self._supply_band:  # (a fill: _prev is set)
                self._near_supply[i] = t
            fill, drain = self._sums[i]
            self._sums[i] = fill, drain = fill + pf + f, drain + pd + d
            self._part[i] = (0.0, 0.0)
            self._prev[i] = (t, p, k)
            h = self.hist[i]
            h.append((t, fill, drain, p, v))
            while len(h) > 2 and h[1][0] <= t - self.window:
                h.popleft()

    #: the balance is judged only while the muscle's volume changed less than this over the window:
    #: under fast motion the model's volume map (dead volume, geometry) errs more than a fault shows
    MAX_VOLUME_CHANGE = 0.02

    def unexplained(self, i: int) -> tuple[float, float, float] | None:
        """(lost air as pressure [Pa/s] — negative: gained —, predicted fill, predicted drain) over
        the window, or None before a whole window was seen, while the arm moves or after a fill close to the supply."""
        h = self.hist[i]
        return self._between(h[0], h[-1]) if self._whole(i) else None

    #: ``recent`` judges two stretches of this share of the window apart, this share between them
    PART, GAP = 0.2, 0.1

    def recent(self, i: int) -> tuple[tuple[float, float, float] | None, tuple[float, float, float] | None]:
        """``unexplained`` over the window's last fifth and over the fifth before it that ends a
        tenth earlier, older first (None, None before a whole window). A valve stuck open, or a
        large leak, shows in both; one write that acted late or never (a starved bridge or plant
        process), shorter than the gap, in one at most. Short stretches, so a fault shows in the
        older one about 0.3 windows after it began."""
        h = self.hist[i]
        if not self._whole(i):
            return None, None
        t_end, w = h[-1][0], self.window
        # the first entry at or after each time (deque indexing is cheap; every time ≤ t_end)
        a, b, c = (bisect_left(h, t_end - share * w, key=lambda e: e[0])
                   for share in (2 * self.PART + self.GAP, self.PART + self.GAP, self.PART))
        return ((self._between(h[a], h[b]) if a < b else None),
                (self._between(h[c], h[-1]) if c < len(h) - 1 else None))

    def _whole(self, i: int) -> bool:
        """A whole window of muscle ``i`` seen (nearly: 0.9 of it), with no fill close to the supply in it."""
        h = self.hist[i]
        return len(h) >= 2 and h[-1][0] - h[0][0] >= 0.9 * self.window and h[0][0] > self._near_supply[i]

    def _between(self, a, b) -> tuple[float, float, float] | None:
        (t0, f0, d0, p0, v0), (t1, f1, d1, p1, v1) = a, b
        if t1 <= t0 or abs(v1 / v0 - 1.0) > self.MAX_VOLUME_CHANGE:
            return None
        x1 = self.model.carried(p1, v1, v0)  # the end's air at the start's volume: motion removed
        span = t1 - t0
        fill, drain = f1 - f0, d1 - d0
        return ((fill + drain) - (x1 - p0)) / span, fill / span, drain / span


class DriftCheck:
    """Closed-valve drift judged per muscle: a decay of ``leak_warn`` [Pa/s] or more is a leak the
    loop holds against (WARN); one of ``leak_error`` or more cannot be held (a large leak, an outlet
    stuck open): ERROR and every valve closed; a rise of ``rise_error`` or more is an inlet letting
    air through (stuck open): ERROR and that muscle's valves closed. An ERROR holds for ``retry``
    seconds (0: until reset()), then the muscle is judged afresh."""

    #: share of the valves' predicted flow that must be unexplained (a stuck valve: about all of it;
    #: the plants 25 % off the model: up to about half)
    BALANCE_SHARE = 0.8
    #: closed intervals that must each show a rate for an ERROR from the closed-valve rate
    AGREEING = 3

    def __init__(self, drift: ClosedValveDrift, balance: AirBalance, *, leak_warn: float, leak_error: float,
                 rise_error: float, retry: float):
        self.drift, self.balance = drift, balance
        self.leak_warn, self.leak_error, self.rise_error, self.retry = leak_warn, leak_error, rise_error, retry
        self.detections = 0  # since start (as the plausibility's trips): a reset() does not forget them
        self.first: tuple[float, str] | None = None  # (t, what) of the first detection
        self.last: tuple[float, str] | None = None  # (t, what) of the latest detection
        self.reset()

    def reset(self):
        self.drift.reset()
        self.balance.reset()
        self.verdict: list[tuple[str, str] | None] = [None, None]  # ("WARN"|"ERROR", message) per muscle
        self.warned_at = [-math.inf, -math.inf]  # per muscle: when the rate last showed its leak
        self.error_at: list[float | None] = [None, None]
        self.closes_all = [False, False]  # per muscle: its ERROR closes both muscles' valves
        self.all_closed = False

    def forget(self, i: int):
        """Muscle ``i``'s reading stepped (control/reading.py): judge it on what comes after."""
        self.drift.m[i] = _Muscle()
        self.balance.forget(i)

    def wrote(self, t: float, actions):
        """The valves as written at ``t`` (AirBalance.wrote)."""
        self.balance.wrote(t, actions)

    def update(self, t, actions, pressures, contractions) -> tuple[bool, bool]:
        """Feed one sample (``actions``: was a valve open since the last one, per muscle;
        ``contractions``: κ of each muscle; see ClosedValveDrift.update); returns per muscle whether
        its valves must stay closed now."""
        volumes = [self.drift.model.volume(k) if math.isfinite(k) else math.nan for k in contractions]
        self.drift.update(t, actions, pressures, volumes)
        self.balance.update(t, pressures, contractions, volumes)
        for i in (0, 1):
            if self.error_at[i] is not None:
                if self.retry > 0 and t - self.error_at[i] >= self.retry:
                    self.error_at[i], self.verdict[i] = None, None
                    self.drift.m[i].intervals.clear()  # judged afresh, on what comes after
                continue
            name = f"muscle {i + 1}"
            bal = self.balance.unexplained(i)
            sign = self._unbalanced(bal)
            # and in two stretches of the window apart: one write that acted late or never (seen over
            # a starved CAN bridge: an inlet written open for 26 ms that never filled) bends one only
            if sign and all(self._unbalanced(b) == sign for b in self.balance.recent(i)):
                lost = bal[0]
                if sign > 0:
                    self._error(i, t, f"{name}: loses {lost / 1e3:.0f} kPa/s of air the valves do not explain (large "
                                      "leak, outlet stuck open or supply lost): all valves closed", closes_all=True)
                else:
                    self._error(i, t, f"{name}: gains {-lost / 1e3:.0f} kPa/s of air the valves do not explain (inlet "
                                      "stuck open): its valves closed", closes_all=False)
                continue
            rate = self.drift.rate(i)
            if rate is None:  # no evidence (left the window, or not clear of the noise): no WARN either,
                # once the last evidence of one is `retry` old (on a moving target the evidence comes and
                # goes: a small leak was detected 12 times in 4 s, a WARN line each)
                if t - self.warned_at[i] >= self.retry:
                    self.verdict[i] = None
                continue
            # an ERROR closes valves: the rate must show in several closed intervals, not in one
            # (a valve that closed later than commanded, seen in a loaded graph, bends one interval)
            if rate <= -self.leak_error and self.drift.agreeing(i, -0.5 * self.leak_error) >= self.AGREEING:
                self._error(i, t, f"{name}: pressure falls {-rate / 1e3:.0f} kPa/s with its valves closed (large "
                                  "leak or outlet stuck open): all valves closed", closes_all=True)
            elif rate >= self.rise_error and self.drift.agreeing(i, 0.5 * self.rise_error) >= self.AGREEING:
                self._error(i, t, f"{name}: pressure rises {rate / 1e3:.0f} kPa/s with its valves closed (inlet "
                                  "stuck open): its valves closed", closes_all=False)
            elif rate <= -self.leak_warn:
                if self.verdict[i] is None:
                    self._detected(t, f"{name}: leak {-rate / 1e3:.1f} kPa/s")
                self.verdict[i] = ("WARN", f"{name}: leaking, pressure falls {-rate / 1e3:.1f} kPa/s with its valves "
                                           "closed (the loop holds)")
                self.warned_at[i] = t
            elif rate > -0.5 * self.leak_warn:
                self.verdict[i] = None  # (hysteresis between half and the whole threshold)
        self.all_closed = any(e is not None and c for e, c in zip(self.error_at, self.closes_all))
        return (self.all_closed or self.error_at[0] is not None, self.all_closed or self.error_at[1] is not None)

    def _unbalanced(self, bal) -> int:
        """+1 (air lost) / -1 (air gained) when most of what the valves moved went elsewhere, and
        fast (no model error looks like that); 0 otherwise or without a balance."""
        if bal is None:
            return 0
        lost, fill, drain = bal
        flow = fill - drain
        if lost >= self.leak_error and lost >= self.BALANCE_SHARE * flow:
            return 1
        if -lost >= self.leak_error and -lost >= self.BALANCE_SHARE * flow:
            return -1
        return 0

    def _error(self, i, t, message, closes_all: bool):
        self.error_at[i] = t
        self.closes_all[i] = closes_all
        self.verdict[i] = ("ERROR", message)
        self._detected(t, message)

    def _detected(self, t, what):
        self.detections += 1
        self.last = (t, what)
        self.first = self.first or self.last

    def rates(self) -> tuple[float | None, float | None]:
        return self.drift.rate(0), self.drift.rate(1)
