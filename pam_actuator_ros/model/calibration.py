"""Fit a1…a6 of the muscle model to a measured force map (scipy least squares).

Rows with force 0 are slack points: the true model value there is ≤ 0, so they only contribute a
residual when the model predicts tension (a one-sided, hinge residual), never as measured zeros.
Statistics follow the paper's Table 2 (SSE, R², adjusted R², RMSE) over the tension rows.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from .params import COEFF_NAMES

REQUIRED_COLUMNS = ("pressure_kpa", "contraction_pct", "force_n")
N_COEFFS = len(COEFF_NAMES)


class DataError(ValueError):
    """The measurement file cannot be used; the message names the problem."""


@dataclass
class ForceMap:
    pressure_kpa: np.ndarray
    contraction_pct: np.ndarray
    force_n: np.ndarray

    @property
    def taut(self) -> np.ndarray:
        return self.force_n > 0


@dataclass
class FitResult:
    coefficients: dict
    sse: float
    r2: float
    adj_r2: float
    rmse_n: float
    n: int
    n_slack: int
    residuals: np.ndarray  # measured − model, tension rows only


def read_force_map(path: str | Path) -> ForceMap:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise DataError(f"cannot read {path}: {e.strerror}") from None
    rows = list(csv.DictReader(text.splitlines()))
    if not text.strip():
        raise DataError(f"{path} is empty")
    header = rows[0].keys() if rows else next(csv.reader(text.splitlines()))
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise DataError(f"{path}: missing column(s) {', '.join(missing)} (need {', '.join(REQUIRED_COLUMNS)})")
    cols = {c: [] for c in REQUIRED_COLUMNS}
    for i, row in enumerate(rows, start=2):
        for c in REQUIRED_COLUMNS:
            cell = (row.get(c) or "").strip()
            try:
                v = float(cell)
            except ValueError:
                raise DataError(f"{path} line {i}: column {c} is not a number: {cell!r}") from None
            if not math.isfinite(v):
                raise DataError(f"{path} line {i}: column {c} is not finite: {cell!r}")
            cols[c].append(v)
    fm = ForceMap(*(np.array(cols[c]) for c in REQUIRED_COLUMNS))
    if np.any(fm.force_n < 0):
        raise DataError(f"{path}: negative forces (a muscle only pulls)")
    if fm.taut.sum() <= N_COEFFS + 1:
        raise DataError(f"{path}: {int(fm.taut.sum())} rows with tension; need more than {N_COEFFS + 1} to fit 6 coefficients")
    return fm


def model_force(coeffs, p_kpa, k_pct):
    a1, a2, a3, a4, a5, a6 = coeffs
    return (a1 * p_kpa + a2) * np.exp(a3 * k_pct) + a4 * k_pct * p_kpa + a5 * p_kpa + a6


def _initial_guess(fm: ForceMap) -> np.ndarray:
    # a3 fixed at a plausible decay; the rest is then linear least squares
    t = fm.taut
    p, k, f = fm.pressure_kpa[t], fm.contraction_pct[t], fm.force_n[t]
    best = None
    for a3 in (-0.02, -0.05, -0.1, -0.2, -0.4):
        e = np.exp(a3 * k)
        A = np.column_stack([p * e, e, k * p, p, np.ones_like(p)])
        x, *_ = np.linalg.lstsq(A, f, rcond=None)
        sse = float(np.sum((A @ x - f) ** 2))
        if best is None or sse < best[0]:
            best = (sse, np.array([x[0], x[1], a3, x[2], x[3], x[4]]))
    return best[1]


def fit(fm: ForceMap) -> FitResult:
    t = fm.taut

    def residuals(c):
        model = model_force(c, fm.pressure_kpa, fm.contraction_pct)
        return np.where(t, model - fm.force_n, np.maximum(model, 0.0))

    sol = least_squares(residuals, _initial_guess(fm), method="lm", x_scale="jac", max_nfev=20000)
    c = sol.x
    pred = model_force(c, fm.pressure_kpa[t], fm.contraction_pct[t])
    res = fm.force_n[t] - pred
    n = int(t.sum())
    sse = float(np.sum(res ** 2))
    sst = float(np.sum((fm.force_n[t] - fm.force_n[t].mean()) ** 2))
    r2 = 1.0 - sse / sst
    adj = 1.0 - (1.0 - r2) * (n - 1) / (n - N_COEFFS)
    rmse = math.sqrt(sse / (n - N_COEFFS))  # Matlab cftool's RMSE (degrees of freedom n − 6)
    return FitResult(coefficients=dict(zip(COEFF_NAMES, map(float, c))), sse=sse, r2=r2, adj_r2=adj,
                     rmse_n=rmse, n=n, n_slack=int((~t).sum()), residuals=res)


def evaluate(coeffs: dict, fm: ForceMap) -> dict:
    """RMSE and R² of given coefficients on (held-out) tension rows."""
    t = fm.taut
    pred = model_force([coeffs[k] for k in COEFF_NAMES], fm.pressure_kpa[t], fm.contraction_pct[t])
    res = fm.force_n[t] - pred
    sse = float(np.sum(res ** 2))
    sst = float(np.sum((fm.force_n[t] - fm.force_n[t].mean()) ** 2))
    return {"rmse_n": math.sqrt(sse / t.sum()), "r2": 1.0 - sse / sst, "n": int(t.sum())}
