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
        raise DataError(f"cannot read {path}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise DataError(f"{path} is not a text (CSV) file") from None
    if not text.strip():
        raise DataError(f"{path} is empty")
    try:
        reader = csv.reader(text.splitlines())
        header = [h.strip() for h in next(reader)]
        rows = [dict(zip(header, r)) for r in reader if any(c.strip() for c in r)]
    except csv.Error as e:
        raise DataError(f"{path} is not valid CSV: {e}") from None
    if not rows:
        raise DataError(f"{path} has a header but no data rows")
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
    if np.any(fm.pressure_kpa < 0):
        raise DataError(f"{path}: negative pressures (the column is gauge pressure, kPa)")
    check_fittable(fm, str(path))
    return fm


def check_fittable(fm: ForceMap, what: str = "data") -> None:
    """Enough tension rows, spread over pressures and contractions, to determine a1…a6."""
    t = fm.taut
    if t.sum() <= N_COEFFS + 1:
        raise DataError(f"{what}: {int(t.sum())} rows with tension; "
                        f"need more than {N_COEFFS + 1} to fit 6 coefficients")
    if len(np.unique(fm.pressure_kpa[t])) < 2 or len(np.unique(fm.contraction_pct[t])) < 3:
        raise DataError(f"{what}: tension rows need at least 2 distinct pressures and 3 distinct contractions")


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


def _scores(measured: np.ndarray, res: np.ndarray) -> dict:
    n = int(measured.size)
    if n == 0:
        return {"rmse_n": math.nan, "r2": math.nan, "n": 0}
    sse = float(np.sum(res ** 2))
    sst = float(np.sum((measured - measured.mean()) ** 2))
    return {"rmse_n": math.sqrt(sse / n), "r2": 1.0 - sse / sst if sst > 0 else math.nan, "n": n}


def evaluate(coeffs: dict, fm: ForceMap) -> dict:
    """RMSE (over n, no degrees of freedom) and R² of given coefficients on (held-out) tension rows."""
    t = fm.taut
    pred = model_force([coeffs[k] for k in COEFF_NAMES], fm.pressure_kpa[t], fm.contraction_pct[t])
    return _scores(fm.force_n[t], fm.force_n[t] - pred)


def subset(fm: ForceMap, mask) -> ForceMap:
    return ForceMap(fm.pressure_kpa[mask], fm.contraction_pct[mask], fm.force_n[mask])


def per_isobar(coeffs: dict, fm: ForceMap) -> list[dict]:
    """Residual summary per measured pressure: tension rows (measured − model) and slack violations."""
    c = [coeffs[k] for k in COEFF_NAMES]
    out = []
    for p in np.unique(fm.pressure_kpa):
        sel = fm.pressure_kpa == p
        t = sel & fm.taut
        s = sel & ~fm.taut
        res = fm.force_n[t] - model_force(c, fm.pressure_kpa[t], fm.contraction_pct[t])
        slack_model = model_force(c, fm.pressure_kpa[s], fm.contraction_pct[s])
        out.append({"pressure_kpa": float(p), "n": int(t.sum()), "n_slack": int(s.sum()),
                    "residuals_n": res.tolist(),
                    "rmse_n": float(np.sqrt(np.mean(res ** 2))) if res.size else math.nan,
                    "max_abs_n": float(np.max(np.abs(res))) if res.size else math.nan,
                    "slack_violation_n": float(max(0.0, slack_model.max())) if slack_model.size else 0.0})
    return out


def holdout(fm: ForceMap, scheme: str = "isobar", k: int = 5, seed: int = 0) -> dict:
    """Held-out quality: refit without a group of rows, score the group, pool all groups.

    ``isobar``: leave one measured pressure out at a time (a pressure the fit never saw, the
    way a new measurement of the same muscle arrives); ``kfold``: k random folds of rows.
    Slack rows of a held-out group are left out of the fit too (they carry no force to score).
    """
    if scheme == "isobar":
        groups = [fm.pressure_kpa == p for p in np.unique(fm.pressure_kpa)]
    elif scheme == "kfold":
        order = np.random.default_rng(seed).permutation(fm.force_n.size)
        groups = []
        for i in range(k):
            g = np.zeros(fm.force_n.size, bool)
            g[order[i::k]] = True
            groups.append(g)
    else:
        raise ValueError(f"unknown hold-out scheme {scheme!r}")
    measured, res = [], []
    for g in groups:
        held = g & fm.taut
        if not held.any():
            continue
        train = subset(fm, ~g)
        check_fittable(train, "training fold")
        c = fit(train).coefficients
        pred = model_force([c[q] for q in COEFF_NAMES], fm.pressure_kpa[held], fm.contraction_pct[held])
        measured.append(fm.force_n[held])
        res.append(fm.force_n[held] - pred)
    out = _scores(np.concatenate(measured), np.concatenate(res))
    out.update(scheme=scheme, folds=len(measured))
    if scheme == "kfold":
        out.update(k=k, seed=seed)
    return out
