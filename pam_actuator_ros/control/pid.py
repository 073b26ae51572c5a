"""PID on the arm angle with the output in Pa (the antagonistic pressure difference).

Derivative on the velocity error (an observer's velocity, or the filtered derivative): the
reference (already shaped, so smooth) and the measurement go through the same first-order filter,
so kd damps the arm's lightly damped mechanical mode (≈ 5.7 Hz at 20 N·m/rad) without braking the
shaped motion the feed-forward drives, and encoder quantisation is smoothed; anti-windup by
conditional integration (only near the target, and not further into a saturated output) plus an
integral clamp; ``reset(phi)`` starts bumplessly (zero output).
"""
from __future__ import annotations

import math


class PID:
    def __init__(self, kp: float, ki: float, kd: float, derivative_filter: float, integral_limit: float,
                 output_limit: float, integral_band: float = math.inf, deadband: float = 0.0,
                 settled_band: float = 0.0):
        self.kp, self.ki, self.kd = kp, ki, kd
        self.tau = derivative_filter
        self.i_lim, self.u_lim, self.band = integral_limit, output_limit, integral_band
        self.deadband = deadband
        self.settled_band = settled_band
        self.reset(0.0, None)

    def reset(self, phi: float, t: float | None, integral: float = 0.0):
        self.integral = integral
        self.phi_f = phi
        self.ref_f = None
        self.vel = 0.0
        self.ref_vel = 0.0
        self.t = t
        self.saturated = 0  # +1 / -1 when the last output hit a limit (in that direction)
        self.settled = False  # within settled_band since: the integral holds until twice that

    def update(self, t: float, ref: float, phi: float, extra: float = 0.0, velocity: float | None = None,
               integrate: bool = True) -> float:
        """Output dp [Pa]; ``extra`` (e.g. the observer's compensation) is added before the
        output limit so the anti-windup sees the total; ``velocity`` (an observer's) replaces
        the filtered derivative of the measured angle in the damping term; ``integrate`` false
        holds the integral where it is."""
        dt = 0.0 if self.t is None else max(t - self.t, 0.0)
        self.t = t
        if self.ref_f is None:
            self.ref_f = ref  # bumpless: no reference velocity on the first sample
        if dt > 0.0:
            a = dt / (self.tau + dt)
            phi_f_new = self.phi_f + a * (phi - self.phi_f)
            self.vel = (phi_f_new - self.phi_f) / dt
            self.phi_f = phi_f_new
            ref_f_new = self.ref_f + a * (ref - self.ref_f)
            self.ref_vel = (ref_f_new - self.ref_f) / dt
            self.ref_f = ref_f_new
        if velocity is not None:
            self.vel = velocity
        e = ref - phi
        if self.settled_band > 0.0:
            if abs(e) <= self.settled_band:
                self.settled = True
            elif abs(e) > 2.0 * self.settled_band:
                self.settled = False
        integrate = integrate and not self.settled
        # within the dead band the error counts as zero: one valve pulse moves the arm by about
        # as much as the accuracy asked for, so chasing the last 0.1° only makes a limit cycle
        e = 0.0 if abs(e) <= self.deadband else e - math.copysign(self.deadband, e)
        if integrate and dt > 0.0 and abs(e) < self.band and not (self.saturated * e > 0):
            self.integral = min(max(self.integral + self.ki * e * dt, -self.i_lim), self.i_lim)
        u = self.kp * e + self.integral + self.kd * (self.ref_vel - self.vel) + extra
        self.saturated = 1 if u > self.u_lim else (-1 if u < -self.u_lim else 0)
        return min(max(u, -self.u_lim), self.u_lim)

    def hold_saturation(self, direction: int):
        """Tell the PID that the pressures (not dp itself) saturated in ``direction``."""
        if direction:
            self.saturated = direction
