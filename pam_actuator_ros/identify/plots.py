"""Measured vs fitted responses of `identify --plot` (matplotlib, PNG)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .fits import _segments, simulate_muscle
from .identification import geometry


def plot_fits(trace, result, actuator, regulator: dict, out_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = trace.t[0]
    geom = geometry(regulator, actuator.rig.rest_length_m, actuator.rig.atmospheric_pressure_pa)
    k1, k2 = actuator.contractions(trace.phi)
    files = []
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    for i, (ax, kappa) in enumerate(zip(axes, (k1, k2))):
        segs = _segments(trace, i)
        for name in trace.marks:
            if name == f"volume_m{i + 1}":
                idx = np.flatnonzero(trace.window(name))
                segs.append((int(idx[0]), int(idx[-1])))
        sim = simulate_muscle(result["per_valve"][f"m{i + 1}"], trace, i, geom, kappa, segs)
        ax.plot(trace.t - t0, trace.p[:, i] / 1e3, lw=0.6, color="0.4", label="measured")
        ax.plot(trace.t - t0, sim / 1e3, lw=0.8, color="C3", label="model (restarted at each segment)")
        ax.set_ylabel(f"muscle {i + 1} [kPa gauge]")
        rmse = result["fit"][f"pneumatics_m{i + 1}"]["rmse"]
        ax.set_title(f"muscle {i + 1}: valves and volume, RMSE {rmse / 1e3:.2f} kPa", fontsize=9)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    f = out_dir / "identify_pneumatics.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(f)
    fig, ax = plt.subplots(figsize=(11, 3.5))
    ax.plot(trace.t - t0, np.degrees(trace.phi), lw=0.7, color="0.3")
    for name, (a, b) in trace.marks.items():
        if name.startswith("arm_"):
            ax.axvspan(a - t0, b - t0, color="C0", alpha=0.12)
    ident = result["identified"]
    ax.set_title(f"arm angle (shaded: the motion windows fitted); inertia {ident['load.arm_inertia_kgm2']:.2e} kg·m², "
                 f"viscous {ident['mechanics.viscous_friction_nms_rad']:.3f}, Coulomb "
                 f"{ident['mechanics.coulomb_friction_nm']:.3f} N·m, RMSE "
                 f"{math.degrees(result['fit']['arm']['rmse']):.3f}°",
                 fontsize=9)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("angle [°]")
    fig.tight_layout()
    f = out_dir / "identify_arm.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(f)
    return files
