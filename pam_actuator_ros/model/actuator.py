"""Rotary actuator: two muscles over a pulley (paper eq. 4–10), and its inverse map.

Kinematics: κ1 = κ_su + r·φ/l0, κ2 = κ_su − r·φ/l0 (muscle 1 shortening turns φ positive).
Torque M = r·(F1 − F2); stiffness K = −dM/dφ = −(r²/l0)·(∂F1/∂κ + ∂F2/∂κ).
External load torque τ (gravity, payload) acts on the shaft; equilibrium: M(φ) + τ(φ) = 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .muscle import Muscle
from .params import LoadParams, RigParams


@dataclass
class InverseResult:
    """Pressures [Pa gauge] for a target; ``clamped`` where the request was not feasible."""

    p1: np.ndarray
    p2: np.ndarray
    clamped: np.ndarray
    stiffness: np.ndarray  # stiffness actually obtained [N·m/rad]
    torque_feasible: np.ndarray  # False where even the torque could not be met


class RotaryActuator:
    def __init__(self, muscle: Muscle, rig: RigParams, load: LoadParams | None = None):
        self.muscle = muscle
        self.rig = rig
        self.load = load or LoadParams()
        self.r = rig.pulley_radius_m
        self.l0 = rig.rest_length_m
        self.p_max = rig.max_pressure_pa

    # --- kinematics and forward model --------------------------------------------------------
    def contractions(self, phi):
        d = self.r * np.asarray(phi, dtype=float) / self.l0
        return self.rig.setup_contraction + d, self.rig.setup_contraction - d

    def torque(self, p1, p2, phi):
        """Shaft torque of the muscles [N·m] (clamped forces)."""
        k1, k2 = self.contractions(phi)
        return self.r * (self.muscle.force(p1, k1) - self.muscle.force(p2, k2))

    def stiffness(self, p1, p2, phi):
        """K = −dM/dφ [N·m/rad], analytic."""
        k1, k2 = self.contractions(phi)
        return -(self.r ** 2 / self.l0) * (self.muscle.dforce_dkappa(p1, k1) + self.muscle.dforce_dkappa(p2, k2))

    def _gravity_moment(self, payload_kg):
        """m·g·l of arm and payload about the shaft [N·m]."""
        ld = self.load
        m = ld.payload_kg if payload_kg is None else payload_kg
        return (np.asarray(m) * ld.arm_length_m + ld.arm_mass_kg * ld.arm_com_m) * ld.gravity_m_s2

    def load_torque(self, phi, payload_kg=None):
        """Gravity torque of arm and payload on the shaft [N·m] (restoring towards φ = 0)."""
        return -self._gravity_moment(payload_kg) * np.sin(phi)

    def load_stiffness(self, phi, payload_kg=None):
        """−d(load_torque)/dφ [N·m/rad]: the stiffness gravity adds around φ."""
        return self._gravity_moment(payload_kg) * np.cos(phi)

    def equilibrium(self, p1, p2, load_torque=0.0, payload_kg=None, iterations=60):
        """Angle where M(φ) + τ_ext + τ_gravity(φ) = 0, by vectorised bisection on the stroke.

        ``load_torque`` is a constant external torque [N·m]. Where no sign change exists in the
        stroke the arm rests on an end stop, which is returned.
        """
        p1, p2, tau = np.broadcast_arrays(np.asarray(p1, float), np.asarray(p2, float),
                                          np.asarray(load_torque, float))
        lim = self.rig.stroke_angle_rad

        def net(phi):
            return self.torque(p1, p2, phi) + tau + self.load_torque(phi, payload_kg)

        lo = np.full(p1.shape, -lim)
        hi = np.full(p1.shape, lim)
        f_lo = net(lo)
        f_hi = net(hi)
        # net torque decreases through a stable equilibrium: positive below, negative above
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            f_mid = net(mid)
            up = f_mid > 0
            lo = np.where(up, mid, lo)
            hi = np.where(up, hi, mid)
        phi = 0.5 * (lo + hi)
        phi = np.where(f_lo <= 0, -lim, np.where(f_hi >= 0, lim, phi))
        return phi if phi.ndim else float(phi)

    # --- inverse map -------------------------------------------------------------------------
    def _torque_line(self, phi, torque):
        """p2 = a·p1 + b on the line M(p1, p2, φ) = torque (unclamped, affine in p)."""
        m = self.muscle
        k1, k2 = self.contractions(phi)
        g1, g2, h1, h2 = m.g(k1), m.g(k2), m.h(k1), m.h(k2)
        c = np.asarray(torque, float) / self.r - h1 + h2  # p1·g1 − p2·g2 = c
        return g1 / g2, -c / g2, (k1, k2)

    def _feasible_p1(self, phi, torque):
        """p1 interval on the torque line with both muscles taut, below F_max and ≤ p_max.

        Inside it the clamped forces equal the affine ones, so the line is exact.
        """
        a, b, (k1, k2) = self._torque_line(phi, torque)
        m = self.muscle
        lo1, lo2 = m.slack_pressure(k1), m.slack_pressure(k2)
        hi1 = np.minimum(self.p_max, m.saturation_pressure(k1))
        hi2 = np.minimum(self.p_max, m.saturation_pressure(k2))
        p1_lo = np.maximum(lo1, (lo2 - b) / a)
        p1_hi = np.minimum(hi1, (hi2 - b) / a)
        return a, b, p1_lo, p1_hi, (k1, k2)

    def _stiffness_on_line(self, phi, a, b, p1, kk):
        m = self.muscle
        k1, k2 = kk
        p2 = a * p1 + b
        return -(self.r ** 2 / self.l0) * (p1 * m.dg(k1) + m.dh(k1) + p2 * m.dg(k2) + m.dh(k2))

    def required_torque(self, phi, load_torque=0.0, payload_kg=None):
        """Muscle torque that holds φ against gravity and a constant external torque."""
        return -(np.asarray(load_torque, float) + self.load_torque(phi, payload_kg))

    def stiffness_range(self, phi, load_torque=0.0, payload_kg=None):
        """(K_min, K_max) [N·m/rad] reachable while holding φ; NaN where φ cannot be held."""
        a, b, p1_lo, p1_hi, kk = self._feasible_p1(phi, self.required_torque(phi, load_torque, payload_kg))
        k_lo = self._stiffness_on_line(phi, a, b, p1_lo, kk)
        k_hi = self._stiffness_on_line(phi, a, b, p1_hi, kk)
        ok = p1_lo <= p1_hi
        return np.where(ok, np.minimum(k_lo, k_hi), np.nan), np.where(ok, np.maximum(k_lo, k_hi), np.nan)

    def inverse(self, phi, stiffness=None, pressure_sum=None, load_torque=0.0, payload_kg=None) -> InverseResult:
        """Pressures that hold φ (against the load) with the given stiffness or pressure sum.

        Exactly one of ``stiffness`` [N·m/rad] and ``pressure_sum`` [Pa] is given. The torque
        equation is kept exactly whenever it can be; the stiffness/sum is clamped to the feasible
        segment of the torque line (both muscles taut, 0…p_max). If even the torque cannot be
        met, the nearest corner of the pressure box is returned and ``torque_feasible`` is False.
        """
        if (stiffness is None) == (pressure_sum is None):
            raise ValueError("give exactly one of stiffness and pressure_sum")
        phi = np.asarray(phi, float)
        torque = self.required_torque(phi, load_torque, payload_kg)
        a, b, p1_lo, p1_hi, kk = self._feasible_p1(phi, torque)
        m = self.muscle
        if stiffness is not None:
            k1, k2 = kk
            # K(p1) = -(r²/l0)·(p1·(dg1 + a·dg2) + b·dg2 + dh1 + dh2), affine in p1
            s = -(self.r ** 2 / self.l0)
            slope = s * (m.dg(k1) + a * m.dg(k2))
            offset = s * (b * m.dg(k2) + m.dh(k1) + m.dh(k2))
            p1 = (np.asarray(stiffness, float) - offset) / slope
        else:
            # p1 + a·p1 + b = S
            p1 = (np.asarray(pressure_sum, float) - b) / (1.0 + a)
        torque_ok = p1_lo <= p1_hi
        p1c = np.clip(p1, p1_lo, p1_hi)
        clamped = ~np.isclose(p1c, p1, rtol=0, atol=1e-6) | ~torque_ok
        p2c = a * p1c + b
        # torque infeasible: saturate towards the needed torque
        need_pos = torque > self.torque(self.p_max, self.p_max, phi)
        p1c = np.where(torque_ok, p1c, np.where(need_pos, self.p_max, 0.0))
        p2c = np.where(torque_ok, p2c, np.where(need_pos, 0.0, self.p_max))
        p1c = np.clip(p1c, 0.0, self.p_max)
        p2c = np.clip(p2c, 0.0, self.p_max)
        return InverseResult(p1=p1c, p2=p2c, clamped=clamped,
                             stiffness=self.stiffness(p1c, p2c, phi), torque_feasible=torque_ok)
