"""Inner pressure regulators: a muscle's pressure set-point → its inlet/outlet valve.

Two laws, both acting on each pressure sample (time is an argument):
- ThreeStateRegulator: fill / hold / exhaust with hysteresis (open at ``on`` error, close within
  ``off``), deciding on the pressure predicted ``look_ahead`` (the valve delay) ahead, with a
  minimum pulse and a minimum hold between opposite openings (the valve switching time).
- PwmRegulator: duty ∝ error on a fixed carrier; pulses shorter than the minimum pulse are
  dropped (a valve cannot make them).
A regulator returns -1 (exhaust), 0 (hold) or +1 (fill), so inlet and outlet can never be
commanded together; a measured pressure above the limit forces exhaust.
"""
from __future__ import annotations

import math
from collections import deque

M1_IN, M1_OUT, M2_IN, M2_OUT = 0x1, 0x2, 0x4, 0x8


def bits_of(action1: int, action2: int) -> int:
    """valves/command bits for the two muscles' actions (+1 fill, 0 hold, -1 exhaust)."""
    b = (M1_IN if action1 > 0 else M1_OUT if action1 < 0 else 0)
    return b | (M2_IN if action2 > 0 else M2_OUT if action2 < 0 else 0)


def safe_bits(bits: int) -> int:
    """Last line of defence: a muscle with inlet and outlet both set gets both closed."""
    bits &= 0xF
    if bits & M1_IN and bits & M1_OUT:
        bits &= ~(M1_IN | M1_OUT)
    if bits & M2_IN and bits & M2_OUT:
        bits &= ~(M2_IN | M2_OUT)
    return bits


class _Regulator:
    def __init__(self, p_max: float, pressure_limit: float, min_pulse: float, rate_filter: float):
        self.p_max = p_max
        self.limit = pressure_limit
        self.min_pulse = min_pulse
        self.rate_tau = rate_filter
        self.reset()

    @property
    def reverse_hold(self) -> float:
        """Shortest hold between openings in opposite directions."""
        return self.min_pulse

    def reset(self):
        self.action = 0
        self.t_change = -1e9
        self.last_dir_t = -1e9  # when the last opening ended
        self.t = None
        self.p = None
        self.rate = 0.0
        self.openings = 0
        self._last_open = 0
        self._t_prev = None

    def _estimate_rate(self, t, p):
        if self.t is not None and t > self.t:
            dt = t - self.t
            a = dt / (self.rate_tau + dt)
            self.rate += a * ((p - self.p) / dt - self.rate)
        self.t, self.p = t, p

    def _set(self, t, action):
        if action != self.action:
            if action != 0:
                self.openings += 1
            self.action = action
            self.t_change = t
        return action

    def update(self, t: float, set_point: float, p: float) -> int:
        self._estimate_rate(t, p)
        if p > self.limit:
            return self._set(t, -1)  # over-pressure: vent
        sp = min(max(set_point, 0.0), self.p_max)
        want = self._law(t, sp, p)
        if self.action != 0 and want != self.action and t - self.t_change < self.min_pulse:
            return self.action  # minimum pulse: the valve could not make a shorter one
        if self.action != 0 and want == -self.action:
            want = 0  # never straight from fill to exhaust: pass through hold
        if (self.action == 0 and want != 0 and want != self._last_open
                and t - self.t_change < self.reverse_hold):
            want = 0  # minimum hold before an opening in the opposite direction
        if self.action != 0 and want == 0:
            self._last_open = self.action
        return self._set(t, want)

    _last_open = 0

    def _law(self, t, sp, p) -> int:
        raise NotImplementedError


class ThreeStateRegulator(_Regulator):
    """Decides on p_pred = p_filtered + what the commands of the last ``look_ahead`` seconds (the
    valve delay) will still add, at fill/exhaust rates learned from the filtered slope while a
    valve is open (the filter lag makes them low, which measured better than the raw slope)."""

    def __init__(self, p_max, pressure_limit, on_threshold=3e3, off_threshold=0.5e3, look_ahead=0.003,
                 min_pulse=0.003, rate_filter=0.004, fill_rate=1.5e6, exhaust_rate=1.2e6,
                 transport_delay=0.0):
        # a command reaches the valve after the command-path delay, acts after the valve delay,
        # and its effect is seen after the sensor-path delay: all of it is "in flight"
        self.on, self.off = on_threshold, off_threshold
        self.look_ahead = look_ahead + transport_delay
        self.fill_rate0, self.exhaust_rate0 = fill_rate, exhaust_rate
        super().__init__(p_max, pressure_limit, min_pulse, rate_filter)

    @property
    def reverse_hold(self) -> float:
        """Until everything in flight has shown up in the measured pressure, an apparent
        overshoot may be the prediction's error (delay jitter, a wrong delay estimate): reversing
        then makes fill and exhaust chase each other, so wait for the whole look-ahead."""
        return max(self.min_pulse, self.look_ahead) if self.reverse_wait else self.min_pulse

    reverse_wait = True

    def reset(self):
        super().reset()
        self.history = deque()  # (t, action) commanded, newest last
        self.p_f = None
        self.fill_rate, self.exhaust_rate = self.fill_rate0, self.exhaust_rate0
        self._learn = None  # (t, p_f) at the start of an effective opening
        self._t_sample_prev = None

    def _pending(self, t):
        """Pressure change still to come from commands issued in (t − look_ahead, t]."""
        h = self.history
        window = self.look_ahead  # commands still in flight through the valve delay
        while len(h) > 1 and h[1][0] <= t - window:
            h.popleft()
        total, t_end = 0.0, t
        for i in range(len(h) - 1, -1, -1):
            ti, ai = h[i]
            t_start = max(ti, t - window)
            if ai > 0:
                total += self.fill_rate * (t_end - t_start)
            elif ai < 0:
                total -= self.exhaust_rate * (t_end - t_start)
            t_end = t_start
            if ti <= t - window:
                break
        return total

    def _learn_rate(self, t, p):
        """Slope of the filtered pressure while the (delayed) valve state is steadily open."""
        eff = 0
        for ti, ai in self.history:
            if ti <= t - self.look_ahead:
                eff = ai
        if eff == 0:
            self._learn = None
            return
        if self._learn is None or self._learn[2] != eff:
            self._learn = (t, p, eff)
            return
        t0, p0, _ = self._learn
        if t - t0 >= 0.004:
            slope = (p - p0) / (t - t0)
            if eff > 0 and slope > 0:
                self.fill_rate += 0.2 * (slope - self.fill_rate)
            elif eff < 0 and slope < 0:
                self.exhaust_rate += 0.2 * (-slope - self.exhaust_rate)
            self._learn = (t, p, eff)

    def _law(self, t, sp, p):
        if self.p_f is None or self.rate_tau <= 0:
            self.p_f = p
        else:
            dt = t - self._t_prev if self._t_prev is not None else 0.0
            self.p_f += dt / (self.rate_tau + dt) * (p - self.p_f) if dt > 0 else 0.0
        self._t_prev = t
        self._learn_rate(t, self.p_f)
        e = sp - (self.p_f + self._pending(t))
        if self.action > 0:
            want = 1 if e > self.off else 0
        elif self.action < 0:
            want = -1 if e < -self.off else 0
        else:
            # open only if the smallest pulse the valve can make (min_pulse, rounded up to whole
            # samples) overshoots by less than the error: otherwise fill and exhaust chase each other
            dt = max(t - self._t_sample_prev, 1e-4) if self._t_sample_prev is not None else self.min_pulse
            quantum = math.ceil(self.min_pulse / dt - 1e-6) * dt if self.min_pulse > 0 else dt
            on_fill = max(self.on, 0.5 * self.fill_rate * quantum)
            on_exhaust = max(self.on, 0.5 * self.exhaust_rate * quantum)
            want = 1 if e > on_fill else (-1 if e < -on_exhaust else 0)
        self._t_sample_prev = t
        return want

    _t_sample_prev = None

    _t_prev = None

    def _set(self, t, action):
        a = super()._set(t, action)
        if not self.history or self.history[-1][1] != a:
            self.history.append((t, a))
        return a


class PwmRegulator(_Regulator):
    def __init__(self, p_max, pressure_limit, frequency=50.0, full_duty_error=40e3, deadband=1.5e3,
                 min_pulse=0.003, rate_filter=0.004):
        self.period = 1.0 / frequency
        self.full, self.deadband = full_duty_error, deadband
        self._t_start = None
        self._width = 0.0
        self._dir = 0
        super().__init__(p_max, pressure_limit, min_pulse, rate_filter)

    def _law(self, t, sp, p):
        if self._t_start is None or t - self._t_start >= self.period - 1e-9:
            self._t_start = t if self._t_start is None else self._t_start + self.period * (
                ((t - self._t_start + 1e-9) // self.period))
            e = sp - p
            duty = 0.0 if abs(e) < self.deadband else min(abs(e) / self.full, 1.0)
            self._width = duty * self.period
            if self._width < self.min_pulse:
                self._width = 0.0
            self._dir = 1 if e > 0 else -1
        return self._dir if t - self._t_start < self._width - 1e-9 else 0


def make_regulator(p: dict, p_max: float):
    """A regulator from CONTROLLER_PARAMS values."""
    common = dict(p_max=p_max, pressure_limit=p["pressure_limit"], rate_filter=p["valve.rate_filter"])
    if p["valve.law"] == "pwm":
        return PwmRegulator(frequency=p["pwm.frequency"], full_duty_error=p["pwm.full_duty_error"],
                            deadband=p["pwm.deadband"], min_pulse=p["pwm.min_pulse"], **common)
    return ThreeStateRegulator(on_threshold=p["valve.on_threshold"], off_threshold=p["valve.off_threshold"],
                               look_ahead=p["valve.look_ahead"], min_pulse=p["valve.min_pulse"],
                               transport_delay=p["valve.transport_delay"], **common)
