"""Torque residual: pressure readings that the arm's motion contradicts.

The controller's observer estimates the disturbance ``d``: the torque that, added to the model
torque of the *measured* pressures and to the gravity of the payload it was told, explains how the
arm moves. Where the muscles follow the model, ``d`` is friction and the model's error. A reading
off by ``b`` on muscle ``i`` puts its torque into ``d``: ``d = −∂τ/∂p₁·b₁`` (muscle 1 pulls towards
+φ) or ``d = +∂τ/∂p₂·b₂``, 1.0–1.8 N·m for 30 kPa over ±0.5 rad. This is the check that sees a bias
the reading-step check cannot: one that crept in, one present before the driver started, or any
bias where the samples' times are not known (real time over a bridge).

Judged on the *mean* of ``d`` over the last ``window`` seconds of samples, whether the arm is still
or moving: in motion the model's error (the muscles' force at speed, friction changing sign) swings
``d`` by as much as a bias does, sample by sample (a moving arm's p99 above 2 N·m headless), but it
changes sign with the motion and averages out (a fault-free run's 1.5-s mean stayed within
0.37 N·m headless, over nine scenarios and six plants), while a bias keeps its sign. Not judged:
the observer's transients, an angle transition under way (a shaped step, or the jump into a sine
that starts 25° away: its 0.3 s once pushed a fault-free mean to 0.52 N·m headless) and
``settle`` seconds after a (re)start or a payload change; the window skips over them and starts
afresh at a (re)start. Beyond ``threshold`` trips it; a whole window back within half the
threshold clears it (the controller keeps observing while it holds off: with the valves closed the
residual of a bias stays, that of a passing load goes).

A torque alone does not say *which* transducer is off (muscle 1 reading high looks like muscle 2
reading low), nor tell a bias from a load nobody announced (a payload the controller was not told
of, a hand on the arm): the message names both readings' candidate offsets and the load, and the
reaction is the one that is safe for all of them: no pressure commands (the valve driver closes
every valve after its command timeout). Pure: time is an argument.
"""
from __future__ import annotations

import math
from collections import deque


class TorqueResidual:
    """``threshold``: N·m of mean residual torque that is no longer friction and model error;
    ``window``: the seconds of samples it is averaged over, to trip and to clear; ``settle``:
    seconds after a (re)start or a payload change that are not judged (the observer converging)."""

    #: the longest gap between two samples that counts as time in the window [s] (a stall is not)
    MAX_GAP_S = 0.02

    def __init__(self, *, threshold: float, window: float, settle: float):
        self.threshold, self.window, self.settle = threshold, window, settle
        self.enabled = threshold > 0.0
        self.tripped = False
        self.trips = 0  # since start
        self.residual = 0.0  # the mean d of the last whole window [N·m]
        self.peak = 0.0  # the largest |mean| of a whole window not tripped: the margin a clean run left [N·m]
        self._gains = (math.nan, math.nan)  # |∂τ/∂p| of each muscle at the last sample [N·m/Pa]
        self._since_trip = False  # the residual is a whole window's since the trip (not the trip's)
        self._samples: deque = deque()  # (dt, d) of the judged samples in the window
        self._span = self._sum = 0.0  # Σdt, Σd·dt over them
        self._quiet_until = -math.inf
        self._t = None

    def pause(self, t: float):
        """A (re)start or a payload change at ``t``: the next ``settle`` seconds are not judged."""
        self._quiet_until = t + self.settle
        if not self.tripped:
            self._restart()

    def _restart(self):
        self._samples.clear()
        self._span = self._sum = 0.0

    def update(self, t: float, d: float, shaping: bool, g1: float, g2: float) -> bool:
        """One sample: ``d`` the observer's disturbance [N·m], ``shaping`` an angle transition under way,
        ``g1``/``g2`` |∂τ/∂p| of each muscle [N·m/Pa]. Returns whether the check holds the loop off
        (tripped)."""
        if not self.enabled or not math.isfinite(d):
            return self.tripped
        self._gains = (g1, g2)
        dt = 0.0 if self._t is None else min(max(t - self._t, 0.0), self.MAX_GAP_S)
        self._t = t
        if t < self._quiet_until or shaping:
            return self.tripped
        self._samples.append((dt, d))
        self._span += dt
        self._sum += d * dt
        while self._span - self._samples[0][0] >= self.window:
            old_dt, old_d = self._samples.popleft()
            self._span -= old_dt
            self._sum -= old_d * old_dt
        if self._span < self.window - 1e-9:
            return self.tripped  # not a whole window yet
        self.residual = mean = self._sum / self._span
        if self.tripped:
            self._since_trip = True  # a whole window after the trip: the fault's residual alone
            if abs(mean) <= 0.5 * self.threshold:
                self.tripped = False
                self._restart()
        elif abs(mean) > self.threshold:
            self.tripped, self._since_trip = True, False
            self.trips += 1
            self._restart()  # clearing needs a whole window after the trip
        else:
            self.peak = max(self.peak, abs(mean))
        return self.tripped

    @property
    def offsets(self) -> tuple[float, float]:
        """The readings' candidate offsets [Pa] that explain the residual: muscle 1's, or muscle 2's."""
        g1, g2 = self._gains
        return (-self.residual / g1 if g1 > 0 else math.nan, self.residual / g2 if g2 > 0 else math.nan)

    def message(self) -> str:
        """At the trip the window's mean is only just past the threshold, part of it from before
        the fault: 'at least'; a whole window later, the fault's own residual."""
        b1, b2 = (b / 1e3 for b in self.offsets)
        least = "" if self._since_trip else "at least "
        return (f"the arm's motion contradicts the pressure readings by {least}{self.residual:+.2f} N·m: muscle 1's "
                f"reading off by {least}{b1:+.0f} kPa, or muscle 2's by {least}{b2:+.0f} kPa, or a load the "
                "controller was not told of: no pressure commands (the valve driver closes all valves) until it is "
                "gone")
