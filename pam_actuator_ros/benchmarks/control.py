"""`pam-actuator bench control`: the headless closed loop (plant core, simulated time) under each
delay scenario of ``control.closed_loop`` (outer and inner loop delayed separately), with the core
defaults and with config/sim.yaml's settings of position_controller and valve_driver (the shipped
configuration, key ``sim_yaml``), both with sim.yaml's stall guards (``max_sample_age``, the
driver's ``max_open_time``; none without delay). Four seeds each; median and worst of the 0→30° step's settling
time, the worst error in the last second of the hold, and the ±20° 0.5 Hz sine RMS.

Simulated time, so the numbers do not depend on the machine; they show what the tuning buys
against latency before the node graph's own timing comes in (docs/performance.md).
"""
from __future__ import annotations

import math

import numpy as np

from ..control.closed_loop import DELAY_SCENARIOS, graph_tuning, step_and_sine
from ..paths import config_file

SEEDS = range(4)


def measure(scenarios=tuple(DELAY_SCENARIOS)) -> dict:
    sim_cp, sim_rp, sim_hold = graph_tuning(config_file("sim.yaml"))
    # both with the graph's stall guards (they do not depend on the tuning)
    tunings = {"defaults": ({"max_sample_age": sim_cp.get("max_sample_age", 0.0)}, {}, sim_hold),
               "sim_yaml": (sim_cp, sim_rp, sim_hold)}
    out = {}
    for sc in scenarios:
        for name, (cp, rp, hold) in tunings.items():
            rows = [step_and_sine(cp, delay=sc, seed=s, max_open_time=hold if sc != "none" else 0.0,
                                  regulator_params=rp) for s in SEEDS]
            settle = [math.inf if r["settling_s"] is None else r["settling_s"] for r in rows]
            key = f"{sc}.{name}"
            # None: did not settle (on more than half of the seeds, for the median)
            out[f"{key}.settle_s_median"] = _finite_or_none(np.median(settle))
            out[f"{key}.settle_s_worst"] = _finite_or_none(max(settle))
            out[f"{key}.hold_err_deg_worst"] = float(max(r["max_abs_error_last_1s_deg"] for r in rows))
            out[f"{key}.sine_rms_deg_median"] = float(np.median([r["sine_rms_deg"] for r in rows]))
    return out


def _finite_or_none(x):
    return float(x) if math.isfinite(x) else None


def run(args) -> dict:
    return measure()
