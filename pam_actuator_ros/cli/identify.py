"""`pam-actuator identify (--sim [--plant-file F] | --hardware) --out PARAMS.yaml [--plot DIR] [--json]`:
measure the rig's valves, volumes and arm and write them as a parameter overlay.

Drives the excitation (identify/excitation.py, ~30 s of rig time) through the valve driver's
direct mode in this process, then fits (identify/fits.py). With --hardware nothing else may be
master of the bus: stop `bringup` first. The overlay sets the valve driver's valve.* and
pneumatics.* values and the controller's observer damping, and, where the measured supply is below
the rig's p_max, a copy of the rig file with p_max lowered to it (PARAMS_rig.yaml); load it with
`bringup --overlay PARAMS.yaml` or `demo --overlay PARAMS.yaml`.
"""
from __future__ import annotations

import json
import math
import re
import sys
import time
from pathlib import Path

import yaml

from .bringup import plant_file_arg
from .main import UsageError

#: the share of late valve writes (bus.emulated.LATE_RPDO_S) above which a --sim run warns: none on a
#: quiet host, 4-6 % beside three CPU hogs (2026-12-24), where the switching delays came out 0.2-1 ms long
LATE_WARN = 0.01
#: a supply measured at least this far below the rig's p_max lowers p_max to it (write_rig); closer,
#: it is the fit's scatter (a 550-kPa supply came out 549.99 kPa)
SUPPLY_BELOW_PMAX = 10e3


def add_arguments(p):
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--sim", action="store_true", help="against the simulated plant (config/sim.yaml)")
    mode.add_argument("--hardware", action="store_true", help="against the rig (config/hardware.yaml, SocketCAN)")
    p.add_argument("--plant-file", default=None, help="--sim: plant parameter file (default: config/plant.yaml)")
    p.add_argument("--params", default=None, help="parameter file of the graph (default: sim.yaml or hardware.yaml)")
    p.add_argument("--overlay", action="append", default=[], metavar="FILE",
                   help="parameter file loaded after --params (repeatable)")
    p.add_argument("--ready-timeout", type=float, default=15.0, help="seconds to wait for the devices")
    p.add_argument("--out", required=True, help="parameter overlay to write (YAML)")
    p.add_argument("--plot", default=None, help="directory for measured-vs-fitted plots (PNG)")
    p.add_argument("--json", action="store_true", help="last stdout line: the result as one JSON object")


# identified key (plant.yaml schema) -> (node, parameter) in the overlay
OVERLAY = {
    "valves.inlet_conductance_m3_s_pa": ("valve_driver", "valve.inlet_conductance"),
    "valves.outlet_conductance_m3_s_pa": ("valve_driver", "valve.outlet_conductance"),
    "valves.critical_pressure_ratio": ("valve_driver", "valve.critical_pressure_ratio"),
    "valves.switching_delay_s": ("valve_driver", "valve.switching_delay"),
    "pneumatics.supply_pressure_pa": ("valve_driver", "pneumatics.supply_pressure"),
    "pneumatics.dead_volume_m3": ("valve_driver", "pneumatics.dead_volume"),
    "mechanics.viscous_friction_nms_rad": ("position_controller", "observer.damping"),
}


def _late_share(ctx: dict) -> float | None:
    """The share of valve writes the simulated I/O module handled late; None on the rig."""
    n = ctx.get("sim_writes")
    return ctx["sim_writes_late"] / n if n else None


def write_overlay(path: Path, identified: dict, how: str, rig_file: Path | None = None):
    """The overlay; ``rig_file``: a rig file (write_rig) every node is to load instead of its own."""
    doc = {}
    for key, (node, param) in OVERLAY.items():
        doc.setdefault(f"/**/{node}", {"ros__parameters": {}})["ros__parameters"][param] = float(identified[key])
    if rig_file is not None:
        doc["/**"] = {"ros__parameters": {"rig_file": str(rig_file.resolve())}}
    header = (f"# Written by `pam-actuator identify` {time.strftime('%Y-%m-%d %H:%M:%S')}: {how}.\n"
              f"# Load as an overlay: pam-actuator bringup --overlay {path.name} (or demo --overlay).\n"
              f"# Not a parameter (rig file key): load.arm_inertia_kgm2 = {identified['load.arm_inertia_kgm2']:.4g} "
              f"kg·m²; Coulomb friction {identified['mechanics.coulomb_friction_nm']:.3g} N·m; "
              f"leak {identified['leak_rate_pa_s']:.0f} Pa/s.\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + yaml.safe_dump(doc, sort_keys=True))


def write_rig(path: Path, rig_file: Path, supply: float) -> float:
    """``rig_file`` with its p_max (rig.max_pressure_pa) lowered to the measured ``supply`` (gauge
    Pa, down to a whole kPa), written to ``path``; returns that p_max. Planned above the supply, a
    muscle sits at the supply with its inlet open while the step waits: on plant_id_low (550 kPa
    for a p_max of 600) mixed_steps' last four steps settled in 1.5–1.8 s, 0.38–0.53 s with a p_max
    of 540 (headless, the graph's tuning and delays)."""
    text = rig_file.read_text()
    doc = yaml.safe_load(text)
    p_max = math.floor(supply / 1e3) * 1e3
    doc["rig"]["max_pressure_pa"] = p_max
    # the one value changed in place, the file's comments kept; unless that edit does not parse
    # back to exactly the intended content (another layout), then the whole file is dumped
    edited, n = re.subn(r"^(\s+max_pressure_pa:\s*)([^#\n]*?)\s*(#.*)?$",
                        lambda m: f"{m.group(1)}{p_max:.1f}  # the supply identify measured ({rig_file.name}: "
                                  f"{m.group(2)}{', ' + m.group(3)[1:].strip() if m.group(3) else ''})",
                        text, flags=re.M)
    body = edited if n == 1 and yaml.safe_load(edited) == doc else yaml.safe_dump(doc, sort_keys=False,
                                                                                 allow_unicode=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"# {rig_file.name} with p_max lowered to the supply `pam-actuator identify` measured "
                    f"({supply / 1e3:.1f} kPa).\n" + body)
    return p_max


def run(args) -> int:
    from ..bringup.graph import ParamsFileError
    from ..identify.excitation import Excitation
    from ..identify.identification import identify
    from ..identify.session import SessionAborted, record
    from ..paths import config_file
    say = (lambda *a, **k: print(*a, file=sys.stderr, **k)) if args.json else print
    params = Path(config_file(args.params or ("sim.yaml" if args.sim else "hardware.yaml")))
    if not params.is_file():
        raise UsageError(f"parameter file not found: {params}")
    if args.plant_file and not args.sim:
        raise UsageError("--plant-file needs --sim")
    plant_file = plant_file_arg(args.plant_file)
    overlays = [config_file(f) for f in args.overlay]
    for f in overlays:
        if not f.is_file():
            raise UsageError(f"parameter file not found: {f}")
    t0 = time.monotonic()
    top = 570e3
    try:
        trace, ctx = record(params, Excitation(top_pressure=top), sim=args.sim, plant_file=plant_file,
                            progress=say, ready_timeout=args.ready_timeout, params_files=overlays)
    except SessionAborted as e:
        print(f"pam-actuator identify: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # before the excitation (after it started: a SessionAborted)
        print("pam-actuator identify: interrupted: all valves closed, nothing written", file=sys.stderr)
        return 130
    except ParamsFileError as e:
        raise UsageError(str(e))
    say(f"excitation done: {ctx['rig_time_s']:.1f} s of rig time, {len(trace.t)} samples, "
        f"{len(trace.writes)} valve writes; fitting")
    from ..bus.emulated import LATE_RPDO_S
    late = _late_share(ctx)
    if late is not None and late > LATE_WARN:
        say(f"[WARN] the simulated I/O module got to {100 * late:.1f} % of the valve writes more than "
            f"{1e3 * LATE_RPDO_S:.0f} ms late (a busy host): their valves switched late, and the fit "
            "carries it (longer switching delays, off critical ratios); run it again on a quieter host")
    act = ctx["actuator"]
    reg = ctx["regulator"]
    payload = act.load.payload_kg if reg.get("payload_kg", -1.0) < 0 else reg["payload_kg"]
    result = identify(trace, act, reg, payload, progress=say)
    how = (f"--sim{' --plant-file ' + args.plant_file if args.plant_file else ''}" if args.sim else "--hardware")
    out = Path(args.out)
    supply, rig_out = result["identified"]["pneumatics.supply_pressure_pa"], None
    if supply <= act.p_max - SUPPLY_BELOW_PMAX:  # the feed-forward would plan pressures the supply cannot give
        rig_out = out.with_name(f"{out.stem}_rig.yaml")
        p_max = write_rig(rig_out, config_file(reg["rig_file"]), supply)
        say(f"[WARN] the supply ({supply / 1e3:.0f} kPa) is below the rig's p_max ({act.p_max / 1e3:.0f} kPa): "
            f"wrote {rig_out} with p_max {p_max / 1e3:.0f} kPa, which the overlay loads (rig_file)")
    write_overlay(out, result["identified"], f"{how}, {ctx['rig_time_s']:.0f} s of rig time", rig_out)
    say(f"wrote {out}")
    if args.plot:
        from ..identify.plots import plot_fits
        for f in plot_fits(trace, result, act, reg, Path(args.plot)):
            say(f"plot: {f}")
    summary = {"identified": result["identified"], "fit": result["fit"], "per_valve": result["per_valve"],
               "rig_time_s": ctx["rig_time_s"], "duration_s": time.monotonic() - t0}
    if late is not None:
        summary["sim_writes_late_share"] = late
    for key, v in result["identified"].items():
        say(f"  {key:38s} {v:.4g}")
    if args.json:
        print(json.dumps(summary, default=lambda o: None if isinstance(o, float) and not math.isfinite(o) else o))
    return 0
