"""`pam-actuator bench model`: vectorised force evaluations and inverse solves per second.

Uses the configured muscle and rig; batches of random operating points inside the feasible box;
best of a few repeats (wall clock, single process). Prints numbers, asserts nothing.
"""
from __future__ import annotations

import time

import numpy as np

from ..model import Muscle, RotaryActuator, load_load, load_muscle, load_rig
from ..paths import config_file

N = 1_000_000
REPEATS = 5


def _rate(fn, n: int) -> float:
    best = float("inf")
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def run(args) -> dict:
    rig = load_rig(config_file("rig.yaml"))
    act = RotaryActuator(Muscle(load_muscle(config_file("muscle_mas20.yaml"))), rig, load_load(config_file("rig.yaml")))
    rng = np.random.default_rng(0)
    p = rng.uniform(0.0, rig.max_pressure_pa, N)
    k = rng.uniform(0.0, rig.max_contraction, N)
    phi = rng.uniform(-rig.max_angle_rad, rig.max_angle_rad, N)
    kmin, kmax = act.stiffness_range(phi)
    target_k = np.where(np.isfinite(kmin), 0.5 * (np.nan_to_num(kmin) + np.nan_to_num(kmax)), 20.0)
    act.muscle.force(p, k)  # warm-up
    force_rate = _rate(lambda: act.muscle.force(p, k), N)
    inverse_rate = _rate(lambda: act.inverse(phi, stiffness=target_k), N)
    return {"force_evals_per_s": float(force_rate), "inverse_solves_per_s": float(inverse_rate)}
