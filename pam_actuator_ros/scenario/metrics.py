"""Scenario metrics from recorded traces (the plant's ground truth), as `pam-actuator demo --json` prints.

All times in s on one clock (the recorder's). Angles in the traces are rad; metrics in degrees.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .scenario import Scenario

SETTLE_BAND_DEG = 0.5
WINDOW_S = 0.5  # steady-state window: a segment's last 0.5 s
VALVE_NAMES = ("muscle_1_inlet", "muscle_1_outlet", "muscle_2_inlet", "muscle_2_outlet")


@dataclass
class Traces:
    """What the recorder collected; arrays of equal length within each group."""

    t: np.ndarray  # ground truth angle samples
    phi: np.ndarray  # rad
    t_p: np.ndarray  # ground truth pressure samples
    p1_gauge: np.ndarray  # Pa
    p2_gauge: np.ndarray
    t_valves: np.ndarray  # sim/valve_outputs samples
    valves: np.ndarray  # int bits
    t_cmd: np.ndarray = field(default_factory=lambda: np.zeros(0))  # valves/command arrivals
    latency_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # outer loop: joint_states → pressure command
    cmd_period_s: np.ndarray | None = None  # controller's own loop periods, if known


def _none_if_nan(x):
    return None if x is None or not math.isfinite(x) else float(x)


def step_metrics(t, err_deg, angle_deg, target_deg, previous_deg, t0, t1) -> dict:
    """Settling into ±0.5° (and staying), overshoot against the raw step, steady-state window."""
    m = (t >= t0) & (t < t1)
    tt, e, a = t[m], err_deg[m], angle_deg[m]
    out = {"settling_s": None, "overshoot_pct": None, "ss_error_deg": None, "ss_error_max_deg": None,
           "limit_cycle_pp_deg": None}
    if tt.size < 2:
        return out
    outside = np.abs(e) > SETTLE_BAND_DEG
    if not outside[-1]:
        last_out = np.nonzero(outside)[0]
        out["settling_s"] = float(tt[last_out[-1] + 1] - t0) if last_out.size else 0.0
    # overshoot is relative to the commanded step; the first segment has no previous target
    size = target_deg - previous_deg if previous_deg is not None else 0.0
    if abs(size) > SETTLE_BAND_DEG:
        beyond = (a - target_deg) * math.copysign(1.0, size)
        out["overshoot_pct"] = float(max(0.0, beyond.max()) / abs(size) * 100.0)
    # else: a step within the settling band has no meaningful overshoot ratio (stays None)
    w = tt >= max(t0, t1 - WINDOW_S)
    if not w.any():  # no sample in the steady-state window (a gap in the recording): no figure
        return out
    out["ss_error_deg"] = float(np.mean(np.abs(e[w])))
    out["ss_error_max_deg"] = float(np.max(np.abs(e[w])))
    out["limit_cycle_pp_deg"] = float(np.ptp(a[w]))
    return out


def valve_openings_per_s(t_valves, bits, duration) -> dict:
    """Rising edges of each valve output per second."""
    bits = np.asarray(bits, dtype=int)
    res = {}
    for i, name in enumerate(VALVE_NAMES):
        b = (bits >> i) & 1
        rises = int(np.count_nonzero(np.diff(b) > 0)) + int(b.size > 0 and b[0] == 1)
        res[name] = rises / duration if duration > 0 else 0.0
    return res


def overlaps(bits) -> int:
    bits = np.asarray(bits, dtype=int)
    return int(np.count_nonzero(((bits & 0b11) == 0b11) | ((bits & 0b1100) == 0b1100)))


def evaluate(scenario: Scenario, tr: Traces, actuator, angle_offset_s: float = 0.0) -> dict:
    """Metrics of every segment plus loop and safety figures.

    ``actuator`` is the configured RotaryActuator: it gives the stiffness from the measured
    pressures and angle, and the feasible stiffness range at the segment's target angle.
    """
    t = np.asarray(tr.t, float) - angle_offset_s
    phi_deg = np.degrees(np.asarray(tr.phi, float))
    target = np.array([np.nan if scenario.angle_deg(x) is None else scenario.angle_deg(x) for x in t])
    err = phi_deg - target
    p1 = np.interp(t, np.asarray(tr.t_p) - angle_offset_s, tr.p1_gauge) if len(tr.t_p) else np.full_like(t, np.nan)
    p2 = np.interp(t, np.asarray(tr.t_p) - angle_offset_s, tr.p2_gauge) if len(tr.t_p) else np.full_like(t, np.nan)
    k_meas = actuator.stiffness(p1, p2, np.radians(phi_deg))
    segments = []
    for s in scenario.segments:
        d = {"kind": s.kind, "t_start": s.t_start}
        m = (t >= s.t_start) & (t < s.t_end)
        w = m & (t >= max(s.t_start, s.t_end - WINDOW_S))
        if s.kind == "step":
            d.update(step_metrics(t, err, phi_deg, s.angle_deg, s.previous_angle_deg, s.t_start, s.t_end))
            d["step_deg"] = abs(s.angle_deg - s.previous_angle_deg) if s.previous_angle_deg is not None else None
        elif s.kind == "sine":
            d["rms_error_deg"] = _none_if_nan(float(np.sqrt(np.mean(err[m] ** 2)))) if m.any() else None
        ref_angle = s.angle_deg if s.angle_deg is not None else s.sine.offset_deg
        kmin, kmax = actuator.stiffness_range(math.radians(ref_angle), payload_kg=s.payload_kg)
        feasible = bool(np.isfinite(kmin) and kmin * 0.999 <= s.stiffness <= kmax * 1.001)
        if s.kind == "sine":  # the whole swing must be feasible
            ang = np.radians(np.linspace(s.sine.offset_deg - s.sine.amplitude_deg,
                                         s.sine.offset_deg + s.sine.amplitude_deg, 21))
            lo, hi = actuator.stiffness_range(ang, payload_kg=s.payload_kg)
            feasible = bool(np.all(np.isfinite(lo)) and np.all(lo * 0.999 <= s.stiffness)
                            and np.all(s.stiffness <= hi * 1.001))
        d["feasible"] = feasible
        d["feasible_range"] = [_none_if_nan(float(kmin)), _none_if_nan(float(kmax))]
        if feasible and w.any():
            d["stiffness_error_pct"] = _none_if_nan(float(np.mean(np.abs(k_meas[w] - s.stiffness)) / s.stiffness * 100))
        else:
            d["stiffness_error_pct"] = None
        if s.kind == "stiffness":
            d["angle_drift_deg"] = float(np.max(np.abs(phi_deg[m] - phi_deg[m][0]))) if m.any() else None
        segments.append(d)
    duration = scenario.duration
    loop = {}
    tc = np.asarray(tr.t_cmd, float)
    if tc.size > 2:
        periods = tr.cmd_period_s if tr.cmd_period_s is not None else np.diff(tc)
        rate = 1.0 / float(np.median(periods))
        loop["rate_hz"] = float((tc.size - 1) / (tc[-1] - tc[0]))
        loop["period_p99_error_ms"] = float(np.percentile(np.abs(periods - 1.0 / rate), 99) * 1e3)
    else:
        loop.update(rate_hz=0.0, period_p99_error_ms=None)
    lat = np.asarray(tr.latency_s, float)
    loop["latency_p99_ms"] = float(np.percentile(lat, 99) * 1e3) if lat.size else None
    loop["latency_median_ms"] = float(np.median(lat) * 1e3) if lat.size else None
    loop["outer_latency_p99_ms"] = loop["latency_p99_ms"]
    pmax = max(float(np.max(tr.p1_gauge)) if len(tr.p1_gauge) else 0.0,
               float(np.max(tr.p2_gauge)) if len(tr.p2_gauge) else 0.0)
    safety = {"inlet_outlet_overlaps": overlaps(tr.valves), "max_pressure_kpa": pmax / 1e3,
              "valve_openings_per_s": valve_openings_per_s(tr.t_valves, tr.valves, duration)}
    return {"segments": segments, "goals": goals(segments), "loop": loop, "safety": safety}


#: the demo's goals (README): a step into ±0.5° within 0.5 s, overshoot ≤ max(3 %, 0.3°) of it; a sine ≤ 0.5° RMS
GOALS = {"settling_s": 0.5, "overshoot_share": 0.03, "overshoot_deg": 0.3, "sine_rms_deg": 0.5}


def step_meets_goals(settling_s: float | None, overshoot_pct: float | None, step_deg: float) -> bool:
    """A step of ``step_deg`` settled within GOALS' time, its overshoot within max(3 %, 0.3°)."""
    over_deg = (overshoot_pct or 0.0) * abs(step_deg) / 100.0
    return (settling_s is not None and settling_s <= GOALS["settling_s"]
            and over_deg <= max(GOALS["overshoot_share"] * abs(step_deg), GOALS["overshoot_deg"]))


def goals(segments) -> dict:
    """How many steps and sines met the demo's goals (steps within the settling band count
    for none: no step to judge), and which steps missed them (their t_start)."""
    steps = [s for s in segments if s["kind"] == "step" and (s.get("step_deg") or 0.0) > SETTLE_BAND_DEG]
    sines = [s for s in segments if s["kind"] == "sine"]
    missed = [s["t_start"] for s in steps if not step_meets_goals(s["settling_s"], s["overshoot_pct"], s["step_deg"])]
    sines_met = sum(1 for s in sines if s["rms_error_deg"] is not None and s["rms_error_deg"] <= GOALS["sine_rms_deg"])
    return {"steps": len(steps), "steps_met": len(steps) - len(missed), "steps_missed_at_s": missed,
            "sines": len(sines), "sines_met": sines_met}
