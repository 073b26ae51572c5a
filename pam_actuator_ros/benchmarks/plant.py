"""`pam-actuator bench plant`: how much faster than real time the headless plant core runs.

The plant runs at the default physics rate (config/plant.yaml) under a 500 Hz closed loop that
keeps the valves switching (a 3-state pressure law chasing a 0.5 Hz antagonistic pressure
sine, as a controller would), including a sensor read every control period. The factor is
simulated seconds per wall-clock second of that loop (``--seconds``: simulated time per run,
default 10), best of 3 runs as timeit does, so that a busy machine measures the core, not the
neighbours (the spread is large on a shared 2-core host).
"""
from __future__ import annotations

import math
import time

from ..model import Muscle, RotaryActuator, load_load, load_muscle, load_rig
from ..paths import config_file
from ..plant import Plant, load_plant_params, simulate


def _pressure_chaser(atm: float, p_mean: float = 350e3, p_amp: float = 200e3, band: float = 3e3):
    state = {"bits": 0}

    def law(t, m):
        bits = 0
        swing = p_amp * math.sin(math.pi * t)  # 0.5 Hz
        for i, (p_meas, sign) in enumerate(((m.p1_abs, 1.0), (m.p2_abs, -1.0))):
            err = atm + p_mean + sign * swing - p_meas
            prev = (state["bits"] >> (2 * i)) & 3
            if err > band or (prev == 1 and err > 0.5e3):
                bits |= 1 << (2 * i)  # fill
            elif err < -band or (prev == 2 and err < -0.5e3):
                bits |= 2 << (2 * i)  # exhaust
        state["bits"] = bits
        return bits
    return law


def run(args) -> dict:
    rig = config_file("rig.yaml")
    actuator = RotaryActuator(Muscle(load_muscle(config_file("muscle_mas20.yaml"))), load_rig(rig), load_load(rig))
    plant = Plant(actuator, load_plant_params(config_file("plant.yaml")))
    sim_s = float(getattr(args, "seconds", None) or 10.0)
    best = math.inf
    for _ in range(3):
        plant.reset()
        law = _pressure_chaser(actuator.rig.atmospheric_pressure_pa)
        t0 = time.perf_counter()
        simulate(plant, sim_s, law, control_rate_hz=500.0)
        best = min(best, time.perf_counter() - t0)
    return {"real_time_factor": sim_s / best}
