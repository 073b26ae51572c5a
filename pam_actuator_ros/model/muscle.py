"""Muscle force F(p, κ) in the paper's exponential form (eq. 1–3), vectorised.

F is affine in p for fixed κ: F = p·g(κ) + h(κ). The model is used unclamped for the inverse
map (affinity) and clamped to 0 ≤ F ≤ F_max where a physical force is wanted.
"""
from __future__ import annotations

import numpy as np

from .params import MuscleParams

KPA = 1e-3  # Pa → kPa
PCT = 100.0  # fraction → percent


class Muscle:
    """One muscle. p: gauge pressure [Pa]; kappa: contraction as a fraction (0.25 = 25 %)."""

    def __init__(self, params: MuscleParams):
        self.params = params
        self.a1, self.a2, self.a3, self.a4, self.a5, self.a6 = (params.coefficients[k] for k in
                                                                ("a1", "a2", "a3", "a4", "a5", "a6"))
        self.max_force = params.max_force_n

    # --- affine decomposition F = p·g(κ) + h(κ), per Pa and per unit fraction -------------
    def g(self, kappa):
        """∂F/∂p [N/Pa] (independent of p)."""
        k = np.asarray(kappa, dtype=float) * PCT
        return (self.a1 * np.exp(self.a3 * k) + self.a4 * k + self.a5) * KPA

    def h(self, kappa):
        """F at zero gauge pressure [N] (unclamped)."""
        k = np.asarray(kappa, dtype=float) * PCT
        return self.a2 * np.exp(self.a3 * k) + self.a6

    def dg(self, kappa):
        """dg/dκ [N/(Pa·fraction)]."""
        k = np.asarray(kappa, dtype=float) * PCT
        return (self.a1 * self.a3 * np.exp(self.a3 * k) + self.a4) * KPA * PCT

    def dh(self, kappa):
        """dh/dκ [N/fraction]."""
        k = np.asarray(kappa, dtype=float) * PCT
        return self.a2 * self.a3 * np.exp(self.a3 * k) * PCT

    # --- force and its derivatives ---------------------------------------------------------
    def force_unclamped(self, p, kappa):
        p_kpa = np.asarray(p, dtype=float) * KPA
        k = np.asarray(kappa, dtype=float) * PCT
        return (self.a1 * p_kpa + self.a2) * np.exp(self.a3 * k) + self.a4 * k * p_kpa + self.a5 * p_kpa + self.a6

    def force(self, p, kappa):
        """Tensile force [N], clamped to 0 ≤ F ≤ F_max (a slack muscle pushes nothing)."""
        return np.clip(self.force_unclamped(p, kappa), 0.0, self.max_force)

    def _active(self, p, kappa):
        """Where the force is not clamped. A muscle exactly at a limit (e.g. at its slack
        pressure, where the inverse map puts it) counts as active: derivatives there are the
        taut branch's, the limit from inside the feasible set, not a rounding-dependent 0."""
        f = self.force_unclamped(p, kappa)
        tol = 1e-9 * self.max_force
        return (f > -tol) & (f < self.max_force + tol)

    def dforce_dp(self, p, kappa):
        """∂F/∂p [N/Pa] of the clamped force (0 where F is clamped)."""
        return np.where(self._active(p, kappa), self.g(kappa), 0.0)

    def dforce_dkappa(self, p, kappa):
        """∂F/∂κ [N per unit contraction] of the clamped force (0 where F is clamped)."""
        p = np.asarray(p, dtype=float)
        return np.where(self._active(p, kappa), p * self.dg(kappa) + self.dh(kappa), 0.0)

    def slack_pressure(self, kappa):
        """Gauge pressure [Pa] below which the muscle is slack (F = 0) at contraction κ.

        inf where g(κ) ≤ 0: beyond its contraction range pressure cannot tension the muscle.
        """
        g = self.g(kappa)
        with np.errstate(divide="ignore", invalid="ignore"):
            p = np.maximum(0.0, -self.h(kappa) / g)
        return np.where(g > 0, p, np.inf)

    def saturation_pressure(self, kappa):
        """Gauge pressure [Pa] above which F reaches F_max at contraction κ (inf if never)."""
        g = self.g(kappa)
        with np.errstate(divide="ignore", invalid="ignore"):
            p = (self.max_force - self.h(kappa)) / g
        return np.where(g > 0, np.maximum(p, 0.0), np.inf)
