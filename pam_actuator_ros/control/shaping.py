"""Set-point shaping inside the controller: a jump of the target is replaced by a minimum-jerk
transition (an unshaped 30° step overshoots ~29 %, control-notes.md), while a streamed trajectory
(small increments) passes through without lag.

A jump is judged against the stream's own trend (the new target minus where the last ones were
heading), and a pressure jump counts only while the angle stays put (when the angle moves, the
feed-forward pressures move with it). A streamed sine whose set-points come late (a 50 ms gap at
63°/s is 3°) is then still a stream, while a step stands out from any trend. Judged on the raw
increment, such gaps made each late set-point a "jump" with a fresh transition and the arm
lurched (headless, set-points at 33 Hz: sine RMS 17.7° before, 0.9° now).

The shaped reference is target + offset(t): on a jump the offset starts at (current reference −
new target) and decays to 0 along the minimum-jerk profile. Angle and feed-forward pressures are
shaped together, so the pressures follow the angle; a pressure-only change (stiffness or method
switch) is blended the same way, which keeps the torque exactly (both ends lie on the same
affine torque line), so the arm does not move.

From a hold (the target unchanged for HOLD_S), a much smaller change already counts as a step
(``step_angle``): an unshaped 2° step overshot by 30-50 % in the headless loop; inside a stream the
larger ``jump_angle`` applies, so the stream's own increments are never taken for steps.
"""
from __future__ import annotations

import numpy as np


def min_jerk(s):
    """Minimum-jerk profile 10s³ − 15s⁴ + 6s⁵ for s in [0, 1] (clipped outside)."""
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10.0 + s * (-15.0 + 6.0 * s))


def min_jerk_acceleration(s):
    """Second derivative of min_jerk with respect to s: 60s − 180s² + 120s³ (0 outside (0, 1))."""
    return s * (60.0 + s * (-180.0 + 120.0 * s)) if 0.0 < s < 1.0 else 0.0


class SetPointShaper:
    """Shapes the vector (angle, p1, p2). ``reset(x)`` starts at x with no pending transition."""

    def __init__(self, angle_time: float, jump_angle: float, pressure_time: float, jump_pressure: float,
                 step_angle: float = 0.0):
        self.angle_time = angle_time
        self.jump_angle = jump_angle
        self.step_angle = step_angle or jump_angle
        self.t_changed = -1e9
        self.pressure_time = pressure_time
        self.jump_pressure = jump_pressure
        self.target = None
        self.offset0 = np.zeros(3)
        self.t0 = 0.0
        self.duration = 0.0
        self.t_last = None
        self.moving_until = -1e9  # end of the running angle transition (a step being shaped)
        self.jump_until = -1e9  # the same, kept when the target streams on after the jump
        self.rate = np.zeros(3)  # filtered rate of change of the streamed targets [unit/s]

    #: a gap longer than this ends a stream (its trend is forgotten); rate filter time constant
    STREAM_GAP_S = 0.2
    RATE_SMOOTHING_S = 0.03
    #: a target unchanged for this long is a hold: the next change is judged against step_angle
    HOLD_S = 0.05

    def reset(self, x):
        self.target = np.asarray(x, float).copy()
        self.offset0 = np.zeros(3)
        self.duration = 0.0
        self.t_last = None
        self.rate = np.zeros(3)
        self.t_changed = -1e9
        self.moving_until = self.jump_until = -1e9

    def _offset(self, t):
        if self.duration <= 0.0:
            return np.zeros(3)
        return self.offset0 * (1.0 - min_jerk((t - self.t0) / self.duration))

    def set_target(self, t: float, x):
        x = np.asarray(x, float)
        if self.target is None:
            self.reset(x)
            return
        ref = self.sample(t)
        dt = t - self.t_last if self.t_last is not None else None
        streaming = dt is not None and 0.0 < dt < self.STREAM_GAP_S
        d = x - (self.target + self.rate * dt) if streaming else x - self.target
        jump = self.step_angle if t - self.t_changed > self.HOLD_S else self.jump_angle
        if x[0] != self.target[0]:
            self.t_changed = t
        if abs(d[0]) > jump and self.angle_time > 0:
            duration = self.angle_time
            self.moving_until = max(self.moving_until, t + duration)
            self.jump_until = max(self.jump_until, t + duration)
        elif (x[0] == self.target[0] and max(abs(d[1]), abs(d[2])) > self.jump_pressure
              and self.pressure_time > 0):  # pressure-only: stiffness or method change
            duration = self.pressure_time
        else:
            duration = None  # streamed increment: keep the running transition, if any
        if duration is not None:
            remaining = self.duration - (t - self.t0) if self.duration > 0 else 0.0
            self.offset0 = ref - x
            self.t0 = t
            self.duration = max(duration, remaining)
            self.rate = np.zeros(3)
        elif streaming:
            if x[0] != self.target[0]:
                self.moving_until = -1e9  # the target itself moves: a stream (a sine's start from a hold), not a step
            a = dt / (dt + self.RATE_SMOOTHING_S)
            self.rate += a * ((x - self.target) / dt - self.rate)
        else:
            self.rate = np.zeros(3)
        self.target = x
        self.t_last = t

    def moving(self, t: float) -> bool:
        """A step is being shaped at t (the angle transition, not a pressure-only blend)."""
        return t < self.moving_until

    def jumping(self, t: float) -> bool:
        """An angle transition is under way at t, a step's or a jump's into a stream (a sine
        starting 25° away): the arm is driven hard, whether or not the target moves on."""
        return t < self.jump_until

    def acceleration(self, t: float) -> float:
        """The shaped angle's second derivative at t [rad/s²]: the minimum-jerk offset's, 0 outside a
        transition (a streamed target brings its own motion)."""
        if self.duration <= 0.0:
            return 0.0
        return float(-self.offset0[0] * min_jerk_acceleration((t - self.t0) / self.duration) / self.duration ** 2)

    def sample(self, t: float) -> np.ndarray:
        """The shaped (angle, p1, p2) at time t."""
        return self.target + self._offset(t)

