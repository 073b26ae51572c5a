"""Torque residual: pressure readings that the arm's motion contradicts.

The controller's observer estimates the disturbance ``d``: the torque that, added to the model
torque of the *measured* pressures and to the gravity of the payload it was told, explains how the
arm moves. Where the muscles follow the model, ``d`` is friction and the model's error: a fraction
of a N·m. A reading off by ``b`` on muscle ``i`` puts its torque into ``d``: ``d = −∂τ/∂p₁·b₁``
(muscle 1 pulls towards +φ) or ``d = +∂τ/∂p₂·b₂``, 1.0–1.8 N·m for 30 kPa over ±0.5 rad. This is
the check that sees a bias the reading-step check cannot: one that crept in, one present before
the driver started, or any bias where the samples' times are not known (real time over a bridge).

A torque alone does not say *which* transducer is off (muscle 1 reading high looks like muscle 2
reading low), nor tell a bias from a load nobody announced (a payload the controller was not told
of, a hand on the arm): the message names both readings' candidate offsets and the load, and the
reaction is the one that is safe for all of them: no pressure commands (the valve driver closes
every valve after its command timeout). Judged on samples where the observer's estimate is the
torque balance, not its transient: no shaped step under way, the arm's speed (|ω| low-passed over
``SPEED_TAU_S``) below ``max_velocity``, ``settle`` seconds after a (re)start or a payload change.
``d`` beyond ``threshold`` with one sign over ``hold`` seconds of samples all judged trips it (a
sample not judged starts the run again: the momentary stillness at the turning points of a
swinging arm, headless on `plant_id_high`, added up to a false trip; the speed is filtered since
the valves' pulses jiggle a held arm past 0.3 rad/s for a sample now and then); back within half
the threshold for ``hold`` seconds clears it (the controller keeps observing while it holds off: with
the valves closed the residual of a bias stays, that of a passing load goes). Pure: time is an
argument.
"""
from __future__ import annotations

import math


class TorqueResidual:
    """``threshold``: N·m of residual torque that is no longer friction and model error;
    ``hold``: seconds beyond it (one sign) to trip, and back within half of it to clear;
    ``max_velocity``: arm speed [rad/s] above which a sample is not judged; ``settle``: seconds after a
    (re)start or a payload change that are not judged (the observer converging)."""

    #: the time constant of the arm's speed the samples are judged on [s]
    SPEED_TAU_S = 0.1

    def __init__(self, *, threshold: float, hold: float, max_velocity: float, settle: float):
        self.threshold, self.hold, self.max_velocity, self.settle = threshold, hold, max_velocity, settle
        self.enabled = threshold > 0.0
        self.tripped = False
        self.trips = 0  # since start
        self.residual = 0.0  # the last judged d [N·m]
        self.offsets = (math.nan, math.nan)  # the readings' candidate offsets [Pa] at the trip
        self._since = None  # (t, sign) of the run of judged samples beyond (or, tripped, within) the bound
        self._quiet_until = -math.inf
        self._speed = 0.0  # |ω| low-passed [rad/s]
        self._t = None

    def pause(self, t: float):
        """A (re)start or a payload change at ``t``: the next ``settle`` seconds are not judged."""
        self._quiet_until = t + self.settle
        if not self.tripped:
            self._since = None

    def update(self, t: float, d: float, omega: float, shaping: bool, g1: float, g2: float) -> bool:
        """One sample: ``d`` the observer's disturbance [N·m], ``omega`` its velocity [rad/s],
        ``shaping`` a step under way, ``g1``/``g2`` |∂τ/∂p| of each muscle [N·m/Pa]. Returns whether
        the check holds the loop off (tripped)."""
        if not self.enabled or not (math.isfinite(d) and math.isfinite(omega)):
            return self.tripped
        if self._t is not None and t > self._t:
            a = min(1.0, (t - self._t) / self.SPEED_TAU_S)
            self._speed += a * (abs(omega) - self._speed)
        self._t = t
        if t < self._quiet_until or shaping or self._speed > self.max_velocity:
            self._since = None  # judged in unbroken runs only: the turning points of a swing are no hold
            return self.tripped
        self.residual = d
        if not self.tripped:
            sign = math.copysign(1.0, d) if abs(d) > self.threshold else 0.0
            if sign == 0.0 or self._since is None or self._since[1] != sign:
                self._since = (t, sign) if sign else None
            elif t - self._since[0] >= self.hold:
                self.tripped, self._since = True, None
                self.trips += 1
                self.offsets = (-d / g1 if g1 > 0 else math.nan, d / g2 if g2 > 0 else math.nan)
        else:
            if abs(d) > 0.5 * self.threshold:
                self._since = None
            elif self._since is None:
                self._since = (t, 0.0)
            elif t - self._since[0] >= self.hold:
                self.tripped, self._since = False, None
        return self.tripped

    def message(self) -> str:
        b1, b2 = (b / 1e3 for b in self.offsets)
        return (f"the arm's motion contradicts the pressure readings by {self.residual:+.2f} N·m: muscle 1's reading "
                f"off by {b1:+.0f} kPa, or muscle 2's by {b2:+.0f} kPa, or a load the controller was not told of: "
                "no pressure commands (the valve driver closes all valves) until it is gone")
