"""The plant: valves → muscle pressures → forces → pulley, arm and load; sensors on top.

Physics (SI, pressures gauge at the API, absolute inside):

* Valves: four 2/2 on/off valves (bit0 m1 inlet, bit1 m1 outlet, bit2 m2 inlet, bit3 m2 outlet).
  A command takes effect after ``switching_delay_s`` (pure delay; a pulse shorter than the delay
  is delayed, not lost). Mass flow after ISO 6358:
  q = C·ρ0·p_up·√(T0/T_up)·ψ, ψ = 1 if p_down/p_up ≤ b else √(1 − ((p_down/p_up − b)/(1 − b))²),
  ρ0 = 1.185 kg/m³, T0 = 293.15 K (ANR, ISO 8778). Flow is bidirectional (a lost supply drains
  an open inlet). Inlet and outlet open together is modelled as it is physically (air passes
  through); the plant never forbids a valve state, the valve driver must.
* Muscle volume: ideal McKibben braid with thread length b_t = l0/cos θ0:
  V(l) = π/4·D²·l = (b_t² − l²)·l/(4π n²), scaled so V(l0) = rest_volume_per_length·l0, plus the
  dead volume; l = l0·(1 − κ). θ0 = 30° gives V(κ = 25 %) ≈ 1.73·V(rest) (diameter 20 → 30 mm).
* Pressure: polytropic, dp/dt = n/V·(R·T_s·q − p·dV/dt). The volume term is applied exactly
  (p·Vⁿ constant over a step), the flow term by explicit sub-steps clamped so a step never
  overshoots the pressure of the port it flows from (this is what keeps the stiff near-equal
  pressure end of ψ stable). The air mass m is integrated alongside (Δm = V·Δp_flow/(n·R·T_s)).
* Force: the static model F(p, κ) of the muscle file (clamped 0 … F_max: a slack muscle pulls
  nothing), torque r·(F1 − F2) with κ from RotaryActuator.contractions; gravity
  RotaryActuator.load_torque (with the current payload); J = arm inertia + payload·L².
* Friction: viscous b·ω plus Coulomb with a Karnopp stiction band; hard inelastic end stops at
  the muscles' contraction limits (±rig.stroke_angle_rad).
* Integration: fixed step h = 1/physics_rate_hz, semi-implicit Euler for the arm; plain floats
  and ``math`` in the hot loop (the model's numpy functions are used to cross-check it in tests).
* Sensors: Gaussian pressure noise, transducer ADC quantisation (full scale ↔ counts, INT16:
  noise around ambient may read slightly negative, as a real transducer does; clipped at the top
  of the scale), single-turn encoder quantised to counts_per_rev. Noise comes from ``random.Random(seed)``:
  the same seed and the same calls give the same numbers.

API::

    plant = Plant(actuator, params, seed=None)   # seed None → params.seed
    plant.reset(phi=0.0, omega=0.0, p1=0.0, p2=0.0)  # gauge Pa; valves closed; t unchanged
    plant.set_valves(bits, at=None) # commanded bits, effective the switching delay after at (default now)
    plant.advance(dt)               # integrate dt seconds (whole physics steps, remainder carried)
    plant.state                     # PlantState(t, phi, omega, p1, p2, torque, valves, m1, m2)
    plant.measure()                 # Measurement (noisy absolute pressures, encoder counts/angle)
    plant.t, plant.command, plant.effective_valves(), plant.volume(kappa), plant.muscle_torque(phi, p1, p2)
    plant.valve_log = deque()       # optional: every switch by a command, as (t, valves in force)
    plant.payload_kg = 0.5          # payload change at run time
    plant.external_torque_nm = 0.0  # extra constant disturbance torque on the shaft
    plant.faults = PlantFaults(...) # fault injection (see PlantFaults)
    simulate(plant, duration_s, controller, control_rate_hz) → dict of numpy arrays
"""
from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional

import numpy as np

from ..model import RotaryActuator
from ..pneumatics import R_AIR, RHO0, T0  # the formulas' one home, shared with the regulator
from .params import PlantParams


class PlantState(NamedTuple):
    """Ground truth. Pressures gauge [Pa]; ``valves`` = bits actually open (delay, faults)."""

    t: float
    phi: float
    omega: float
    p1: float
    p2: float
    torque: float  # muscle torque r·(F1 − F2) [N·m]
    valves: int
    m1: float  # air mass [kg]
    m2: float


class Measurement(NamedTuple):
    """What the transducers and the encoder report at ``t``.

    ``p1_abs``/``p2_abs`` [Pa absolute] are the ADC readings converted back (noise + quantisation);
    ``p1_raw``/``p2_raw`` the ADC counts. A dropped-out transducer reads raw 0 (0 V: atmospheric),
    indistinguishable from a vented muscle except by plausibility. ``encoder_counts`` is the
    single-turn absolute position 0 … counts_per_rev − 1 (zero offset added, wraps, as
    bus.codec.EncoderScale); ``angle`` [rad] the quantised angle; on encoder loss both freeze at the
    last value and ``encoder_ok`` is False.
    """

    t: float
    p1_abs: float
    p2_abs: float
    p1_raw: int
    p2_raw: int
    encoder_counts: int
    angle: float
    encoder_ok: bool


@dataclass
class PlantFaults:
    """Injected faults; assign a new instance (or change fields) at any time.

    Bits of ``valve_stuck_open``/``valve_stuck_closed`` are the valve bits (stuck closed wins).
    ``leak_*`` are ISO 6358 conductances [m³/(s·Pa)] from the muscle to atmosphere.
    """

    pressure_dropout_1: bool = False
    pressure_dropout_2: bool = False
    pressure_bias_1_pa: float = 0.0
    pressure_bias_2_pa: float = 0.0
    encoder_loss: bool = False
    valve_stuck_open: int = 0
    valve_stuck_closed: int = 0
    leak_1_m3_s_pa: float = 0.0
    leak_2_m3_s_pa: float = 0.0
    supply_loss: bool = False


class Plant:
    def __init__(self, actuator: RotaryActuator, params: PlantParams | None = None, seed: Optional[int] = None):
        self.actuator = actuator
        self.params = params = params or PlantParams()
        self._rng = random.Random(params.seed if seed is None else seed)
        rig, load, m = actuator.rig, actuator.load, actuator.muscle
        pn, vp = params.pneumatics, params.valves
        self.h = 1.0 / params.physics_rate_hz
        self.payload_kg = load.payload_kg
        self.external_torque_nm = 0.0
        self.faults = PlantFaults()
        self.atm = rig.atmospheric_pressure_pa
        self.phi_limit = rig.stroke_angle_rad
        self.rest_volume_m3 = pn.rest_volume_per_length_m2 * rig.rest_length_m
        self._beta2 = 1.0 / math.cos(math.radians(pn.braid_angle_rest_deg)) ** 2
        self._coef = (m.a1, m.a2, m.a3, m.a4, m.a5, m.a6, m.max_force)
        self._delay = vp.switching_delay_s
        self._queue: deque = deque()
        self._cmd = 0  # commanded bits (before the delay)
        self._eff_cmd = 0  # commanded bits after the delay (before stuck faults)
        #: a deque, or None: every switch of the valves by a command is appended as (t, valves in
        #: force), so a reader that polls ``state`` less often than the valves switch misses none
        self.valve_log: deque | None = None
        self._steps = 0  # physics steps done; t = steps·h (no drift)
        self._t_req = 0.0  # time requested by advance()
        self._last_enc = None
        self._k = self._constants()
        self._sensor_setup()
        self.reset()

    # --- geometry ------------------------------------------------------------------------
    def volume(self, kappa: float) -> float:
        """Chamber plus dead volume [m³] at contraction κ (fraction)."""
        u = 1.0 - kappa
        return self.rest_volume_m3 * (self._beta2 - u * u) * u / (self._beta2 - 1.0) + \
            self.params.pneumatics.dead_volume_m3

    @property
    def t(self) -> float:
        return self._steps * self.h

    @property
    def inertia(self) -> float:
        ld = self.actuator.load
        return ld.arm_inertia_kgm2 + self.payload_kg * ld.arm_length_m ** 2

    # --- state -----------------------------------------------------------------------------
    def reset(self, phi: float = 0.0, omega: float = 0.0, p1: float = 0.0, p2: float = 0.0):
        """Put the arm at φ/ω with gauge pressures p1, p2 (air at supply temperature), valves closed."""
        for v in (phi, omega, p1, p2):
            if not math.isfinite(v):
                raise ValueError("reset values must be finite")
        self.phi = max(-self.phi_limit, min(self.phi_limit, float(phi)))
        self.omega = float(omega)
        self.pa1 = max(float(p1) + self.atm, 1.0)
        self.pa2 = max(float(p2) + self.atm, 1.0)
        k1, k2 = self._kappas(self.phi)
        rt = R_AIR * self.params.pneumatics.supply_temperature_k
        self.m1 = self.pa1 * self.volume(k1) / rt
        self.m2 = self.pa2 * self.volume(k2) / rt
        self._queue.clear()
        self._cmd = self._eff_cmd = 0

    def _kappas(self, phi):
        rig = self.actuator.rig
        d = rig.pulley_radius_m * phi / rig.rest_length_m
        return rig.setup_contraction + d, rig.setup_contraction - d

    def _force(self, p_gauge: float, kappa: float) -> float:
        a1, a2, a3, a4, a5, a6, fmax = self._coef
        pk = p_gauge * 1e-3
        k = kappa * 100.0
        f = (a1 * pk + a2) * math.exp(a3 * k) + a4 * k * pk + a5 * pk + a6
        return 0.0 if f < 0.0 else (fmax if f > fmax else f)

    def muscle_torque(self, phi: float, p1: float, p2: float) -> float:
        """r·(F1 − F2) [N·m] for gauge pressures (the plant's own scalar force evaluation)."""
        k1, k2 = self._kappas(phi)
        return self.actuator.r * (self._force(p1, k1) - self._force(p2, k2))

    @property
    def command(self) -> int:
        """Bits last commanded (before the switching delay)."""
        return self._cmd

    def effective_valves(self) -> int:
        f = self.faults
        return ((self._eff_cmd | f.valve_stuck_open) & ~f.valve_stuck_closed) & 0xF

    @property
    def state(self) -> PlantState:
        p1, p2 = self.pa1 - self.atm, self.pa2 - self.atm
        return PlantState(self._steps * self.h, self.phi, self.omega, p1, p2,
                          self.muscle_torque(self.phi, p1, p2), self.effective_valves(), self.m1, self.m2)

    # --- inputs ----------------------------------------------------------------------------
    def set_valves(self, bits: int, at: float | None = None):
        """Command the four valves (bits as valves/command); effective the switching delay after
        ``at``, the plant time the command reached the valves (default now; a command learnt of
        late — an emulated I/O module whose thread ran late — acts when the delay after it ends,
        or now if that has passed, never earlier than commands before it)."""
        bits = int(bits) & 0xF
        if bits == self._cmd:
            return
        self._cmd = bits
        due = self.t + self._delay if at is None else max(self.t, at + self._delay)
        if self._queue:
            due = max(due, self._queue[-1][0])
        if due <= self.t:
            self._eff_cmd = bits
            if self.valve_log is not None:
                self.valve_log.append((self.t, self.effective_valves()))
        else:
            self._queue.append((due, bits))

    # --- integration -----------------------------------------------------------------------
    def advance(self, dt: float):
        """Integrate ``dt`` seconds in fixed physics steps; a fractional remainder is carried over."""
        if not dt > 0.0 or not math.isfinite(dt):
            return
        self._t_req += dt
        n_target = int(self._t_req / self.h + 1e-9)
        n = n_target - self._steps
        if n > 0:
            self._run(n)

    def _constants(self):
        """Everything the hot loop needs that only the parameters determine (computed once)."""
        prm = self.params
        pn, vp, mech = prm.pneumatics, prm.valves, prm.mechanics
        rig = self.actuator.rig
        tfac = RHO0 * math.sqrt(T0 / pn.supply_temperature_k)
        return (self.h, self._coef, rig.pulley_radius_m, rig.pulley_radius_m / rig.rest_length_m * 100.0,
                rig.setup_contraction * 100.0, self.phi_limit, self.atm, pn.supply_pressure_pa,
                pn.polytropic_index, pn.polytropic_index * R_AIR * pn.supply_temperature_k,
                vp.critical_pressure_ratio, tfac, vp.inlet_conductance_m3_s_pa * tfac,
                vp.outlet_conductance_m3_s_pa * tfac, self.rest_volume_m3 / (self._beta2 - 1.0), self._beta2,
                pn.dead_volume_m3, mech.viscous_friction_nms_rad, mech.coulomb_friction_nm,
                mech.stiction_velocity_rad_s, prm.pneumatic_substeps)

    def _run(self, n: int):
        # locals for speed: this is the hot loop
        (h, coef, r, r_l0_pct, ksu_pct, lim, atm, psup_g, n_poly, k_dp, b, tfac, c_in, c_out, v0, beta2,
         vdead, bv, tc, vs, nsub) = self._k
        a1, a2, a3, a4, a5, a6, fmax = coef
        exp, sqrt, sin = math.exp, math.sqrt, math.sin
        f = self.faults
        ld = self.actuator.load
        psup = atm if f.supply_loss else atm + psup_g
        c_l1 = f.leak_1_m3_s_pa * tfac
        c_l2 = f.leak_2_m3_s_pa * tfac
        one_b = 1.0 - b
        m_grav = (self.payload_kg * ld.arm_length_m + ld.arm_mass_kg * ld.arm_com_m) * ld.gravity_m_s2
        inv_j = 1.0 / (ld.arm_inertia_kgm2 + self.payload_kg * ld.arm_length_m ** 2)
        tau_ext = self.external_torque_nm
        hs = h / nsub
        queue = self._queue
        stuck_open, stuck_closed = f.valve_stuck_open, f.valve_stuck_closed

        phi, omega, pa1, pa2, m1, m2 = self.phi, self.omega, self.pa1, self.pa2, self.m1, self.m2
        eff_cmd = self._eff_cmd
        steps = self._steps
        e_su = exp(a3 * ksu_pct)
        d = r_l0_pct * phi
        k1, k2 = ksu_pct + d, ksu_pct - d
        u1, u2 = 1.0 - k1 * 0.01, 1.0 - k2 * 0.01
        vol1 = v0 * (beta2 - u1 * u1) * u1 + vdead
        vol2 = v0 * (beta2 - u2 * u2) * u2 + vdead
        leak1, leak2 = c_l1 > 0.0, c_l2 > 0.0

        def flow(c, p_port, p):
            """Signed mass flow into the muscle from a port at p_port (ISO 6358)."""
            if p_port > p:
                x = p / p_port
                if x <= b:
                    return c * p_port
                y = (x - b) / one_b
                return c * p_port * sqrt(1.0 - y * y)
            if p_port < p:
                x = p_port / p
                if x <= b:
                    return -c * p
                y = (x - b) / one_b
                return -c * p * sqrt(1.0 - y * y)
            return 0.0

        for _ in range(n):
            if queue and queue[0][0] <= steps * h + 1e-12:
                while queue and queue[0][0] <= steps * h + 1e-12:
                    eff_cmd = queue.popleft()[1]
                if self.valve_log is not None:
                    self.valve_log.append((steps * h, (eff_cmd | stuck_open) & ~stuck_closed))
            valves = (eff_cmd | stuck_open) & ~stuck_closed
            # --- mechanics (semi-implicit Euler); exp(a3·(κsu ± d)) = e_su·e^(±a3·d) ---
            pk1 = (pa1 - atm) * 1e-3
            pk2 = (pa2 - atm) * 1e-3
            ed = exp(a3 * d)
            f1 = (a1 * pk1 + a2) * e_su * ed + a4 * k1 * pk1 + a5 * pk1 + a6
            f2 = (a1 * pk2 + a2) * e_su / ed + a4 * k2 * pk2 + a5 * pk2 + a6
            f1 = 0.0 if f1 < 0.0 else (fmax if f1 > fmax else f1)
            f2 = 0.0 if f2 < 0.0 else (fmax if f2 > fmax else f2)
            tau = r * (f1 - f2) - m_grav * sin(phi) + tau_ext
            if -vs < omega < vs:
                if -tc <= tau <= tc:
                    omega = 0.0
                else:
                    omega += (tau - (tc if tau > 0 else -tc) - bv * omega) * inv_j * h
            else:
                fr = tc if omega > 0 else -tc
                w_new = omega + (tau - fr - bv * omega) * inv_j * h
                # Coulomb friction stops the arm, it never reverses it
                omega = 0.0 if (w_new > 0) != (omega > 0) and -tc <= tau <= tc else w_new
            if omega != 0.0:
                phi += omega * h
                if phi > lim:
                    phi = lim
                    if omega > 0:
                        omega = 0.0
                elif phi < -lim:
                    phi = -lim
                    if omega < 0:
                        omega = 0.0
                # --- pneumatics: exact polytropic volume change ---
                d = r_l0_pct * phi
                k1, k2 = ksu_pct + d, ksu_pct - d
                u1, u2 = 1.0 - k1 * 0.01, 1.0 - k2 * 0.01
                nv1 = v0 * (beta2 - u1 * u1) * u1 + vdead
                nv2 = v0 * (beta2 - u2 * u2) * u2 + vdead
                pa1 *= (vol1 / nv1) ** n_poly
                pa2 *= (vol2 / nv2) ** n_poly
                vol1, vol2 = nv1, nv2
            # --- then the flows, in clamped explicit sub-steps ---
            if valves & 3 or leak1:
                for _s in range(nsub):
                    q = 0.0
                    lo = hi = pa1
                    if valves & 1:
                        q += flow(c_in, psup, pa1)
                        if psup < lo:
                            lo = psup
                        elif psup > hi:
                            hi = psup
                    if valves & 2 or leak1:
                        if valves & 2:
                            q += flow(c_out, atm, pa1)
                        if leak1:
                            q += flow(c_l1, atm, pa1)
                        if atm < lo:
                            lo = atm
                        elif atm > hi:
                            hi = atm
                    p_new = pa1 + k_dp * q * hs / vol1
                    p_new = lo if p_new < lo else (hi if p_new > hi else p_new)
                    m1 += (p_new - pa1) * vol1 / k_dp
                    pa1 = p_new
            if valves & 12 or leak2:
                for _s in range(nsub):
                    q = 0.0
                    lo = hi = pa2
                    if valves & 4:
                        q += flow(c_in, psup, pa2)
                        if psup < lo:
                            lo = psup
                        elif psup > hi:
                            hi = psup
                    if valves & 8 or leak2:
                        if valves & 8:
                            q += flow(c_out, atm, pa2)
                        if leak2:
                            q += flow(c_l2, atm, pa2)
                        if atm < lo:
                            lo = atm
                        elif atm > hi:
                            hi = atm
                    p_new = pa2 + k_dp * q * hs / vol2
                    p_new = lo if p_new < lo else (hi if p_new > hi else p_new)
                    m2 += (p_new - pa2) * vol2 / k_dp
                    pa2 = p_new
            steps += 1

        self.phi, self.omega, self.pa1, self.pa2, self.m1, self.m2 = phi, omega, pa1, pa2, m1, m2
        self._eff_cmd = eff_cmd
        self._steps = steps
        # the delayed commands that fell due exactly at the end are applied on the next call

    # --- sensors ---------------------------------------------------------------------------
    def _sensor_setup(self):
        s = self.params.sensors
        self._s = (s.pressure_noise_pa, s.pressure_adc_counts / s.pressure_full_scale_pa,
                   s.pressure_full_scale_pa / s.pressure_adc_counts, s.pressure_adc_counts,
                   s.encoder_counts_per_rev / (2.0 * math.pi), 2.0 * math.pi / s.encoder_counts_per_rev,
                   s.encoder_zero_offset_counts, s.encoder_counts_per_rev)

    def measure(self) -> Measurement:
        """Sensor readings now (draws noise: each call advances the seeded generator)."""
        f = self.faults
        sigma, to_raw, from_raw, raw_max, to_counts, from_counts, offset, cpr = self._s
        atm, gauss = self.atm, self._rng.gauss
        if f.pressure_dropout_1:
            r1 = 0
        else:
            r1 = round((self.pa1 - atm + f.pressure_bias_1_pa + (gauss(0.0, sigma) if sigma > 0.0 else 0.0)) * to_raw)
            r1 = -32768 if r1 < -32768 else (raw_max if r1 > raw_max else r1)
        if f.pressure_dropout_2:
            r2 = 0
        else:
            r2 = round((self.pa2 - atm + f.pressure_bias_2_pa + (gauss(0.0, sigma) if sigma > 0.0 else 0.0)) * to_raw)
            r2 = -32768 if r2 < -32768 else (raw_max if r2 > raw_max else r2)
        if f.encoder_loss and self._last_enc is not None:
            counts, angle = self._last_enc
        else:
            c = round(self.phi * to_counts)
            counts = (c + offset) % cpr
            angle = c * from_counts
            self._last_enc = (counts, angle)
        return Measurement(self.t, r1 * from_raw + atm, r2 * from_raw + atm, r1, r2, counts, angle,
                           not f.encoder_loss)


def simulate(plant: Plant, duration_s: float,
             controller: Optional[Callable[[float, Measurement], Optional[int]]] = None,
             control_rate_hz: float = 500.0) -> dict:
    """Headless closed loop, as fast as the CPU allows.

    Every control period: ``m = plant.measure()``; ``bits = controller(t, m)`` (None keeps the
    valves); ``plant.set_valves(bits)``; ``plant.advance(period)``. Returns numpy arrays sampled
    at the control rate *before* each advance: t, phi, omega, p1, p2 (gauge Pa), torque,
    valves (effective bits), command (commanded bits), meas_angle, meas_p1_abs, meas_p2_abs.
    """
    period = 1.0 / control_rate_hz
    n = int(round(duration_s * control_rate_hz))
    rows = []
    append = rows.append
    atm = plant.atm
    for _ in range(n):
        m = plant.measure()
        if controller is not None:
            bits = controller(m.t, m)
            if bits is not None:
                plant.set_valves(bits)
        append((m.t, plant.phi, plant.omega, plant.pa1 - atm, plant.pa2 - atm, plant.effective_valves(),
                plant.command, m.angle, m.p1_abs, m.p2_abs))
        plant.advance(period)
    keys = ("t", "phi", "omega", "p1", "p2", "valves", "command", "meas_angle", "meas_p1_abs", "meas_p2_abs")
    arr = np.array(rows, dtype=float).reshape(n, len(keys))
    out = {k: arr[:, i].copy() for i, k in enumerate(keys)}
    out["torque"] = np.asarray(plant.actuator.torque(out["p1"], out["p2"], out["phi"]), dtype=float)
    out["valves"] = out["valves"].astype(np.int64)
    out["command"] = out["command"].astype(np.int64)
    return out
