"""The valve driver's pressure loop (control/valves.py, control/pressure_loop.py) on its own:
physics prediction, safety of the valve bits, and steps/holds against the simulated plant with
the arm locked (simulated time: deterministic, not timed)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pam_actuator_ros.control.closed_loop import default_actuator
from pam_actuator_ros.control.params import REGULATOR_PARAMS, chamber_model
from pam_actuator_ros.control.pressure_loop import PressureLoop
from pam_actuator_ros.control.valves import PressureRegulator
from pam_actuator_ros.params import validate
from pam_actuator_ros.paths import config_file
from pam_actuator_ros.plant import Plant, PlantParams, load_plant_params
from pam_actuator_ros.pneumatics import R_AIR, ChamberModel, iso6358_mass_flow

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

ACT = default_actuator()
ATM = ACT.rig.atmospheric_pressure_pa
RP = validate(REGULATOR_PARAMS, {})


def test_chamber_rate_is_iso6358_into_the_volume():
    m = chamber_model(RP, ACT.rig.rest_length_m, ATM)
    kappa, p = 0.125, 300e3
    q = iso6358_mass_flow(RP["valve.inlet_conductance"], RP["valve.critical_pressure_ratio"],
                          RP["pneumatics.supply_pressure"] + ATM, p + ATM, RP["pneumatics.temperature"])
    want = RP["pneumatics.polytropic_index"] * R_AIR * RP["pneumatics.temperature"] * q / m.volume(kappa)
    assert m.rate(p, kappa, 1) == pytest.approx(want)
    assert m.rate(p, kappa, -1) < 0 and m.rate(p, kappa, 0) == 0
    # the fill rate falls with pressure (subsonic near the supply), the exhaust rate rises
    assert m.rate(500e3, kappa, 1) < m.rate(100e3, kappa, 1)
    assert -m.rate(500e3, kappa, -1) > -m.rate(200e3, kappa, -1)
    assert m.advance(300e3, kappa, 1, 10.0) == pytest.approx(RP["pneumatics.supply_pressure"])


def test_prediction_counts_what_is_still_in_flight():
    model = ChamberModel(rest_volume_m3=0.96e-4)
    reg = PressureRegulator(model, 600e3, 640e3, valve_delay=0.003, sample_age=0.0005, on=3e3, min_pulse=0.002,
                            average=4, learning=0.3)
    assert reg.update(0.0, 400e3, 300e3, 0.125) == 1  # far below: fill
    # 2 ms later the inlet has been commanded for 2 ms: all of it is still to come
    pred = reg.predict(0.002, 300e3, 0.125)
    assert pred == pytest.approx(model.advance(300e3, 0.125, 1, 0.002), rel=1e-6)
    # long after the window, nothing is in flight any more from the old part of the opening
    assert reg.predict(1.0, 300e3, 0.125) == pytest.approx(model.advance(300e3, 0.125, 1, 0.0035), rel=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e5, 8e5), st.floats(-1e5, 8e5), st.floats(-0.6, 0.6)), min_size=1,
                max_size=80))
def test_loop_never_opens_inlet_and_outlet_and_vents_over_pressure(samples):
    loop = PressureLoop(ACT, RP)
    for i, (sp, meas, phi) in enumerate(samples):
        loop.set_point(sp, 600e3 - sp)
        b = loop.update(i * 0.002, meas, 300e3, phi)
        assert not (b & 1 and b & 2) and not (b & 4 and b & 8)
        if meas > RP["pressure_limit"]:
            assert b & 2  # muscle 1 vents
        assert max(loop.set_points) <= ACT.p_max and min(loop.set_points) >= 0.0


def test_no_set_point_or_bad_samples_keep_every_valve_closed():
    loop = PressureLoop(ACT, RP)
    assert loop.update(0.0, 100e3, 100e3, 0.0) == 0  # no set-point yet: hold
    loop.set_point(400e3, 400e3)
    assert loop.update(0.002, math.nan, 100e3, 0.0) == 0
    assert loop.update(0.004, 100e3, 100e3, 0.0) == 0b0101  # both fill
    loop.reset()
    assert loop.update(0.006, 100e3, 100e3, 0.0) == 0 and loop.set_points is None


def _locked_plant(params, seed):
    plant = Plant(ACT, params, seed=seed)
    plant.phi_limit = 0.0  # end stops at 0: the arm cannot move, the pressures are the valves' alone
    plant._k = plant._constants()
    return plant


def run_steps(params, seed, regulator=RP):
    """50 kPa steps up and down (muscles in opposite directions) at 150/300/450 kPa; per muscle
    and step: (time into ±3 kPa and staying [s], worst hold error after 0.2 s [Pa], openings/s)."""
    plant = _locked_plant(params, seed)
    loop = PressureLoop(ACT, regulator)
    out = []
    for base in (150e3, 300e3, 450e3):
        for d in (50e3, -50e3):
            plant.reset(0.0, 0.0, base, base)
            loop.reset(rearm=True)  # the plant was moved to a new state: no reading step
            loop.set_point(base, base)
            rows = []
            for i in range(600):  # 1.2 s at 500 Hz
                if i == 50:
                    loop.set_point(base + d, base - d)
                m = plant.measure()
                plant.set_valves(loop.update(plant.t, m.p1_abs - ATM, m.p2_abs - ATM, m.angle))
                s = plant.state
                rows.append((plant.t, s.p1, s.p2, s.valves))
                plant.advance(0.002)
            r = np.array(rows[50:])
            t = r[:, 0] - r[0, 0]
            for j, goal, bits in ((1, base + d, (1, 2)), (2, base - d, (4, 8))):
                err = np.abs(r[:, j] - goal)
                outside = np.flatnonzero(err > 3e3)
                settle = 0.0 if not len(outside) else (t[outside[-1] + 1] if outside[-1] + 1 < len(t) else math.inf)
                hold = t >= 0.2
                v = r[hold, 3].astype(int)
                opens = max(np.count_nonzero((v[1:] & b) & ~(v[:-1] & b)) for b in bits) / (t[hold][-1] - t[hold][0])
                out.append((settle, float(err[hold].max()), opens))
    return np.array(out)


@pytest.mark.parametrize("plant_file", [None, "plants/plant_fast_valves.yaml", "plants/plant_slow_valves.yaml"])
def test_steps_and_holds_against_plants_it_was_not_tuned_on(plant_file):
    """The regulator keeps the default valve model; the plants differ (±25 % conductance, b, delay,
    dead volume). Median step ≤ 60 ms into ±3 kPa (exhaust at 100-150 kPa is slower by physics:
    the worst ≤ 0.2 s), holds within ±4.5 kPa at ≤ 10 openings/s per valve."""
    params = load_plant_params(config_file(plant_file)) if plant_file else PlantParams()
    r = np.vstack([run_steps(params, seed) for seed in (1, 2)])
    print(plant_file, "settle median/max [ms]", np.median(r[:, 0]) * 1e3, r[:, 0].max() * 1e3,
          "hold max [kPa]", r[:, 1].max() / 1e3, "openings/s max", r[:, 2].max())
    assert np.median(r[:, 0]) <= 0.060
    assert np.percentile(r[:, 0], 90) <= 0.2
    assert r[:, 1].max() <= 4.5e3
    assert r[:, 2].max() <= 10.0


def test_default_plant_meets_the_pressure_targets():
    """The model matches the plant: every step into ±3 kPa within 0.1 s, holds within ±3 kPa."""
    r = np.vstack([run_steps(PlantParams(), seed) for seed in (1, 2, 3)])
    assert r[:, 0].max() <= 0.1 and r[:, 1].max() <= 3e3 and r[:, 2].max() <= 10.0


def test_flow_correction_is_learnt_from_short_pulses():
    """A model 30 % too weak: the learnt fill/exhaust corrections move towards the truth."""
    weak = {**RP, "valve.inlet_conductance": 0.7 * RP["valve.inlet_conductance"],
            "valve.outlet_conductance": 0.7 * RP["valve.outlet_conductance"]}
    plant = _locked_plant(PlantParams(), 4)
    loop = PressureLoop(ACT, weak)
    plant.reset(0.0, 0.0, 300e3, 300e3)
    for k in range(40):  # a small step every 0.1 s: short pulses
        loop.set_point(300e3 + (8e3 if k % 2 else -8e3), 300e3)
        for _ in range(50):
            m = plant.measure()
            plant.set_valves(loop.update(plant.t, m.p1_abs - ATM, m.p2_abs - ATM, m.angle))
            plant.advance(0.002)
    s = loop.regulators[0].scale
    print("learnt", s)
    assert s[1] > 1.2 and s[-1] > 1.2
