"""Validation of the plant core against physics that can be worked out independently.

Each test states the physical argument next to it. All run headless in well under a second
of CPU each; no wall-clock timing is asserted.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from pam_actuator_ros.model import Muscle, RotaryActuator, load_load, load_muscle, load_rig
from pam_actuator_ros.params import ParamError
from pam_actuator_ros.paths import config_file
from pam_actuator_ros.plant import R_AIR, Plant, PlantFaults, iso6358_mass_flow, load_plant_params, simulate

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

M1_IN, M1_OUT, M2_IN, M2_OUT = 1, 2, 4, 8


@pytest.fixture(scope="module")
def actuator():
    rig = config_file("rig.yaml")
    return RotaryActuator(Muscle(load_muscle(config_file("muscle_mas20.yaml"))), load_rig(rig), load_load(rig))


@pytest.fixture(scope="module")
def params():
    return load_plant_params(config_file("plant.yaml"))


def no_coulomb(params, viscous=1.0):
    """No Coulomb friction (so the rest point is exact) and more viscous damping (so it is
    reached quickly; the equilibrium does not depend on the damping)."""
    return replace(params, mechanics=replace(params.mechanics, coulomb_friction_nm=0.0,
                                             viscous_friction_nms_rad=viscous))


def test_force_and_gravity_are_the_models(actuator, params):
    """The plant's scalar hot-loop force must be the static model of the muscle file (same
    coefficients, same clamp), and its volume the documented braid fit."""
    plant = Plant(actuator, params)
    for phi in np.linspace(-1.2, 1.2, 7):
        for p1, p2 in [(0.0, 0.0), (200e3, 400e3), (600e3, 100e3), (600e3, 600e3)]:
            assert plant.muscle_torque(phi, p1, p2) == pytest.approx(float(actuator.torque(p1, p2, phi)),
                                                                    rel=1e-12, abs=1e-12)
    # 80 cm³ at rest for l0 = 0.25 m, scaled to the rig's l0; dead volume on top
    l0 = actuator.rig.rest_length_m
    assert plant.volume(0.0) == pytest.approx(80e-6 * l0 / 0.25 + params.pneumatics.dead_volume_m3)
    # the volume grows monotonically with contraction over the whole stroke (braid below 54.7°)
    v = [plant.volume(k) for k in np.linspace(0, actuator.rig.max_contraction, 20)]
    assert all(b > a for a, b in zip(v, v[1:]))


@pytest.mark.parametrize("p1,p2,payload", [(400e3, 400e3, 0.2), (500e3, 300e3, 0.2), (300e3, 550e3, 1.0)])
def test_closed_valves_settle_at_model_equilibrium(actuator, params, p1, p2, payload):
    """With all valves closed and no Coulomb friction, viscous damping removes the kinetic
    energy and the arm comes to rest where M(φ) + τ_gravity(φ) = 0: the model's equilibrium
    for the pressures the (polytropically compressed) muscles finally hold."""
    plant = Plant(actuator, no_coulomb(params))
    plant.payload_kg = payload
    phi_eq0 = actuator.equilibrium(p1, p2, payload_kg=payload)
    plant.reset(phi=phi_eq0 + 0.15, p1=p1, p2=p2)  # start away from rest
    plant.advance(4.0)
    s = plant.state
    assert abs(s.omega) < 1e-5
    phi_eq = actuator.equilibrium(s.p1, s.p2, payload_kg=payload)
    assert s.phi == pytest.approx(phi_eq, abs=2e-5)


def test_equilibrium_is_a_rest_point(actuator, params):
    """Placed exactly at the model's equilibrium the plant's net torque is zero: it stays put."""
    plant = Plant(actuator, no_coulomb(params))
    phi_eq = actuator.equilibrium(450e3, 350e3)
    plant.reset(phi=phi_eq, p1=450e3, p2=350e3)
    plant.advance(1.0)
    assert plant.state.phi == pytest.approx(phi_eq, abs=1e-6)


def test_coulomb_friction_holds_within_its_dead_band(actuator, params):
    """Coulomb friction τ_c stops the arm anywhere the spring torque is below τ_c: the rest
    angle is within τ_c/K of the frictionless equilibrium (K = passive + air stiffness ≥ model K)."""
    plant = Plant(actuator, params)
    phi_eq = actuator.equilibrium(400e3, 400e3)
    plant.reset(phi=phi_eq + 0.1, p1=400e3, p2=400e3)
    plant.advance(4.0)
    s = plant.state
    assert s.omega == 0.0
    k = float(actuator.stiffness(s.p1, s.p2, s.phi))
    band = params.mechanics.coulomb_friction_nm / k
    assert abs(s.phi - actuator.equilibrium(s.p1, s.p2)) <= band * 1.01


def _iso_fill_time(params, volume, p_from_abs, p_to_abs, p_supply_abs):
    """ISO 6358 estimate for a rigid volume: dp/dt = n·R·T·q(p)/V, q = C·ρ0·p_s·ψ(p/p_s)."""
    pn, vp = params.pneumatics, params.valves
    b = vp.critical_pressure_ratio

    def rate(p):
        return pn.polytropic_index * R_AIR * pn.supply_temperature_k * \
            iso6358_mass_flow(vp.inlet_conductance_m3_s_pa, b, p_supply_abs, p, pn.supply_temperature_k) / volume

    t, _ = quad(lambda p: 1.0 / rate(p), p_from_abs, p_to_abs, limit=200)
    return t + vp.switching_delay_s


def test_fill_time_matches_iso6358_estimate(actuator, params):
    """Both inlets open from 0 kPa: by symmetry the arm stays at φ = 0, so each muscle is a rigid
    volume V(κ_su) + dead volume and the ISO 6358 integral gives the fill time. Checked at 300
    kPa (still choked: linear rise) and 590 kPa (subsonic tail, 98 % of supply)."""
    plant = Plant(actuator, params)
    atm = actuator.rig.atmospheric_pressure_pa
    ps = atm + params.pneumatics.supply_pressure_pa
    vol = plant.volume(actuator.rig.setup_contraction)
    plant.set_valves(M1_IN | M2_IN)
    times = {}
    while plant.t < 2.0 and len(times) < 2:
        plant.advance(plant.h)
        for target in (300e3, 590e3):
            if target not in times and plant.state.p1 >= target:
                times[target] = plant.t
    assert abs(plant.state.phi) < 1e-9
    for target, t_sim in times.items():
        t_iso = _iso_fill_time(params, vol, atm, atm + target, ps)
        assert t_sim == pytest.approx(t_iso, rel=0.02, abs=2 * plant.h)
    # ... and it ends at the supply pressure, not above
    plant.advance(1.0)
    assert plant.state.p1 == pytest.approx(params.pneumatics.supply_pressure_pa, abs=1.0)


def test_closed_valves_conserve_air_mass(actuator, params):
    """Valves closed, arm swinging: no air enters or leaves, so m is constant; the polytropic
    law keeps p·Vⁿ constant although p itself changes with the muscle volume."""
    plant = Plant(actuator, replace(params, mechanics=replace(params.mechanics, viscous_friction_nms_rad=0.01)))
    plant.reset(phi=0.3, p1=300e3, p2=500e3)
    atm, n = plant.atm, params.pneumatics.polytropic_index
    k1, k2 = plant._kappas(plant.phi)
    m0 = (plant.state.m1, plant.state.m2)
    c0 = ((plant.pa1) * plant.volume(k1) ** n, plant.pa2 * plant.volume(k2) ** n)
    p_seen = []
    for _ in range(200):
        plant.advance(0.005)
        p_seen.append(plant.state.p1)
    s = plant.state
    k1, k2 = plant._kappas(s.phi)
    assert (s.m1, s.m2) == m0
    assert (s.p1 + atm) * plant.volume(k1) ** n == pytest.approx(c0[0], rel=1e-9)
    assert (s.p2 + atm) * plant.volume(k2) ** n == pytest.approx(c0[1], rel=1e-9)
    assert max(p_seen) - min(p_seen) > 5e3  # the motion really compressed/expanded the air


def test_leak_decays_pressure_as_configured(actuator, params):
    """A leak is an ISO 6358 orifice to atmosphere with the configured conductance. With the
    same leak in both muscles at equal pressure the arm stays at φ = 0 (rigid volumes), so
    p(t) must follow dp/dt = −n·R·T·C_leak·ρ0·p·ψ(p_atm/p)/V, integrated here by scipy."""
    c_leak = 0.02e-8
    plant = Plant(actuator, params)
    plant.reset(p1=500e3, p2=500e3)
    plant.faults = PlantFaults(leak_1_m3_s_pa=c_leak, leak_2_m3_s_pa=c_leak)
    pn, b = params.pneumatics, params.valves.critical_pressure_ratio
    vol = plant.volume(actuator.rig.setup_contraction)
    atm = plant.atm

    def rhs(_t, p):
        return [-pn.polytropic_index * R_AIR * pn.supply_temperature_k *
                iso6358_mass_flow(c_leak, b, p[0], atm, pn.supply_temperature_k) / vol]

    ts = [0.5, 1.0, 2.0, 4.0]
    ref = solve_ivp(rhs, (0, ts[-1]), [atm + 500e3], t_eval=ts, rtol=1e-9, atol=1e-3).y[0] - atm
    got = []
    for t in ts:
        plant.advance(t - plant.t)
        got.append(plant.state.p1)
    assert abs(plant.state.phi) < 1e-9
    np.testing.assert_allclose(got, ref, rtol=0.01)
    assert got[-1] < 0.5 * 500e3  # it really leaked


def test_valve_switching_delay(actuator, params):
    """A command reaches the valve after the switching delay; before that nothing flows."""
    plant = Plant(actuator, params)
    plant.set_valves(M1_IN)
    d = params.valves.switching_delay_s
    plant.advance(d - 2 * plant.h)
    assert plant.state.valves == 0 and plant.state.p1 == 0.0
    plant.advance(4 * plant.h)
    assert plant.state.valves == M1_IN and plant.state.p1 > 0.0


def test_the_valve_log_has_every_switch_at_its_time(actuator, params):
    """A pulse shorter than the reader's polling period is in the log, both edges at their
    instants (the switching delay after each command), with the stuck faults applied."""
    from collections import deque
    d = params.valves.switching_delay_s
    plant = Plant(actuator, params)
    plant.valve_log = deque()
    plant.faults = PlantFaults(valve_stuck_open=M2_OUT)
    plant.set_valves(M1_IN)
    plant.advance(0.004)
    plant.set_valves(0)
    plant.advance(0.02)  # one read of the state here sees neither edge
    assert plant.state.valves == M2_OUT
    assert [(round(t, 6), b) for t, b in plant.valve_log] == [(round(d, 6), M1_IN | M2_OUT),
                                                            (round(0.004 + d, 6), M2_OUT)]


def test_a_command_learnt_late_acts_the_delay_after_it_was_given(actuator, params):
    """A command handed over ``x`` after it reached the valves (``at``) switches them at
    ``at`` + delay, as if handed over on time, while x is shorter than the delay; a later one
    acts at once, and never before a command given earlier."""
    d = params.valves.switching_delay_s
    on_time, late = Plant(actuator, params), Plant(actuator, params)
    on_time.set_valves(M1_IN)
    late.advance(d - 2 * late.h)
    late.set_valves(M1_IN, at=0.0)
    for p in (on_time, late):
        p.advance(0.02 - p.t)
        p.set_valves(0)
        p.advance(0.01)
    assert late.state.p1 > 0.0 and late.state.p1 == on_time.state.p1
    # past its delay: at once (here, not a step sooner than the command before it)
    p = Plant(actuator, params)
    p.advance(3 * d)
    p.set_valves(M1_IN, at=0.0)
    assert p.state.valves == M1_IN
    p.set_valves(0)  # queued: due at t + d
    p.set_valves(M1_IN | M2_IN, at=0.0)  # given before that one, it cannot overtake it
    p.advance(d - 2 * p.h)
    assert p.state.valves == M1_IN
    p.advance(4 * p.h)
    assert p.state.valves == M1_IN | M2_IN


def test_end_stop_and_slack_muscles(actuator, params):
    """Muscle 1 at supply, muscle 2 vented: the arm is driven to the contraction limit and
    stops there (inelastic stop). With both muscles vented both are slack (0 kPa is below the
    slack pressure at κ_su) and carry no force: the arm hangs at φ = 0 under gravity."""
    plant = Plant(actuator, params)
    assert float(actuator.muscle.slack_pressure(actuator.rig.setup_contraction)) > 0
    assert plant.state.torque == 0.0
    plant.advance(0.5)
    assert plant.state.phi == 0.0
    plant.set_valves(M1_IN | M2_OUT)
    plant.advance(2.0)
    s = plant.state
    assert s.phi <= actuator.rig.stroke_angle_rad + 1e-12
    assert s.phi > 0.8  # driven far towards the stop against gravity


def test_determinism_for_a_seed(actuator, params):
    """Same seed, same inputs → identical ground truth and identical noisy readings."""
    def run(seed):
        plant = Plant(actuator, params, seed=seed)
        seq = [M1_IN | M2_IN, M1_IN | M2_OUT, 0, M1_OUT | M2_IN, 0]
        out = simulate(plant, 1.0, lambda t, m: seq[int(t * 5) % len(seq)], control_rate_hz=500)
        return out
    a, b, c = run(3), run(3), run(4)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_array_equal(a["phi"], c["phi"])  # physics has no randomness
    assert not np.array_equal(a["meas_p1_abs"], c["meas_p1_abs"])


def test_sensor_noise_quantisation_and_encoder(actuator, params):
    """Readings scatter around the truth with the configured σ, on the ADC grid; the encoder
    reports counts_per_rev counts per turn around the zero offset."""
    plant = Plant(actuator, params, seed=1)
    plant.reset(phi=0.3, p1=350e3, p2=350e3)
    s = params.sensors
    step = s.pressure_full_scale_pa / s.pressure_adc_counts
    readings = np.array([plant.measure().p1_abs for _ in range(4000)]) - plant.atm
    assert readings.mean() == pytest.approx(350e3, abs=100.0)
    assert readings.std() == pytest.approx(s.pressure_noise_pa, rel=0.06)
    np.testing.assert_allclose(readings / step, np.round(readings / step), atol=1e-6)
    m = plant.measure()
    assert m.encoder_counts == round(0.3 * s.encoder_counts_per_rev / (2 * math.pi)) + s.encoder_zero_offset_counts
    assert abs(m.angle - 0.3) <= math.pi / s.encoder_counts_per_rev
    plant.reset(phi=-0.3)
    c = plant.measure().encoder_counts  # single-turn: wraps below zero to just under counts_per_rev
    assert c == s.encoder_counts_per_rev - round(0.3 * s.encoder_counts_per_rev / (2 * math.pi))


def test_faults(actuator, params):
    """Each injected fault acts on the physics or the sensor it names, and nowhere else."""
    plant = Plant(actuator, params)
    # stuck-closed inlet: nothing fills; stuck-open outlet of muscle 2 vents it with no command
    plant.reset(p2=400e3)
    plant.faults = PlantFaults(valve_stuck_closed=M1_IN, valve_stuck_open=M2_OUT)
    plant.set_valves(M1_IN)
    m1 = plant.state.m1
    plant.advance(0.5)
    assert plant.state.m1 == m1 and plant.state.p2 < 0.1 * 400e3 and plant.state.valves == M2_OUT
    # supply loss: an open inlet drains the muscle back into the dead supply line
    plant.faults = PlantFaults(supply_loss=True)
    plant.reset(p1=400e3)
    plant.set_valves(M1_IN)
    plant.advance(0.5)
    assert plant.state.p1 < 0.1 * 400e3
    # sensor faults: bias shifts the reading, dropout reads ADC 0, encoder loss freezes
    plant.reset(phi=0.2, p1=300e3, p2=300e3)
    plant.faults = PlantFaults(pressure_bias_1_pa=20e3, pressure_dropout_2=True)
    m = plant.measure()
    assert m.p1_abs - plant.atm == pytest.approx(320e3, abs=6e3)
    assert m.p2_raw == 0 and m.p2_abs == plant.atm
    plant.faults = PlantFaults()
    before = plant.measure()
    plant.faults = PlantFaults(encoder_loss=True)
    plant.reset(phi=-0.2)
    m = plant.measure()
    assert not m.encoder_ok and m.encoder_counts == before.encoder_counts


def test_payload_change_moves_the_equilibrium(actuator, params):
    """More payload at the arm → more gravity torque → the arm sags further from the upright
    rest angle; the plant follows the model's equilibrium for the new payload."""
    plant = Plant(actuator, no_coulomb(params))
    plant.reset(phi=actuator.equilibrium(500e3, 300e3), p1=500e3, p2=300e3)
    plant.payload_kg = 2.0
    plant.advance(4.0)
    s = plant.state
    assert s.phi == pytest.approx(actuator.equilibrium(s.p1, s.p2, payload_kg=2.0), abs=2e-5)
    assert s.phi < actuator.equilibrium(s.p1, s.p2, payload_kg=0.2) - 0.01


def test_param_file_errors(tmp_path):
    p = tmp_path / "plant.yaml"
    p.write_text("plant:\n  valves:\n    sonic_conductance: 1\n")
    with pytest.raises(ParamError, match="plant.valves.sonic_conductance"):
        load_plant_params(p)
    p.write_text("plant:\n  physics_rate_hz: 10\n")
    with pytest.raises(ParamError, match="physics_rate_hz"):
        load_plant_params(p)
    p.write_text("plant:\n  pneumatics:\n    polytropic_index: 2.0\n")
    with pytest.raises(ParamError, match="polytropic_index"):
        load_plant_params(p)


def test_bench_plant_reports_the_design_key():
    """`pam-actuator bench plant` returns {"real_time_factor"}; the value is printed,
    not asserted beyond being a positive number (no timed asserts)."""
    import argparse

    from pam_actuator_ros.benchmarks import plant as bench
    res = bench.run(argparse.Namespace(seconds=0.2, json=True))
    assert set(res) == {"real_time_factor"} and res["real_time_factor"] > 0
