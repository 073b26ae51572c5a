"""Fits of the rig's valves, volumes and arm to a recorded excitation (pure: numpy, scipy).

A ``Trace`` is what the rig gives: the valve bytes written and when, and the sensor samples (bus
times, gauge pressures, angle). Every fit is output-error: the model is run along the recorded
inputs and its output compared with the measurement, so sensor noise is not differentiated.

- ``fit_pneumatics``: one muscle's pressure through its two valves (ISO 6358 flow with sonic
  conductance C and critical ratio b per valve, a pure switching delay per valve, the supply
  pressure) and the polytropic volume change along the measured contraction (the braid volume
  map is known; the dead volume is fitted). The model is restarted from the measurement before
  each opening, so a long trace does not accumulate integration drift.
- ``fit_leak``: the pressure decay with all valves closed, volume change removed.
- ``fit_mechanics``: the arm's inertia, viscous and Coulomb friction, from its motion under the
  model torque of the measured pressures (gravity of the known payload included).
"""
from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from ..pneumatics import R_AIR, RHO0, T0, braid_volume


@dataclass
class Trace:
    """Recorded excitation. Times in seconds on one clock (the bus's)."""

    t: np.ndarray  # (n,) sample times
    p: np.ndarray  # (n, 2) gauge pressures [Pa]
    phi: np.ndarray  # (n,) arm angle [rad]
    writes: list = field(default_factory=list)  # [(time, valve byte)] in time order
    marks: dict = field(default_factory=dict)  # experiment name -> (t_start, t_end)

    def window(self, name: str) -> np.ndarray:
        t0, t1 = self.marks[name]
        return (self.t >= t0) & (self.t <= t1)


@dataclass(frozen=True)
class Geometry:
    """What identification takes as known: the muscle's volume map and the air's state."""

    rest_volume_m3: float
    braid_angle_rest_deg: float
    polytropic_index: float
    temperature_k: float
    atmospheric_pa: float

    def braid_volume(self, kappa):
        return braid_volume(kappa, self.rest_volume_m3, self.braid_angle_rest_deg)


PNEUMATIC_KEYS = ("inlet_conductance", "outlet_conductance", "inlet_b", "outlet_b", "inlet_delay", "outlet_delay",
                  "supply_pressure", "dead_volume")


def _psi(x, b):
    if x <= b:
        return 1.0
    if x >= 1.0:
        return 0.0
    y = (x - b) / (1.0 - b)
    return math.sqrt(1.0 - y * y)


def _valve_events(writes, bit, delay):
    """(times, states): the instants one valve bit changes (shifted by its delay) and its state
    after, as lists (the fits look them up per integration step: bisect, not numpy)."""
    times, states, last = [], [], False
    for t, bits in writes:
        on = bool(bits & bit)
        if on != last:
            times.append(t + delay)
            states.append(on)
            last = on
    return times, states


def _state(events, x) -> bool:
    times, states = events
    i = bisect_right(times, x) - 1
    return states[i] if i >= 0 else False


def _segments(trace: Trace, muscle: int, quiet: float = 0.03, span: float = 0.25):
    """Sample index ranges [(start, end)] around each opening of the muscle's valves: the model
    restarts at ``start`` (valves closed for ``quiet`` before) and is compared until ``end``."""
    mask = 3 << (2 * muscle)
    t = trace.t
    opens = [tw for tw, bits in trace.writes if bits & mask]
    segs, last_end = [], -math.inf
    for tw in opens:
        if tw < last_end:
            continue
        s = int(np.searchsorted(t, tw - 0.004)) - 1
        if s < 3:
            continue
        # extend while the valves keep switching, then ``span`` after the last closing
        t_close = tw
        for tx, bits in trace.writes:
            if tx < tw:
                continue
            if tx - t_close > quiet and not (bits & mask):
                break
            if not (bits & mask):
                t_close = tx
            else:
                t_close = max(t_close, tx)
        e = min(int(np.searchsorted(t, t_close + span)), len(t) - 1)
        segs.append((s, e))
        last_end = t[e]
    return segs


def simulate_muscle(theta: dict, trace: Trace, muscle: int, geom: Geometry, kappa: np.ndarray, segs,
                    step: float = 0.00025) -> np.ndarray:
    """Model pressure at the samples of each segment (NaN elsewhere), restarted from the
    measurement (mean of 3 samples) at each segment start."""
    n_poly, atm = geom.polytropic_index, geom.atmospheric_pa
    k_dp = n_poly * R_AIR * geom.temperature_k
    tfac = RHO0 * math.sqrt(T0 / geom.temperature_k)
    c_in, c_out = theta["inlet_conductance"] * tfac, theta["outlet_conductance"] * tfac
    b_in, b_out = theta["inlet_b"], theta["outlet_b"]
    psup = theta["supply_pressure"] + atm
    vol = (geom.braid_volume(kappa) + theta["dead_volume"]).tolist()
    t = trace.t.tolist()
    ins = _valve_events(trace.writes, 1 << (2 * muscle), theta["inlet_delay"])
    outs = _valve_events(trace.writes, 2 << (2 * muscle), theta["outlet_delay"])
    switch = sorted(set(ins[0]) | set(outs[0]))
    out = np.full(len(t), np.nan)
    p_meas = trace.p[:, muscle]
    for s, e in segs:
        pa = float(np.mean(p_meas[s - 2:s + 1])) + atm
        out[s] = pa - atm
        j0 = bisect_right(switch, t[s])
        for k in range(s, e):
            ta, tb = t[k], t[k + 1]
            va, vb = vol[k], vol[k + 1]
            cuts = [ta]
            while j0 < len(switch) and switch[j0] < tb:  # instants inside (ta, tb) where a valve switches
                if switch[j0] > ta:
                    cuts.append(switch[j0])
                j0 += 1
            cuts.append(tb)
            for c0, c1 in zip(cuts, cuts[1:]):
                if c1 <= c0:
                    continue
                f0, f1 = (c0 - ta) / (tb - ta), (c1 - ta) / (tb - ta)
                v0, v1 = va + (vb - va) * f0, va + (vb - va) * f1
                pa *= (v0 / v1) ** n_poly  # closed-chamber volume change
                mid = 0.5 * (c0 + c1)
                inlet, outlet = _state(ins, mid), _state(outs, mid)
                if not (inlet or outlet):
                    continue
                nsub = max(1, int(math.ceil((c1 - c0) / step)))
                h = (c1 - c0) / nsub
                v = 0.5 * (v0 + v1)
                for _ in range(nsub):
                    q = 0.0
                    lo = hi = pa
                    if inlet:
                        q += c_in * psup * _psi(pa / psup, b_in) if psup > pa else -c_in * pa * _psi(psup / pa, b_in)
                        lo, hi = min(lo, psup), max(hi, psup)
                    if outlet:
                        q -= c_out * pa * _psi(atm / pa, b_out) if pa > atm else 0.0
                        lo = min(lo, atm)
                    pa = min(max(pa + k_dp * q * h / v, lo), hi)
            out[k + 1] = pa - atm
    return out


def fit_pneumatics(trace: Trace, muscle: int, geom: Geometry, kappa: np.ndarray, guess: dict,
                   closed_windows=()) -> tuple[dict, float]:
    """The muscle's valve and volume parameters (PNEUMATIC_KEYS) and the fit's RMSE [Pa].
    ``closed_windows``: experiments in which this muscle stays closed while the arm moves."""
    segs = _segments(trace, muscle)
    if not segs:
        raise ValueError(f"muscle {muscle + 1}: no valve opening in the trace")
    # the dead volume first, from the closed-muscle windows alone (no flow model involved); the
    # valves' fit then keeps it: C and V appear in the pulses only as C/V
    if closed_windows:
        dead, _ = fit_dead_volume(trace, muscle, geom, kappa, closed_windows)
    else:
        dead = guess["dead_volume"]
    keys = PNEUMATIC_KEYS[:-1]
    p_meas = trace.p[:, muscle]
    scale = np.array([1e-8, 1e-8, 0.1, 0.1, 1e-3, 1e-3, 1e5])
    lo = np.array([1e-10, 1e-10, 0.02, 0.02, 0.0, 0.0, max(50e3, float(np.max(p_meas)) - 5e3)])
    hi = np.array([1e-7, 1e-7, 0.7, 0.7, 0.03, 0.03, 1.5e6])
    x0 = np.clip(np.array([guess[k] for k in keys], float), lo + 1e-12, hi - 1e-12)

    def residual(x):
        sim = simulate_muscle({**dict(zip(keys, x)), "dead_volume": dead}, trace, muscle, geom, kappa, segs)
        ok = np.isfinite(sim)
        return (sim[ok] - p_meas[ok]) / 1e3

    r = least_squares(residual, x0, bounds=(lo, hi), x_scale=scale, diff_step=1e-3, xtol=1e-6, max_nfev=60)
    rmse = float(np.sqrt(np.mean(r.fun ** 2)) * 1e3)
    return {**dict(zip(keys, map(float, r.x))), "dead_volume": dead}, rmse


def fit_dead_volume(trace: Trace, muscle: int, geom: Geometry, kappa: np.ndarray, windows) -> tuple[float, float]:
    """Dead volume [m³] from windows in which the muscle stays closed while the arm moves: its
    absolute pressure then follows p0·((V(κ0) + Vd)/(V(κ) + Vd))^n, with p0 solved per window
    (a linear least-squares nuisance, so the start sample's noise does not bias Vd). Returns
    (Vd, RMSE [Pa])."""
    from scipy.optimize import minimize_scalar
    data = []
    for name in windows:
        w = trace.window(name)
        data.append((geom.braid_volume(kappa[w]), trace.p[w, muscle] + geom.atmospheric_pa))
    if not data:
        raise ValueError(f"muscle {muscle + 1}: no closed-muscle window in the trace")

    def sse(vd):
        total = 0.0
        for v, pa in data:
            x = ((v[0] + vd) / (v + vd)) ** geom.polytropic_index
            p0 = float(x @ pa / (x @ x))
            total += float(np.sum((pa - p0 * x) ** 2))
        return total
    r = minimize_scalar(sse, bounds=(0.0, 2e-4), method="bounded", options={"xatol": 1e-8})
    n = sum(len(pa) for _, pa in data)
    return float(r.x), float(math.sqrt(r.fun / n))


def fit_leak(trace: Trace, name: str, geom: Geometry, kappa: np.ndarray, dead_volume: float) -> tuple[list, float]:
    """Leak rate per muscle [Pa/s, positive = losing pressure] from a hold with all valves
    closed: the polytropic volume change is taken out (p·V^n would be constant without a leak)."""
    w = trace.window(name)
    t = trace.t[w]
    rates, res = [], []
    for i in (0, 1):
        v = geom.braid_volume(kappa[w, i]) + dead_volume
        pa = trace.p[w, i] + geom.atmospheric_pa
        # pressure the chamber would have at its start volume: removes the volume change
        p_eq = pa * (v / v[0]) ** geom.polytropic_index - geom.atmospheric_pa
        slope, icpt = np.polyfit(t - t[0], p_eq, 1)
        rates.append(float(-slope))
        res.append(p_eq - (slope * (t - t[0]) + icpt))
    return rates, float(np.sqrt(np.mean(np.concatenate(res) ** 2)))


MECHANIC_KEYS = ("inertia", "viscous_friction", "coulomb_friction")


def arm_plan(t: np.ndarray, p: np.ndarray, k_free: int, step: float = 0.001) -> list:
    """The integration sub-steps of each sample interval, worked out once per window: [(h, p1,
    p2)], the measured pressures interpolated linearly, or (h, None, None) from sample ``k_free``
    on, where the closed-chamber law gives them from the angle."""
    t, p1, p2 = t.tolist(), p[:, 0].tolist(), p[:, 1].tolist()
    plan = []
    for k in range(len(t) - 1):
        n = max(1, int(round((t[k + 1] - t[k]) / step)))
        h = (t[k + 1] - t[k]) / n
        if k >= k_free:
            plan.append([(h, None, None)] * n)
        else:
            plan.append([(h, p1[k] + (p1[k + 1] - p1[k]) * (j / n), p2[k] + (p2[k + 1] - p2[k]) * (j / n))
                         for j in range(n)])
    return plan


def simulate_arm(theta: dict, plan: list, torque_model, free_torque, phi0: float, omega0: float,
                 stiction_velocity: float) -> np.ndarray:
    """Arm angle at the samples of ``plan`` (``arm_plan``) from φ0, ω0 under ``torque_model(p1,
    p2, φ)`` (muscles and gravity), or ``free_torque(φ)`` where the plan has no pressures, with
    viscous and Coulomb friction (Karnopp stiction band, as the plant models it)."""
    inv_j = 1.0 / theta["inertia"]
    bv, tc, vs = theta["viscous_friction"], theta["coulomb_friction"], stiction_velocity
    phi, omega = phi0, omega0
    out = [phi]
    for subs in plan:
        for h, p1, p2 in subs:
            tau = torque_model(p1, p2, phi) if p1 is not None else free_torque(phi)
            if -vs < omega < vs:
                omega = 0.0 if -tc <= tau <= tc else omega + (tau - math.copysign(tc, tau) - bv * omega) * inv_j * h
            else:
                w_new = omega + (tau - math.copysign(tc, omega) - bv * omega) * inv_j * h
                omega = 0.0 if (w_new > 0) != (omega > 0) and -tc <= tau <= tc else w_new
            phi += omega * h
        out.append(phi)
    return np.array(out)


def tabulated(f, lo: float, hi: float, step: float = 1e-4):
    """``f(φ)`` interpolated linearly on a grid over [lo, hi] (exact outside): the closed-chamber
    torque is a fixed function of the angle over a fit, and its pressure law costs ten times the
    lookup at every integration step. At 1e-4 rad the error is ~1e-8 N·m where the torque is
    smooth and ~1e-4 N·m across a muscle's force clamp (0.1 % of the Coulomb friction fitted)."""
    n = max(1, int(math.ceil((hi - lo) / step)))
    grid = [f(lo + i * step) for i in range(n + 1)]
    inv = 1.0 / step

    def g(phi):
        x = (phi - lo) * inv
        if 0.0 <= x < n:
            i = int(x)
            return grid[i] + (grid[i + 1] - grid[i]) * (x - i)
        return f(phi)
    return g


def closed_pressures(trace: Trace, idx: np.ndarray, geom: Geometry, contractions, dead_volume: float):
    """For samples ``idx`` in which both muscles are closed: p_i(φ) [gauge Pa] from the closed-
    chamber law with p0 fitted to all of them (noise-free pressures along any angle)."""
    atm, n = geom.atmospheric_pa, geom.polytropic_index
    k0 = contractions(trace.phi[idx[0]])
    v0 = [float(geom.braid_volume(k)) + dead_volume for k in k0]
    kk = contractions(trace.phi[idx])
    p0 = []
    for i in (0, 1):
        x = (v0[i] / (geom.braid_volume(kk[i]) + dead_volume)) ** n
        pa = trace.p[idx, i] + atm
        p0.append(float(x @ pa / (x @ x)))
    rest, beta2 = geom.rest_volume_m3, 1.0 / math.cos(math.radians(geom.braid_angle_rest_deg)) ** 2
    k_set = float(np.mean([k0[0], k0[1]]))  # κ1 + κ2 = 2·κ_setup: the contractions are affine in φ
    dk = float(k0[0] - k0[1]) / 2.0 / trace.phi[idx[0]] if trace.phi[idx[0]] else None
    if dk is None:
        ka1, _ = contractions(1e-3)
        dk = (float(ka1) - k_set) / 1e-3

    def pressures(phi):
        ka, kb = k_set + dk * phi, k_set - dk * phi
        ua, ub = 1.0 - ka, 1.0 - kb
        va = rest * (beta2 - ua * ua) * ua / (beta2 - 1.0) + dead_volume
        vb = rest * (beta2 - ub * ub) * ub / (beta2 - 1.0) + dead_volume
        return p0[0] * (v0[0] / va) ** n - atm, p0[1] * (v0[1] / vb) ** n - atm
    return pressures


def fit_mechanics(trace: Trace, names, torque_model, stiction_velocity: float, guess: dict,
                  free_pressures=None) -> tuple[dict, float]:
    """Inertia [kg·m²] (with the payload), viscous [N·m·s/rad] and Coulomb [N·m] friction from
    the arm's motion in the windows ``names``; ``torque_model(p1, p2, φ)`` is the shaft torque of
    muscles and gravity. ``free_pressures(idx)`` -> (k_free, pressures(φ)): from sample k_free on
    the valves are closed and the pressures follow the angle (model, no sensor noise: near the
    stiction band 1 kPa of noise is as much torque as the Coulomb friction). Returns the values
    and the angle RMSE [rad]."""
    windows = []
    for name in names:
        idx = np.flatnonzero(trace.window(name))
        t, p, phi = trace.t[idx], trace.p[idx], trace.phi[idx]
        # the state at the window's start: at rest when the encoder has not moved for STILL_S
        # (the excitation waits for that); else a guess fitted below with the arm's parameters
        pre = np.flatnonzero((trace.t >= t[0] - STILL_S) & (trace.t <= t[0]))
        still = pre.size > 3 and np.ptp(trace.phi[pre]) == 0.0
        slope, icpt = np.polyfit(trace.t[pre] - t[0], trace.phi[pre], 1) if pre.size > 1 else (0.0, phi[0])
        k_free, fn = free_pressures(idx) if free_pressures else (len(idx), None)
        free = None if fn is None else tabulated(lambda ph, fn=fn: torque_model(*fn(ph), ph),
                                                 float(phi.min()) - 0.05, float(phi.max()) + 0.05)
        windows.append((arm_plan(t, p, k_free), phi, float(phi[0] if still else icpt), 0.0 if still else float(slope),
                        free, still))

    # each window's start state (angle, velocity) is fitted with the arm's parameters: an
    # oscillating arm's velocity cannot be read off a few quantised encoder samples
    def residual(x):
        theta = dict(zip(MECHANIC_KEYS, x[:3]))
        res = []
        for w, (plan, phi, _, _, free, _) in enumerate(windows):
            res.append(simulate_arm(theta, plan, torque_model, free, x[3 + 2 * w], x[4 + 2 * w], stiction_velocity)
                       - phi)
        return np.concatenate(res) * 1e3

    n = len(windows)
    x0 = np.array([guess[k] for k in MECHANIC_KEYS] + [v for w in windows for v in w[2:4]], float)
    lo = np.array([1e-5, 0.0, 0.0] + [-2.0, -20.0] * n)
    hi = np.array([1.0, 10.0, 5.0] + [2.0, 20.0] * n)
    scale = np.array([1e-3, 0.05, 0.02] + [1e-3, 0.05] * n)
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
    # Coulomb friction makes the cost jump (where the arm sticks moves with it): a local search
    # from one guess ends in a wrong basin. So a scan over it first (the rest fitted at each),
    # then everything together from the best.
    # windows that start at rest keep (φ0, ω0) = (measured, 0): fewer unknowns, a faster scan
    free = np.ones(len(x0), bool)
    for w, win in enumerate(windows):
        if win[-1]:
            free[3 + 2 * w: 5 + 2 * w] = False
    fixed = ~free
    free[2] = False
    best = None
    for tc in COULOMB_SCAN:
        x = x0.copy()
        x[2] = tc

        def part(y, x=x):
            x[free] = y
            return residual(x)
        r = least_squares(part, x[free], bounds=(lo[free], hi[free]), x_scale=scale[free], diff_step=1e-3, max_nfev=15)
        cost = float(np.sum(r.fun ** 2))
        if best is None or cost < best[0]:
            x[free] = r.x
            best = (cost, x.copy())
    free = ~fixed
    free[2] = True
    x = best[1]

    def whole(y):
        x[free] = y
        return residual(x)
    r = least_squares(whole, x[free], bounds=(lo[free], hi[free]), x_scale=scale[free], diff_step=1e-3, max_nfev=60)
    x[free] = r.x
    return dict(zip(MECHANIC_KEYS, map(float, x[:3]))), float(np.sqrt(np.mean(r.fun ** 2)) * 1e-3)


STILL_S = 0.05  # s of unchanged encoder counts before a window: the arm is at rest
COULOMB_SCAN = tuple(float(x) for x in np.geomspace(0.005, 0.5, 10))  # N·m
