"""The outer loop of position_controller: shaped set-point → PID on the angle with observer damping
(plus the shaped step's inertial torque, fed forward) → antagonistic Δp on the feed-forward
pressures → the two muscles' pressure set-points. The integral rests while a step is shaped: it is
for the static error, and a step's tracking error wound it up into overshoot.

The pressure loop itself runs in the valve driver (control/valves.py), next to the I/O. Runs on
arrival of each sensor sample: ``update(t, phi, p1, p2)`` (gauge Pa) returns the two gauge
pressure set-points. Velocity for the damping comes from an observer of (φ, ω, d) driven by the
model torque of the measured pressures, so the encoder's quantisation is never differentiated;
``d`` lumps model errors, friction and payload. ``stop()`` (watchdog) marks the loop stopped; the
next ``update`` restarts bumplessly from the measured state (set-points = measured pressures) and
shapes its way back to the last set-point. ``update`` returns None while the torque check holds
the loop off (control/torque_check.py: the readings contradict the motion): no set-points.
"""
from __future__ import annotations

import math

from .pid import PID
from .shaping import SetPointShaper
from .torque_check import TorqueResidual


class DisturbanceObserver:
    """Luenberger observer of (φ, ω, d) for J·φ̈ = M_model + τ_gravity − b·ω + d; triple pole at
    the bandwidth. Plain floats: it runs on every sample."""

    def __init__(self, inertia: float, damping: float, bandwidth_hz: float):
        self.b = damping
        self.w = 2 * math.pi * bandwidth_hz
        self.set_inertia(inertia)
        self.phi = self.omega = self.d = 0.0
        self.t = None

    def set_inertia(self, inertia: float):
        """The modelled inertia (and the disturbance gain that scales with it); the state stays."""
        w = self.w
        self.J = inertia
        self.l1, self.l2, self.l3 = 3 * w, 3 * w * w, w ** 3 * inertia

    def reset(self, phi, torque: float = 0.0):
        """At rest at φ: the disturbance starts as what balances ``torque`` (bumpless)."""
        self.phi, self.omega, self.d = float(phi), 0.0, -float(torque)
        self.t = None

    #: longest explicit step: the gains times the step must stay well below 1 (3·ω·h at 25 Hz and
    #: 2 ms is 0.94, and a 20 ms gap in the samples made the observer diverge in the graph)
    MAX_STEP_S = 0.0005

    def update(self, t, phi, torque):
        if self.t is not None and t > self.t:
            dt = min(t - self.t, 0.05)
            n = max(1, int(math.ceil(dt / self.MAX_STEP_S)))
            h = dt / n
            ph, w, d = self.phi, self.omega, self.d
            for _ in range(n):
                e = phi - ph
                ph, w, d = (ph + h * (w + self.l1 * e),
                            w + h * ((torque - self.b * w + d) / self.J + self.l2 * e),
                            d + h * self.l3 * e)
            self.phi, self.omega, self.d = ph, w, d
        self.t = t

    def predict(self, dt: float, torque: float, stiffness: float, step: float = 0.002) -> tuple[float, float]:
        """(φ, ω) ``dt`` seconds ahead with the pressures held: torque(φ) ≈ torque − K·(φ − φ_now)
        (torque includes gravity; K the muscles' and gravity's stiffness), disturbance constant."""
        ph, w = self.phi, self.omega
        if dt <= 0.0:
            return ph, w
        n = max(1, int(math.ceil(dt / step)))
        h = dt / n
        ph0 = ph
        for _ in range(n):
            w += h * (torque - stiffness * (ph - ph0) - self.b * w + self.d) / self.J
            ph += h * w
        return ph, w


class Controller:
    """``actuator``: RotaryActuator (p_max, and the model for the observer); ``p``: a dict
    validated against CONTROLLER_PARAMS."""

    def __init__(self, actuator, p: dict):
        self.act = actuator
        self.p = dict(p)
        self.p_max = actuator.p_max
        self.shaper = SetPointShaper(p["shaping.time"], p["shaping.jump_angle"], p["shaping.pressure_time"],
                                     p["shaping.jump_pressure"], p["shaping.step_angle"])
        self.pid = PID(p["pid.kp"], p["pid.ki"], p["pid.kd"], p["pid.derivative_filter"],
                       p["pid.integral_limit"], p["pid.output_limit"], p["pid.integral_band"],
                       p["pid.deadband"], p["pid.settled_band"])
        self.observer = None
        self.torque_check = TorqueResidual(threshold=p["torque_check.threshold"], window=p["torque_check.window"],
                                           settle=p["torque_check.settle"])
        self._pause_check = False  # at the next update: a payload change (a start pauses it itself)
        self._set_payload(p["payload_kg"])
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

    @property
    def feedforward_enabled(self) -> bool:
        return self.p["feedforward.enabled"]

    def set_param(self, name: str, value):
        """Run-time change (feedforward.enabled, payload_kg)."""
        self.p[name] = value
        if name == "payload_kg":
            self._set_payload(value)
            self._pause_check = True  # the observer re-converges on the new load

    def _set_payload(self, payload_kg: float):
        """The assumed payload sets the observer's inertia and scales the damping gain with it:
        ``pid.kd`` is the gain at the rig file's payload. The arm's mode is ≈ 13 Hz without payload
        and ≈ 6 Hz with 0.2 kg: one kd for both made the light arm oscillate (headless, every plant
        variant), kd ∝ inertia kept it stable from 0 to 0.5 kg."""
        ld = self.act.load
        self.payload = ld.payload_kg if payload_kg < 0 else payload_kg
        inertia = ld.arm_inertia_kgm2 + self.payload * ld.arm_length_m ** 2
        nominal = ld.arm_inertia_kgm2 + ld.payload_kg * ld.arm_length_m ** 2
        self.pid.kd = self.p["pid.kd"] * inertia / nominal
        if self.observer is None:
            self.observer = DisturbanceObserver(inertia, self.p["observer.damping"], self.p["observer.bandwidth"])
        else:  # the running estimate stays
            self.observer.set_inertia(inertia)

    def set_point(self, t: float, angle: float, p1: float, p2: float, passive_muscle: int = 0):
        """A new (valid) set-point: target angle [rad] and feed-forward gauge pressures [Pa]."""
        p1 = min(max(p1, 0.0), self.p_max)
        p2 = min(max(p2, 0.0), self.p_max)
        if (float(angle), p1, p2) == self.set_point_value and int(passive_muscle) == self.passive:
            return  # re-published unchanged: no news (as an increment of 0 it would reset the trends)
        self._track_rate(t, float(angle), p1, p2)
        self.set_point_value = (float(angle), p1, p2)
        self.passive = int(passive_muscle)
        if self.running:
            self.shaper.set_target(t, self.set_point_value)

    def _track_rate(self, t, angle, p1, p2, smoothing=0.03):
        """Low-passed rate of the feed-forward pressures; a jump (shaped separately) resets it."""
        last, prev = self._sp_last, self.set_point_value
        self._sp_last = (t, p1, p2)
        if (last is None or prev is None or abs(angle - prev[0]) > self.p["shaping.jump_angle"]
                or (angle == prev[0] and max(abs(p1 - prev[1]), abs(p2 - prev[2])) > self.p["shaping.jump_pressure"])):
            self._sp_rate = (0.0, 0.0)  # a jump is shaped, not led (a lead on it kicked the arm)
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

    def stop(self):
        """The loop is stopped (stale data); the next update restarts bumplessly."""
        self.running = False

    def _start(self, t, phi, p1, p2):
        self.shaper.reset((phi, p1, p2))
        self.pid.reset(phi, t)
        self.observer.reset(phi, float(self.act.torque(p1, p2, phi) + self.act.load_torque(phi, self.payload)))
        self.torque_check.pause(t)
        self.running = True
        if self.set_point_value is not None:
            self.shaper.set_target(t, self.set_point_value)

    @property
    def held_off(self) -> bool:
        """The torque check holds the loop off: no set-points."""
        return self.torque_check.tripped

    def _check_torque(self, t, phi, p1, p2, t_ahead, g1, g2) -> bool:
        """The torque check on this sample (the observer updated; ``g1``/``g2`` each muscle's
        N·m per Pa): True while it holds the loop off; when it lets go, the loop starts again from
        the measured state."""
        if self._pause_check:
            self.torque_check.pause(t)
            self._pause_check = False
        ob, was = self.observer, self.torque_check.tripped
        if self.torque_check.update(t, ob.d, self.shaper.jumping(t_ahead), g1, g2):
            self.disturbance = ob.d  # observing only: the valve driver closes all valves after its command timeout
            return True
        if was:
            self._start(t, phi, p1, p2)
        return False

    def update(self, t: float, phi: float, p1: float, p2: float, torque: float | None = None,
               now: float | None = None) -> tuple[float, float] | None:
        """Gauge pressure set-points [Pa] for a sensor sample taken at ``t`` and acted on at ``now``
        (default ``t``); ``torque``: the model torque of the measured pressures (computed here when
        None). The observer's state is predicted from the sample's time to ``now`` plus
        ``prediction.horizon`` (the rest of the way to the valves), so a late sample is acted on
        as it stands then, not as it was."""
        if not self.running:
            self._start(t, phi, p1, p2)
        now = t if now is None else max(now, t)
        ahead = now - t + self.p["prediction.horizon"]
        act = self.act
        k1, k2 = act.contractions(phi)
        m1, m2 = float(act.muscle.g(k1)), float(act.muscle.g(k2))  # N per Pa of each muscle
        if torque is None:
            torque = float(act.torque(p1, p2, phi))
        ob = self.observer
        gravity = float(act.load_torque(phi, self.payload))
        ob.update(t, phi, torque + gravity)
        if self._check_torque(t, phi, p1, p2, t + ahead, act.r * m1, act.r * m2):
            return None
        ref, f1, f2 = self.shaper.sample(t + ahead)
        if not self.feedforward_enabled:
            f1 = f2 = 0.5 * (f1 + f2)
        else:
            l1, l2 = self._lead(t)
            f1, f2 = f1 + l1, f2 + l2
        gain = act.r * (m1 + m2)  # N·m per Pa of dp
        extra, velocity, phi_c = 0.0, None, phi
        if self.p["observer.enabled"]:
            if ahead > 0.0:
                k = float(act.stiffness(p1, p2, phi) + act.load_stiffness(phi, self.payload))
                phi_c, velocity = ob.predict(ahead, torque + gravity, k)
            else:
                phi_c, velocity = ob.phi, ob.omega
            self.disturbance = ob.d
            extra = -self.p["observer.compensation"] * ob.d / gain
        # the torque the shaped step's acceleration needs, fed forward: the PID answers only what the model misses
        extra += self.p["feedforward.inertia"] * self.observer.J * self.shaper.acceleration(t + ahead) / gain
        integrate = self.p["pid.integrate_while_shaping"] or not self.shaper.moving(t + ahead)
        dp = self.pid.update(t + ahead, ref, phi_c, extra, velocity, integrate)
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
        self.ref, self.pressure_set_points, self.dp = float(ref), (s1c, s2c), dp
        return s1c, s2c
