"""Demo figures: angle vs target, pressures vs set-points, valve activity, stiffness."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import VALVE_NAMES, Traces  # noqa: E402
from .scenario import Scenario  # noqa: E402


def event_labels(scenario: Scenario) -> list[tuple[float, str]]:
    """(time, text) of what each event changes besides the angle: stiffness, method, payload
    (a payload change does not show in the angle, so it is named where it happens)."""
    out = []
    for prev, s in zip(scenario.segments, scenario.segments[1:]):
        what = []
        if s.stiffness != prev.stiffness:
            what.append(f"K* {s.stiffness:g}")
        if s.method != prev.method:
            what.append(f"method {s.method}")
        if s.payload_kg != prev.payload_kg:
            what.append(f"payload {s.payload_kg:g} kg")
        if what:
            out.append((s.t_start, ", ".join(what)))
    return out


def _events(ax, scenario: Scenario, labels: bool = False):
    for s in scenario.segments[1:]:
        ax.axvline(s.t_start, color="0.85", lw=0.8, zorder=0)
    if labels:
        for t, text in event_labels(scenario):
            # at the foot of the line: the legend sits at the top right
            ax.annotate(text, (t, 0.0), xycoords=("data", "axes fraction"), xytext=(2, 3),
                        textcoords="offset points", va="bottom", fontsize=7, color="0.35", rotation=90)


def plot_all(scenario: Scenario, tr: Traces, actuator, out: Path, set_points: dict | None = None) -> list[Path]:
    """Write the four PNGs into ``out``; ``set_points`` may hold t, p1, p2 pressure set-points [Pa gauge]."""
    out.mkdir(parents=True, exist_ok=True)
    files = []
    t = tr.t
    phi = np.degrees(tr.phi)
    target = np.array([np.nan if scenario.angle_deg(x) is None else scenario.angle_deg(x) for x in t])

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    a1.plot(t, target, "k--", lw=1, label="target (raw)")
    a1.plot(t, phi, "C0", lw=1.2, label="angle (plant ground truth)")
    a1.set_ylabel("angle [°]")
    a1.legend(loc="upper right")
    a1.set_title("Arm angle vs target")
    a2.plot(t, phi - target, "C3", lw=0.8)
    a2.axhspan(-0.5, 0.5, color="C2", alpha=0.15, label="±0.5°")
    a2.set_ylabel("error [°]")
    a2.set_xlabel("time [s]")
    a2.set_ylim(-3, 3)
    a2.legend(loc="upper right")
    for a in (a1, a2):
        _events(a, scenario, labels=a is a1)
        a.grid(alpha=0.3)
    files.append(out / "angle.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 4.5))
    ax.plot(tr.t_p, tr.p1_gauge / 1e3, "C0", lw=1, label="muscle 1 (truth)")
    ax.plot(tr.t_p, tr.p2_gauge / 1e3, "C1", lw=1, label="muscle 2 (truth)")
    if set_points and len(set_points.get("t", [])):
        ax.plot(set_points["t"], np.asarray(set_points["p1"]) / 1e3, "C0--", lw=0.8,
                label="muscle 1 feed-forward set-point")
        ax.plot(set_points["t"], np.asarray(set_points["p2"]) / 1e3, "C1--", lw=0.8,
                label="muscle 2 feed-forward set-point")
    ax.axhline(actuator.p_max / 1e3, color="C3", lw=0.8, ls=":", label="p_max")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("gauge pressure [kPa]")
    ax.set_title("Muscle pressures vs feed-forward set-points")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), fontsize=8, ncol=5, frameon=False)
    ax.grid(alpha=0.3)
    _events(ax, scenario, labels=True)
    files.append(out / "pressures.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 3.5))
    bits = np.asarray(tr.valves, int)
    for i, name in enumerate(VALVE_NAMES):
        ax.fill_between(tr.t_valves, i, i + 0.8 * ((bits >> i) & 1), step="post", color=f"C{i}", lw=0)
    ax.set_yticks([i + 0.4 for i in range(4)], [n.replace("_", " ") for n in VALVE_NAMES])
    ax.set_xlabel("time [s]")
    ax.set_title("Valve outputs driven by the I/O module (plant ground truth)")
    _events(ax, scenario)
    files.append(out / "valves.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 4))
    p1 = np.interp(t, tr.t_p, tr.p1_gauge)
    p2 = np.interp(t, tr.t_p, tr.p2_gauge)
    k = actuator.stiffness(p1, p2, tr.phi)
    cmd = np.array([scenario.segment_at(x).stiffness for x in t])
    ax.plot(t, k, "C0", lw=1, label="achieved (model at measured pressures and angle)")
    ax.plot(t, cmd, "k--", lw=1, label="commanded")
    for s in scenario.segments:
        ref = s.angle_deg if s.angle_deg is not None else s.sine.offset_deg
        lo, hi = actuator.stiffness_range(np.radians(ref), payload_kg=s.payload_kg)
        ax.fill_between([s.t_start, s.t_end], lo, hi, color="C2", alpha=0.1, lw=0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("stiffness [N·m/rad]")
    ax.set_title("Joint stiffness: achieved vs commanded (green: feasible range at the target)")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    files.append(out / "stiffness.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    return files
