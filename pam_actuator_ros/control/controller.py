"""The position controller: shaped set-point → PID (+ optional observer) → antagonistic Δp on
the feed-forward pressures → per-muscle pressure regulators → valve bits.

Runs on arrival of each sensor sample: ``update(t, phi, p1, p2)`` (gauge Pa) returns the
valves/command bits. ``stop()`` (watchdog) closes everything; the next ``update`` restarts
bumplessly from the measured state and shapes its way back to the last set-point.
"""
from __future__ import annotations

import math

import numpy as np

from .pid import PID
from .plausibility import PressurePlausibility
from .shaping import SetPointShaper
from .valves import bits_of, make_regulator, safe_bits


class DisturbanceObserver:
    """Luenberger observer of (φ, ω, d) for J·φ̈ = M_model + τ_gravity − b·ω + d; d lumps model
    errors, friction and unknown payload. Triple pole at the bandwidth."""

    def __init__(self, inertia: float, damping: float, bandwidth_hz: float):
        self.J, self.b = inertia, damping
        w = 2 * math.pi * bandwidth_hz
        self.l1, self.l2, self.l3 = 3 * w, 3 * w * w, w ** 3 * inertia
        self.x = None
        self.t = None

    def reset(self, phi):
        self.x = np.array([phi, 0.0, 0.0])
        self.t = None

    def update(self, t, phi, torque) -> float:
        if self.x is None:
            self.reset(phi)
        if self.t is not None and t > self.t:
            dt = min(t - self.t, 0.02)
            ph, w, d = self.x
            e = phi - ph
            ph += dt * (w + self.l1 * e)
            w += dt * ((torque - self.b * w + d) / self.J + self.l2 * e)
            d += dt * self.l3 * e
            self.x = np.array([ph, w, d])
        self.t = t
        return float(self.x[2])


class Controller:
    """``actuator``: RotaryActuator (p_max, and the model for the observer); ``p``: a dict
    validated against CONTROLLER_PARAMS."""

    def __init__(self, actuator, p: dict):
        self.act = actuator
        self.p = dict(p)
        self.p_max = actuator.p_max
        self.shaper = SetPointShaper(p["shaping.time"], p["shaping.jump_angle"], p["shaping.pressure_time"],
                                     p["shaping.jump_pressure"])
        self.pid = PID(p["pid.kp"], p["pid.ki"], p["pid.kd"], p["pid.derivative_filter"],
                       p["pid.integral_limit"], p["pid.output_limit"], p["pid.integral_band"],
                       p["pid.deadband"])
        self.regulators = [make_regulator(p, self.p_max), make_regulator(p, self.p_max)]
        self.plausibility = PressurePlausibility(self.p_max, p["plausibility.timeout"], p["plausibility.min_change"],
                                                 p["plausibility.margin"], p["plausibility.retry"])
        ld = actuator.load
        self.observer = DisturbanceObserver(ld.arm_inertia_kgm2 + ld.payload_kg * ld.arm_length_m ** 2,
                                            p["observer.damping"], p["observer.bandwidth"])
        self.set_point_value = None  # last valid (angle, p1, p2), gauge Pa
        self._sp_last = None  # (t, p1, p2) of the last set-point, for its rate of change
        self._sp_rate = (0.0, 0.0)  # filtered dp1/dt, dp2/dt of the set-points [Pa/s]
        self.passive = 0
        self.running = False
        # telemetry of the last update
        self.ref = math.nan
        self.pressure_set_points = (math.nan, math.nan)
        self.dp = 0.0
        self.disturbance = 0.0
        self.bits = 0

    @property
    def feedforward_enabled(self) -> bool:
        return self.p["feedforward.enabled"]

    def set_param(self, name: str, value):
        """Run-time change (only feedforward.enabled is meaningful while running)."""
        self.p[name] = value

    def set_point(self, t: float, angle: float, p1: float, p2: float, passive_muscle: int = 0):
        """A new (valid) set-point: target angle [rad] and feed-forward gauge pressures [Pa]."""
        p1 = min(max(p1, 0.0), self.p_max)
        p2 = min(max(p2, 0.0), self.p_max)
        self._track_rate(t, float(angle), p1, p2)
        self.set_point_value = (float(angle), p1, p2)
        self.passive = int(passive_muscle)
        if self.running:
            self.shaper.set_target(t, self.set_point_value)

    def _track_rate(self, t, angle, p1, p2, smoothing=0.03):
        """Low-passed rate of the feed-forward pressures; a jump (shaped separately) resets it."""
        last, prev = self._sp_last, self.set_point_value
        self._sp_last = (t, p1, p2)
        if last is None or prev is None or abs(angle - prev[0]) > self.p["shaping.jump_angle"]:
            self._sp_rate = (0.0, 0.0)
            return
        dt = t - last[0]
        if not 1e-4 < dt < 0.1:
            self._sp_rate = (0.0, 0.0)
            return
        a = dt / (dt + smoothing)
        r1, r2 = self._sp_rate
        self._sp_rate = (r1 + a * ((p1 - last[1]) / dt - r1), r2 + a * ((p2 - last[2]) / dt - r2))

    def _lead(self, t) -> tuple[float, float]:
        lead = self.p["feedforward.lead"]
        if lead <= 0 or self._sp_last is None or t - self._sp_last[0] > 0.1:  # set-points stopped
            return 0.0, 0.0
        return lead * self._sp_rate[0], lead * self._sp_rate[1]

    def stop(self) -> int:
        """All valves closed; the next update restarts bumplessly."""
        self.running = False
        for r in self.regulators:
            r.reset()
        self.bits = 0
        return 0

    def _start(self, t, phi, p1, p2):
        self.shaper.reset((phi, p1, p2))
        self.pid.reset(phi, t)
        self.observer.reset(phi)
        for r in self.regulators:
            r.reset()
        self.plausibility.reset()
        self.running = True
        if self.set_point_value is not None:
            self.shaper.set_target(t, self.set_point_value)

    def update(self, t: float, phi: float, p1: float, p2: float) -> int:
        if not self.running:
            self._start(t, phi, p1, p2)
        ref, f1, f2 = self.shaper.sample(t)
        if not self.feedforward_enabled:
            f1 = f2 = 0.5 * (f1 + f2)
        else:
            l1, l2 = self._lead(t)
            f1, f2 = f1 + l1, f2 + l2
        extra = 0.0
        k1, k2 = self.act.contractions(phi)
        gain = self.act.r * float(self.act.muscle.g(k1) + self.act.muscle.g(k2))  # N·m per Pa of dp
        if self.p["observer.enabled"]:
            torque = float(self.act.torque(p1, p2, phi) + self.act.load_torque(phi))
            self.disturbance = self.observer.update(t, phi, torque)
            extra = -self.disturbance / gain
        dp = self.pid.update(t, ref, phi, extra)
        if self.passive == 1:
            c1, c2 = 0.0, -2.0 * dp
        elif self.passive == 2:
            c1, c2 = 2.0 * dp, 0.0
        else:
            c1, c2 = dp, -dp
        s1, s2 = f1 + c1, f2 + c2
        # torque before sum: what one muscle cannot take, the other takes; if both saturate the
        # PID stops integrating in that direction
        for _ in range(2):
            if s1 > self.p_max:
                s2 -= s1 - self.p_max
                s1 = self.p_max
            elif s1 < 0.0:
                s2 -= s1
                s1 = 0.0
            if s2 > self.p_max:
                s1 -= s2 - self.p_max
                s2 = self.p_max
            elif s2 < 0.0:
                s1 -= s2
                s2 = 0.0
        s1c, s2c = min(max(s1, 0.0), self.p_max), min(max(s2, 0.0), self.p_max)
        if (s1c - s2c) < (f1 + c1) - (f2 + c2) - 1.0:
            self.pid.hold_saturation(1)
        elif (s1c - s2c) > (f1 + c1) - (f2 + c2) + 1.0:
            self.pid.hold_saturation(-1)
        a1 = self.regulators[0].update(t, s1c, p1)
        a2 = self.regulators[1].update(t, s2c, p2)
        # a muscle whose pressure does not follow its valves is no longer driven (over-pressure
        # venting stays: the regulator vents above pressure_limit whatever the check says)
        c1, c2 = self.plausibility.update(t, (a1, a2), (p1, p2))
        for i, (a, c, p) in enumerate(((a1, c1, p1), (a2, c2, p2))):
            if c != a and p <= self.p["pressure_limit"]:
                self.regulators[i].reset()
        a1 = a1 if p1 > self.p["pressure_limit"] else c1
        a2 = a2 if p2 > self.p["pressure_limit"] else c2
        self.ref, self.pressure_set_points, self.dp = float(ref), (s1c, s2c), dp
        self.bits = safe_bits(bits_of(a1, a2))
        return self.bits

    @property
    def valve_openings(self) -> tuple[int, int]:
        return tuple(r.openings for r in self.regulators)
