"""`pam-actuator characteristics [--out DIR]`: the paper's figures from the configured model, PNG + CSV.

* fig3_isobaric_force: F(κ) isobars 0 … p_max in 100 kPa steps (paper Fig. 3).
* fig5_antagonistic_force: passive muscle at p_max against the active one at each isobar, forces
  over Δκ (= κ1 − κ_su) and angle; the crossings are the stable positions A, B, … (Fig. 5). Solid:
  muscle 1 active; dashed: the other half of the trajectory, roles swapped.
* fig6_torque_su600: M(Δκ) from the set-up 600/600 kPa, one muscle's pressure lowered in steps
  while the other stays at (is raised back to) p_max — the classic method (Fig. 6).
* fig7_torque_su200: M(Δκ) from the stiff set-up at equal low pressure, the active muscle raised (Fig. 7).
* stiffness_vs_angle: K at the stable position along each method's pressure path. Classic:
  one muscle lowered from 600/600, the other held at p_max. Passive spring: the passive muscle's
  valves closed at the 600/600 set-up, so its pressure follows the trapped air (polytropic,
  braid volume of the plant parameters), the active muscle vented. Stiff: both at the low set-up
  pressure, the active one raised. K = −dM/dφ at the momentary pressures (RotaryActuator.stiffness).
Pure muscle characteristics: no gravity or payload (the paper's figures are of the muscles alone).
"""
from __future__ import annotations

import argparse
import csv
import string
from pathlib import Path

import numpy as np

from ..model import LoadParams, Muscle, RotaryActuator, load_muscle, load_rig
from ..params import ParamError
from ..paths import config_file
from .main import UsageError

KPA = 1e3


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--out", default="characteristics",
                   help="output directory for PNG + CSV (default: ./characteristics)")
    p.add_argument("--muscle", default="muscle_mas20.yaml", help="muscle file (config name or path)")
    p.add_argument("--rig", default="rig.yaml", help="rig file (config name or path)")
    p.add_argument("--plant", default="plant.yaml",
                   help="plant file for the passive spring's muscle volume (defaults if absent)")
    p.add_argument("--step-kpa", type=float, default=100.0, help="isobar spacing [kPa]")
    p.add_argument("--stiff-kpa", type=float, default=200.0, help="set-up pressure of the stiff method (Fig. 7) [kPa]")


# --- computation -------------------------------------------------------------------------------
def _isobars(p_max: float, step: float) -> np.ndarray:
    n = int(np.floor(p_max / step + 1e-9))
    return np.arange(n + 1) * step


def _stable_points(act: RotaryActuator, p1, p2):
    """Stable positions for pressure pairs: (φ, valid) — valid where a true torque balance exists."""
    p1, p2 = np.broadcast_arrays(np.asarray(p1, float), np.asarray(p2, float))
    phi = np.atleast_1d(act.equilibrium(p1, p2))
    resid = np.abs(act.torque(p1, p2, phi))
    scale = act.r * act.muscle.max_force
    inside = np.abs(phi) < act.rig.stroke_angle_rad * (1 - 1e-9)
    return phi, inside & (resid < 1e-6 * scale)


def _balance_pressure(act: RotaryActuator, force_other, kappa):
    """Pressure that makes a muscle at contraction κ pull ``force_other``; NaN where it cannot."""
    m = act.muscle
    with np.errstate(divide="ignore", invalid="ignore"):
        p = (force_other - m.h(kappa)) / m.g(kappa)
    ok = (force_other > 0) & (p >= m.slack_pressure(kappa)) & (p <= act.p_max) & \
        (p <= m.saturation_pressure(kappa)) & (p >= 0)
    return np.where(ok, p, np.nan)


def _passive_pressure(act: RotaryActuator, kappa, pneu):
    """Gauge pressure of a muscle closed at p_max at the set-up, after moving to κ (p·Vⁿ = const)."""
    from ..plant import braid_volume
    v0 = pneu.rest_volume_per_length_m2 * act.l0

    def vol(k):
        return braid_volume(k, v0, pneu.braid_angle_rest_deg) + pneu.dead_volume_m3

    atm = act.rig.atmospheric_pressure_pa
    p_abs = (act.p_max + atm) * (vol(act.rig.setup_contraction) / vol(kappa)) ** pneu.polytropic_index
    return p_abs - atm


def stiffness_paths(act: RotaryActuator, pneu, p_stiff: float, n: int = 241) -> dict:
    """φ grid over the stroke and, per method, the pressures holding each φ and K there (NaN: not reachable)."""
    lim = act.rig.stroke_angle_rad
    phi = np.linspace(-lim, lim, n)
    k1, k2 = act.contractions(phi)
    m = act.muscle
    neg = phi < 0
    pm = np.full_like(phi, act.p_max)
    out = {"phi": phi}

    def method(name, p_hold1, p_hold2):
        # φ < 0: muscle 1 extends → muscle 1 is the one adjusted (balance pressure), muscle 2 holds;
        # φ ≥ 0: the other way round. Which one is adjusted is what distinguishes the methods.
        p1 = np.where(neg, _balance_pressure(act, m.force(p_hold2, k2), k1), p_hold1)
        p2 = np.where(neg, p_hold2, _balance_pressure(act, m.force(p_hold1, k1), k2))
        ok = np.isfinite(p1) & np.isfinite(p2)
        k = np.where(ok, act.stiffness(np.nan_to_num(p1), np.nan_to_num(p2), phi), np.nan)
        out[name] = (np.where(ok, p1, np.nan), np.where(ok, p2, np.nan), k)

    method("classic", pm, pm)
    method("passive", _passive_pressure(act, k1, pneu), _passive_pressure(act, k2, pneu))
    # stiff: the *raised* muscle is the one that contracts; φ < 0 means muscle 2 contracts
    ps = np.full_like(phi, p_stiff)
    p2 = np.where(neg, _balance_pressure(act, m.force(ps, k1), k2), ps)
    p1 = np.where(neg, ps, _balance_pressure(act, m.force(ps, k2), k1))
    ok = np.isfinite(p1) & np.isfinite(p2)
    out["stiff"] = (np.where(ok, p1, np.nan), np.where(ok, p2, np.nan),
                    np.where(ok, act.stiffness(np.nan_to_num(p1), np.nan_to_num(p2), phi), np.nan))
    return out


# --- output --------------------------------------------------------------------------------------
def _write_csv(path: Path, header: list[str], columns: list[np.ndarray]):
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for row in np.column_stack(columns):
            w.writerow([f"{v:.6g}" for v in row])


def _angle_axis(ax, act):
    """Top axis: arm angle [deg] for the Δκ [%] of the bottom axis (φ = Δκ·l0/r)."""
    f = act.l0 / act.r * 180 / np.pi / 100
    sec = ax.secondary_xaxis("top", functions=(lambda d: d * f, lambda a: a / f))
    sec.set_xlabel("arm angle φ [deg]")


def generate(out: Path, act: RotaryActuator, pneu, step_kpa: float = 100.0, stiff_kpa: float = 200.0) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    m, rig = act.muscle, act.rig
    p_max_kpa = act.p_max / KPA
    iso = _isobars(p_max_kpa, step_kpa)
    colors = plt.cm.viridis(np.linspace(0, 0.92, len(iso)))
    files = []
    stable_rows = []

    # Fig. 3 — isobaric force
    kk = np.linspace(0, rig.max_contraction, 251)
    F = [m.force(p * KPA, kk) for p in iso]
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for p, f, c in zip(iso, F, colors):
        ax.plot(kk * 100, f, color=c, label=f"{p:g} kPa")
    ax.set(xlabel="contraction κ [%]", ylabel="muscle force F [N]",
           title="Fig. 3 — isobaric force/contraction characteristics")
    ax.set_xlim(0, rig.max_contraction * 100)
    ax.set_ylim(0, m.max_force * 1.05)
    ax.grid(alpha=0.3)
    ax.legend(title="pressure", fontsize=8)
    files += _save(fig, out / "fig3_isobaric_force.png", plt)
    _write_csv(out / "fig3_isobaric_force.csv", ["contraction_pct"] + [f"force_n_{p:g}kpa" for p in iso],
               [kk * 100] + F)
    files.append(out / "fig3_isobaric_force.csv")

    # Fig. 5 — antagonistic force characteristic
    lim = rig.stroke_angle_rad
    phi = np.linspace(-lim, lim, 401)
    k1, k2 = act.contractions(phi)
    dk = (k1 - rig.setup_contraction) * 100
    f_pass2 = m.force(act.p_max, k2)
    f_pass1 = m.force(act.p_max, k1)
    act1 = [m.force(p * KPA, k1) for p in iso]
    act2 = [m.force(p * KPA, k2) for p in iso]
    fig, ax = plt.subplots(figsize=(11, 5.5))
    ax.plot(dk, f_pass2, "k-", lw=2.2, label=f"passive muscle 2 at {p_max_kpa:g} kPa")
    ax.plot(dk, f_pass1, "k--", lw=2.2, label=f"passive muscle 1 at {p_max_kpa:g} kPa")
    phi1, ok1 = _stable_points(act, iso * KPA, act.p_max)
    phi2, ok2 = _stable_points(act, act.p_max, iso * KPA)
    pts = []
    for i, (p, c) in enumerate(zip(iso, colors)):
        ax.plot(dk, act1[i], "-", color=c, label=f"active muscle at {p:g} kPa")
        ax.plot(dk, act2[i], "--", color=c)
        for ph, ok, who, p1, p2 in ((phi1[i], ok1[i], 1, p, p_max_kpa), (phi2[i], ok2[i], 2, p_max_kpa, p)):
            if ok and not (who == 2 and p == p_max_kpa):  # the p_max/p_max point belongs to both halves
                pts.append((float(ph), p1, p2))
    # letters A, B, … from the left, as in the paper's Fig. 5
    for lab, (ph, p1, p2) in zip(string.ascii_uppercase + string.ascii_lowercase, sorted(pts)):
        kx1, _ = act.contractions(ph)
        fx = float(m.force(p1 * KPA, kx1))
        dkx = (float(kx1) - rig.setup_contraction) * 100
        ax.plot(dkx, fx, "o", color="red", ms=6, zorder=5)
        ax.annotate(lab, (dkx, fx), textcoords="offset points", xytext=(4, 6), fontsize=8, color="red")
        stable_rows.append(("fig5", lab, p1, p2, dkx, np.degrees(ph), fx, act.stiffness(p1 * KPA, p2 * KPA, ph)))
    ax.plot([], [], "o", color="red", label="stable positions (F1 = F2)")
    ax.set(xlabel="Δκ = κ1 − κ_su [%]", ylabel="muscle force F [N]",
           title="Fig. 5 — antagonistic characteristic\n"
                 "(solid: muscle 1 active, dashed: muscle 2 active, roles swapped)")
    ax.set_xlim(dk[0], dk[-1])
    ax.set_ylim(0, m.max_force * 1.05)
    _angle_axis(ax, act)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    files += _save(fig, out / "fig5_antagonistic_force.png", plt)
    _write_csv(out / "fig5_antagonistic_force.csv",
               ["dkappa_pct", "angle_deg", f"f_passive2_{p_max_kpa:g}kpa_n", f"f_passive1_{p_max_kpa:g}kpa_n"]
               + [f"f_active1_{p:g}kpa_n" for p in iso] + [f"f_active2_{p:g}kpa_n" for p in iso],
               [dk, np.degrees(phi), f_pass2, f_pass1] + act1 + act2)
    files.append(out / "fig5_antagonistic_force.csv")

    # Fig. 6 / Fig. 7 — torque characteristics
    lowered = [(p_max_kpa - d, p_max_kpa) for d in iso] + [(p_max_kpa, p_max_kpa - d) for d in iso[1:]]
    raise_range = iso[iso <= p_max_kpa - stiff_kpa + 1e-9]
    raised = [(stiff_kpa + d, stiff_kpa) for d in raise_range] + [(stiff_kpa, stiff_kpa + d) for d in raise_range[1:]]
    for fig_id, name, pairs, title in (
            ("fig6", "fig6_torque_su600", lowered,
             f"Fig. 6 — torque, set-up {p_max_kpa:g}/{p_max_kpa:g} kPa (classic: one muscle lowered)"),
            ("fig7", "fig7_torque_su200", raised,
             f"Fig. 7 — torque, stiff set-up {stiff_kpa:g}/{stiff_kpa:g} kPa (active muscle raised)")):
        fig, ax = plt.subplots(figsize=(8.5, 5.5))
        cols = plt.cm.coolwarm(np.linspace(0, 1, len(pairs)))
        order = np.argsort([p1 - p2 for p1, p2 in pairs])
        torques = []
        for j, idx in enumerate(order):
            p1, p2 = pairs[idx]
            t = act.torque(p1 * KPA, p2 * KPA, phi)
            torques.append((p1, p2, t))
            ax.plot(dk, t, color=cols[j], label=f"p1/p2 = {p1:g}/{p2:g} kPa")
        p1s = np.array([t[0] for t in torques]) * KPA
        p2s = np.array([t[1] for t in torques]) * KPA
        phs, oks = _stable_points(act, p1s, p2s)
        letters = iter(string.ascii_uppercase + string.ascii_lowercase)
        for ph, ok, p1, p2 in zip(phs, oks, p1s, p2s):
            if not ok:
                continue
            lab = next(letters)
            dkx = float(act.r * ph / act.l0 * 100)
            ax.plot(dkx, 0, "o", color="k", ms=5, zorder=5)
            ax.annotate(lab, (dkx, 0), textcoords="offset points", xytext=(2, 5), fontsize=8)
            stable_rows.append((fig_id, lab, p1 / KPA, p2 / KPA, dkx, np.degrees(ph), 0.0, act.stiffness(p1, p2, ph)))
        ax.plot([], [], "ko", label="stable positions (M = 0)")
        ax.axhline(0, color="k", lw=0.6)
        ax.set(xlabel="Δκ = κ1 − κ_su [%]", ylabel="shaft torque M [N·m]", title=title)
        ax.set_xlim(dk[0], dk[-1])
        _angle_axis(ax, act)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2, loc="best")
        files += _save(fig, out / f"{name}.png", plt)
        columns = ["dkappa_pct", "angle_deg"] + [f"torque_nm_{a:g}_{b:g}kpa" for a, b, _ in torques]
        _write_csv(out / f"{name}.csv", columns,
                   [dk, np.degrees(phi)] + [t for _, _, t in torques])
        files.append(out / f"{name}.csv")

    # stiffness vs angle, three methods
    sp = stiffness_paths(act, pneu, stiff_kpa * KPA)
    deg = np.degrees(sp["phi"])
    fig, (ax, axp) = plt.subplots(2, 1, figsize=(8, 7.5), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    labels = {"classic": f"classic (set-up {p_max_kpa:g}/{p_max_kpa:g} kPa, one muscle lowered)",
              "passive": f"passive spring (passive muscle closed at {p_max_kpa:g} kPa)",
              "stiff": f"stiff actuator (set-up {stiff_kpa:g}/{stiff_kpa:g} kPa, active muscle raised)"}
    style = {"classic": "tab:blue", "passive": "tab:green", "stiff": "tab:red"}
    for k, lab in labels.items():
        p1, p2, K = sp[k]
        ax.plot(deg, K, color=style[k], lw=2, label=lab)
        axp.plot(deg, p1 / KPA, color=style[k], lw=1.5)
        axp.plot(deg, p2 / KPA, color=style[k], lw=1.5, ls="--")
    ax.axvspan(-np.degrees(rig.max_angle_rad), np.degrees(rig.max_angle_rad), color="0.9", zorder=0,
               label="commanded angle range")
    ax.set(ylabel="stiffness K [N·m/rad]", title="Stiffness at the stable position vs arm angle")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center")
    axp.plot([], [], "k-", label="p1")
    axp.plot([], [], "k--", label="p2")
    axp.set(xlabel="arm angle φ [deg]", ylabel="gauge pressure [kPa]")
    axp.grid(alpha=0.3)
    axp.legend(fontsize=7)
    files += _save(fig, out / "stiffness_vs_angle.png", plt)
    cols, header = [deg], ["angle_deg"]
    for k in labels:
        p1, p2, K = sp[k]
        cols += [p1 / KPA, p2 / KPA, K]
        header += [f"{k}_p1_kpa", f"{k}_p2_kpa", f"{k}_stiffness_nm_per_rad"]
    _write_csv(out / "stiffness_vs_angle.csv", header, cols)
    files.append(out / "stiffness_vs_angle.csv")

    with (out / "stable_points.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["figure", "label", "p1_kpa", "p2_kpa", "dkappa_pct", "angle_deg", "force_n",
                    "stiffness_nm_per_rad"])
        for r in stable_rows:
            w.writerow([r[0], r[1]] + [f"{float(v):.6g}" for v in r[2:]])
    files.append(out / "stable_points.csv")
    return files


def _save(fig, path: Path, plt) -> list[Path]:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def run(args) -> int:
    try:
        muscle = Muscle(load_muscle(config_file(args.muscle)))
        rig = load_rig(config_file(args.rig))
    except (ParamError, FileNotFoundError) as e:
        raise UsageError(str(e)) from None
    from ..plant import PlantParams, load_plant_params
    try:
        plant_path = config_file(args.plant)
        pneu = load_plant_params(plant_path).pneumatics if plant_path.is_file() else PlantParams().pneumatics
    except FileNotFoundError:
        pneu = PlantParams().pneumatics
    except ParamError as e:
        raise UsageError(str(e)) from None
    if not (0 < args.step_kpa <= rig.max_pressure_pa / KPA):
        raise UsageError(f"--step-kpa must be in (0, {rig.max_pressure_pa / KPA:g}]")
    if not (0 <= args.stiff_kpa <= rig.max_pressure_pa / KPA):
        raise UsageError(f"--stiff-kpa must be in [0, {rig.max_pressure_pa / KPA:g}]")
    # the figures are of the muscles alone: no arm, no payload
    act = RotaryActuator(muscle, rig, LoadParams(payload_kg=0.0, arm_mass_kg=0.0))
    out = Path(args.out)
    try:
        files = generate(out, act, pneu, args.step_kpa, args.stiff_kpa)
    except OSError as e:
        raise UsageError(f"cannot write to {out}: {e.strerror or e}") from None
    for f in files:
        print(f"wrote {f}")
    return 0
