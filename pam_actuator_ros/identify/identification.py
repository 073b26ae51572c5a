"""From a recorded Trace to the identified values: runs every fit and combines per-valve results
under the plant file's keys (pure: no ROS)."""
from __future__ import annotations

import math
import time

import numpy as np

from .excitation import Excitation
from .fits import Geometry, Trace, closed_pressures, fit_leak, fit_mechanics, fit_pneumatics

STICTION_VELOCITY = 0.001  # rad/s, the Karnopp band the plant model uses (not identified)


def geometry(regulator: dict, rest_length_m: float, atm: float) -> Geometry:
    """The known part of the model from the valve driver's parameters (volume map, air)."""
    return Geometry(regulator["pneumatics.rest_volume_per_length"] * rest_length_m,
                    regulator["pneumatics.braid_angle_rest"], regulator["pneumatics.polytropic_index"],
                    regulator["pneumatics.temperature"], atm)


def _torque_function(actuator, grav: float):
    """Shaft torque of muscles and gravity, τ(p1, p2, φ), in plain floats: the arm fit evaluates it
    at every integration step (the vectorised model costs ~10× more per scalar call)."""
    m, rig = actuator.muscle, actuator.rig
    a1, a2, a3, a4, a5, a6, fmax = m.a1, m.a2, m.a3, m.a4, m.a5, m.a6, m.max_force
    r, d_per_rad, ksu = actuator.r, actuator.r / actuator.l0 * 100.0, rig.setup_contraction * 100.0
    exp, sin = math.exp, math.sin

    def torque(p1, p2, phi):  # the muscle force law written out twice: a call costs as much as the law
        d = d_per_rad * phi
        k1, k2, q1, q2 = ksu + d, ksu - d, p1 * 1e-3, p2 * 1e-3
        f1 = (a1 * q1 + a2) * exp(a3 * k1) + a4 * k1 * q1 + a5 * q1 + a6
        f2 = (a1 * q2 + a2) * exp(a3 * k2) + a4 * k2 * q2 + a5 * q2 + a6
        f1 = 0.0 if f1 < 0.0 else (fmax if f1 > fmax else f1)
        f2 = 0.0 if f2 < 0.0 else (fmax if f2 > fmax else f2)
        return r * (f1 - f2) - grav * sin(phi)
    return torque


def run_headless(plant, excitation: Excitation, rate_hz: float = 500.0, max_s: float = 90.0) -> Trace:
    """Drive the plant core with the excitation at ``rate_hz`` (the write goes out at the sample
    time; the plant's own switching delay applies) and record what a rig would."""
    dt = 1.0 / rate_hz
    ts, ps, phis, writes = [], [], [], []
    last = None
    atm = plant.atm
    while not excitation.done and plant.t < max_s:
        m = plant.measure()
        t = plant.t
        ts.append(t)
        ps.append((m.p1_abs - atm, m.p2_abs - atm))
        phis.append(m.angle)
        bits = excitation.update(t, m.p1_abs - atm, m.p2_abs - atm, m.angle)
        if bits != last:
            plant.set_valves(bits)
            writes.append((t, bits))
            last = bits
        plant.advance(dt)
    return Trace(np.array(ts), np.array(ps), np.array(phis), writes, dict(excitation.marks))


def identify(trace: Trace, actuator, regulator: dict, payload_kg: float, progress=print) -> dict:
    """Every fit on ``trace``; returns {"identified": {key: value}, "fit": {...}, "per_valve": {...}}."""
    atm = actuator.rig.atmospheric_pressure_pa
    geom = geometry(regulator, actuator.rig.rest_length_m, atm)
    k1, k2 = actuator.contractions(trace.phi)
    kappa = np.column_stack([k1, k2])
    guess = {"inlet_conductance": regulator["valve.inlet_conductance"],
             "outlet_conductance": regulator["valve.outlet_conductance"],
             "inlet_b": regulator["valve.critical_pressure_ratio"],
             "outlet_b": regulator["valve.critical_pressure_ratio"],
             "inlet_delay": regulator["valve.switching_delay"], "outlet_delay": regulator["valve.switching_delay"],
             "supply_pressure": regulator["pneumatics.supply_pressure"],
             "dead_volume": regulator["pneumatics.dead_volume"]}
    fit, per = {}, {}
    for i in (0, 1):
        t0 = time.monotonic()
        vals, rmse = fit_pneumatics(trace, i, geom, kappa[:, i], guess,
                                    [n for n in trace.marks if n == f"volume_m{i + 1}"])
        per[f"m{i + 1}"] = vals
        fit[f"pneumatics_m{i + 1}"] = {"rmse": rmse, "unit": "Pa"}
        progress(f"muscle {i + 1}: inlet C {vals['inlet_conductance']:.3e} b {vals['inlet_b']:.3f} delay "
                 f"{vals['inlet_delay'] * 1e3:.2f} ms; outlet C {vals['outlet_conductance']:.3e} b "
                 f"{vals['outlet_b']:.3f} "
                 f"delay {vals['outlet_delay'] * 1e3:.2f} ms; supply {vals['supply_pressure'] / 1e3:.1f} kPa; dead "
                 f"volume {vals['dead_volume'] * 1e6:.2f} cm³ (RMSE {rmse / 1e3:.2f} kPa, {time.monotonic() - t0:.1f} "
                 "s)")
    mean = lambda *xs: float(np.mean(xs))  # noqa: E731
    m1, m2 = per["m1"], per["m2"]
    ident = {
        "valves.inlet_conductance_m3_s_pa": mean(m1["inlet_conductance"], m2["inlet_conductance"]),
        "valves.outlet_conductance_m3_s_pa": mean(m1["outlet_conductance"], m2["outlet_conductance"]),
        "valves.critical_pressure_ratio": mean(m1["inlet_b"], m1["outlet_b"], m2["inlet_b"], m2["outlet_b"]),
        "valves.switching_delay_s": mean(m1["inlet_delay"], m1["outlet_delay"], m2["inlet_delay"], m2["outlet_delay"]),
        "pneumatics.supply_pressure_pa": mean(m1["supply_pressure"], m2["supply_pressure"]),
        "pneumatics.dead_volume_m3": mean(m1["dead_volume"], m2["dead_volume"]),
    }
    rates, rmse = fit_leak(trace, "leak", geom, kappa, ident["pneumatics.dead_volume_m3"])
    ident["leak_rate_pa_s"] = max(rates)
    per["leak_rate_pa_s"] = {"m1": rates[0], "m2": rates[1]}
    fit["leak"] = {"rmse": rmse, "unit": "Pa"}
    progress(f"leak: {rates[0]:.0f} / {rates[1]:.0f} Pa/s (muscle 1 / 2; RMSE {rmse / 1e3:.2f} kPa)")
    ld = actuator.load
    grav = (payload_kg * ld.arm_length_m + ld.arm_mass_kg * ld.arm_com_m) * ld.gravity_m_s2
    torque = _torque_function(actuator, grav)
    j0 = ld.arm_inertia_kgm2 + payload_kg * ld.arm_length_m ** 2
    names = [n for n in trace.marks if n.startswith("arm_")]
    t0 = time.monotonic()
    vd = ident["pneumatics.dead_volume_m3"]
    delay = ident["valves.switching_delay_s"]

    def free_pressures(idx):
        # from the first sample after the window's last opening has closed (+ delay, + 10 ms)
        t = trace.t[idx]
        inside = [(tw, bits) for tw, bits in trace.writes if t[0] <= tw < t[-1]]  # the next step starts at t[-1]
        last_open = max((tw for tw, bits in inside if bits), default=t[0])
        closed = min((tw for tw, bits in inside if not bits and tw > last_open), default=last_open)
        k = int(np.searchsorted(t, closed + delay + 0.01))
        if k > len(idx) - 10:  # no free motion to speak of: measured pressures throughout
            return len(idx), None
        return k, closed_pressures(trace, idx[k:], geom, actuator.contractions, vd)
    mech, rmse = fit_mechanics(trace, names, torque, STICTION_VELOCITY,
                               {"inertia": j0, "viscous_friction": regulator.get("observer.damping", 0.1),
                                "coulomb_friction": 0.05}, free_pressures)
    ident["load.arm_inertia_kgm2"] = mech["inertia"] - payload_kg * ld.arm_length_m ** 2
    ident["mechanics.viscous_friction_nms_rad"] = mech["viscous_friction"]
    ident["mechanics.coulomb_friction_nm"] = mech["coulomb_friction"]
    fit["arm"] = {"rmse": rmse, "unit": "rad"}
    progress(f"arm: inertia {mech['inertia']:.2e} kg·m² with the {payload_kg:g} kg payload "
             f"({ident['load.arm_inertia_kgm2']:.2e} without), viscous {mech['viscous_friction']:.3f} N·m·s/rad, "
             f"Coulomb {mech['coulomb_friction']:.3f} N·m (RMSE {math.degrees(rmse):.3f}°, {time.monotonic() - t0:.1f} "
             "s)")
    return {"identified": ident, "fit": fit, "per_valve": per}
