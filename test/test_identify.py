"""identify: every fit recovers known values from synthetic data (the plant core driven by the
excitation, a plant file the defaults do not match), the excitation is safe, and the command
works against the simulated plant through the valve driver, with clear errors on bad input."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pam_actuator_ros.bus.codec import make_safe
from pam_actuator_ros.cli import identify as identify_cli
from pam_actuator_ros.control.params import CONTROLLER_PARAMS, REGULATOR_PARAMS
from pam_actuator_ros.identify.excitation import Excitation
from pam_actuator_ros.identify.fits import fit_leak, tabulated
from pam_actuator_ros.identify.identification import geometry, identify, run_headless
from pam_actuator_ros.model import Muscle, RotaryActuator, load_load, load_muscle, load_rig
from pam_actuator_ros.paths import config_file
from pam_actuator_ros.plant import Plant, PlantFaults, load_plant_params
from pam_actuator_ros.pneumatics import R_AIR, iso6358_mass_flow

TOP = 570e3
KEYS = {"valves.inlet_conductance_m3_s_pa", "valves.outlet_conductance_m3_s_pa", "valves.critical_pressure_ratio",
        "valves.switching_delay_s", "pneumatics.supply_pressure_pa", "pneumatics.dead_volume_m3",
        "mechanics.viscous_friction_nms_rad", "mechanics.coulomb_friction_nm", "load.arm_inertia_kgm2",
        "leak_rate_pa_s"}


def actuator():
    rp = config_file("rig.yaml")
    return RotaryActuator(Muscle(load_muscle(config_file("muscle_mas20.yaml"))), load_rig(rp), load_load(rp))


def truth(params, act) -> dict:
    v, pn, mech = params.valves, params.pneumatics, params.mechanics
    return {"valves.inlet_conductance_m3_s_pa": v.inlet_conductance_m3_s_pa,
            "valves.outlet_conductance_m3_s_pa": v.outlet_conductance_m3_s_pa,
            "valves.critical_pressure_ratio": v.critical_pressure_ratio,
            "valves.switching_delay_s": v.switching_delay_s,
            "pneumatics.supply_pressure_pa": pn.supply_pressure_pa, "pneumatics.dead_volume_m3": pn.dead_volume_m3,
            "mechanics.viscous_friction_nms_rad": mech.viscous_friction_nms_rad,
            "mechanics.coulomb_friction_nm": mech.coulomb_friction_nm,
            "load.arm_inertia_kgm2": act.load.arm_inertia_kgm2}


# the project's goals for identification: relative error per key
TOLERANCE = {"valves.inlet_conductance_m3_s_pa": 0.05, "valves.outlet_conductance_m3_s_pa": 0.05,
             "pneumatics.supply_pressure_pa": 0.05, "pneumatics.dead_volume_m3": 0.05,
             "valves.critical_pressure_ratio": 0.10, "valves.switching_delay_s": 0.10,
             "mechanics.viscous_friction_nms_rad": 0.10, "mechanics.coulomb_friction_nm": 0.25}


def defaults() -> dict:
    return {**{p.name: p.default for p in REGULATOR_PARAMS}, **{p.name: p.default for p in CONTROLLER_PARAMS}}


def check(identified: dict, true: dict, act, factor: float = 1.0):
    for key, tol in TOLERANCE.items():
        assert identified[key] == pytest.approx(true[key], rel=tol * factor), key
    # inertia with the payload (what the arm's motion shows) within 10 %
    extra = act.load.payload_kg * act.load.arm_length_m ** 2
    assert identified["load.arm_inertia_kgm2"] + extra == pytest.approx(true["load.arm_inertia_kgm2"] + extra,
                                                                         rel=0.10 * factor)


@pytest.fixture(scope="module")
def mixed():
    """Unequal inlet/outlet valves, 4 ms delay, b 0.38, 15 cm³, friction ×2, 620 kPa: far from
    the defaults the fits start from."""
    act = actuator()
    params = load_plant_params(config_file("plants/plant_id_mixed.yaml"))
    plant = Plant(act, params)
    plant.reset()
    trace = run_headless(plant, Excitation(TOP))
    return act, params, trace, identify(trace, act, defaults(), act.load.payload_kg, progress=lambda *a: None)


@pytest.mark.simtime
def test_every_value_recovered_from_synthetic_data(mixed):
    act, params, trace, result = mixed
    assert set(result["identified"]) == KEYS
    check(result["identified"], truth(params, act), act)
    # each valve on its own, not only the combined values
    for m in ("m1", "m2"):
        per = result["per_valve"][m]
        assert per["inlet_conductance"] == pytest.approx(0.32e-8, rel=0.05)
        assert per["outlet_conductance"] == pytest.approx(0.50e-8, rel=0.05)
        assert per["inlet_delay"] == pytest.approx(0.004, rel=0.10) and per["outlet_delay"] == pytest.approx(0.004,
                                                                                                             rel=0.10)
    assert abs(result["identified"]["leak_rate_pa_s"]) < 300  # no leak in this plant (noise: 1 kPa per sample)


@pytest.mark.simtime
def test_excitation_is_safe_and_short(mixed):
    act, params, trace, _ = mixed
    for _, bits in trace.writes:
        assert make_safe(bits)[1] == []  # never inlet and outlet of one muscle
    assert trace.p.max() <= TOP + 30e3 and trace.p.max() <= act.p_max
    assert np.abs(trace.phi).max() < act.rig.max_angle_rad
    assert trace.t[-1] - trace.t[0] <= 60.0


@pytest.mark.simtime
def test_leak_rate_matches_the_leak_physics():
    """A leak of known conductance on muscle 1: the fitted decay equals ISO 6358 flow through it
    at the hold's pressure (the closed chamber's volume change taken out)."""
    act = actuator()
    params = load_plant_params(config_file("plant.yaml"))
    plant = Plant(act, params)
    c_leak = 2e-11
    plant.faults = PlantFaults(leak_1_m3_s_pa=c_leak)
    plant.reset()
    exc = Excitation(TOP)
    trace = run_headless(plant, exc)
    reg = defaults()
    geom = geometry(reg, act.rig.rest_length_m, act.rig.atmospheric_pressure_pa)
    k1, k2 = act.contractions(trace.phi)
    rates, _ = fit_leak(trace, "leak", geom, np.column_stack([k1, k2]), params.pneumatics.dead_volume_m3)
    w = trace.window("leak")
    p_abs = float(np.mean(trace.p[w, 0])) + plant.atm
    vol = float(np.mean(plant.volume(k1[w])))
    q = iso6358_mass_flow(c_leak, params.valves.critical_pressure_ratio, p_abs, plant.atm,
                          params.pneumatics.supply_temperature_k)
    expected = params.pneumatics.polytropic_index * R_AIR * params.pneumatics.supply_temperature_k * q / vol
    assert expected > 5e3  # a leak the reliability goals want found
    assert rates[0] == pytest.approx(expected, rel=0.1)
    assert abs(rates[1]) < 300


@pytest.mark.core
def test_the_arm_fits_torque_table_keeps_the_interpolation_bound_and_is_exact_outside():
    """Linear interpolation on a 1e-4 grid: within h²/8·max|f''| where f is smooth, within h/4 of
    the slope's jump at a kink (a muscle's force clamp), f itself outside the grid."""
    f = lambda x: math.sin(3.0 * x) + 0.2 * max(x - 0.1, 0.0)  # noqa: E731  (kink at 0.1, slope jump 0.2)
    g = tabulated(f, -0.5, 0.5)
    xs = np.random.default_rng(3).uniform(-0.5, 0.5, 5000)
    assert max(abs(g(x) - f(x)) for x in xs if abs(x - 0.1) > 1e-4) <= (1e-4) ** 2 / 8 * 9.0 + 1e-15
    assert max(abs(g(x) - f(x)) for x in np.linspace(0.1 - 1e-4, 0.1 + 1e-4, 101)) <= 0.2 * 1e-4 / 4 + 1e-15
    for x in (-0.7, 0.6, 0.9):
        assert g(x) == f(x)


@pytest.mark.core
def test_a_supply_below_p_max_lowers_it_in_a_rig_file_the_overlay_loads(tmp_path):
    """The identified supply 550 kPa under rig.yaml's p_max 600: the rig file is written with
    p_max 550 kPa (the rest as it was, its comments too) and the overlay points every node at it."""
    identified = {k: 1.0 for k in KEYS} | {"pneumatics.supply_pressure_pa": 549.99e3}
    rig = tmp_path / "id_rig.yaml"
    assert identify_cli.write_rig(rig, config_file("rig.yaml"), 549.99e3) == 549e3
    identify_cli.write_overlay(tmp_path / "id.yaml", identified, "test", rig)
    assert load_rig(rig).max_pressure_pa == 549e3
    assert load_rig(rig).pulley_radius_m == load_rig(config_file("rig.yaml")).pulley_radius_m
    assert load_load(rig) == load_load(config_file("rig.yaml"))
    # the shipped file's comments (where each value comes from) are kept, with the one value changed
    original, written = config_file("rig.yaml").read_text().splitlines(), rig.read_text().splitlines()[1:]
    changed = [(a, b) for a, b in zip(original, written) if a != b]
    assert len(written) == len(original) and len(changed) == 1, changed
    assert "549000.0" in changed[0][1] and "#" in changed[0][1], changed
    # a layout the line edit does not fit (a flow mapping) is still written right, comments or not
    flow = tmp_path / "flow_rig.yaml"
    flow.write_text(yaml.safe_dump(yaml.safe_load(config_file("rig.yaml").read_text()), default_flow_style=True))
    identify_cli.write_rig(tmp_path / "flow_out.yaml", flow, 549.99e3)
    assert load_rig(tmp_path / "flow_out.yaml").max_pressure_pa == 549e3
    doc = yaml.safe_load((tmp_path / "id.yaml").read_text())
    assert doc["/**"]["ros__parameters"]["rig_file"] == str(rig.resolve())
    identify_cli.write_overlay(tmp_path / "plain.yaml", identified, "test")
    assert "/**" not in yaml.safe_load((tmp_path / "plain.yaml").read_text())


def run_cli(*args, timeout=240):
    exe = str(Path(sys.executable).parent / "pam-actuator")  # the console script, as a user runs it
    return subprocess.run([exe, "identify", *args], capture_output=True, text=True, timeout=timeout)


def test_identify_command_against_the_simulated_plant(tmp_path):
    """Through the real valve driver (direct mode) and the simulated plant on its bus; a plant
    file the defaults do not match; JSON and the overlay as documented."""
    out = tmp_path / "identified.yaml"
    r = run_cli("--sim", "--plant-file", "plants/plant_id_high.yaml", "--out", str(out), "--plot", str(tmp_path),
                "--json")
    try:
        _check_command_result(r, out, tmp_path)
    except BaseException as e:  # the command's own output into the failure report
        print(f"\n[test_identify] {type(e).__name__}: {e}\n{r.stderr[-3000:]}", file=sys.stderr)
        raise


def _check_command_result(r, out, tmp_path):
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(res["identified"]) == KEYS and res["duration_s"] > 0 and res["rig_time_s"] <= 60
    assert set(res["fit"]) == {"pneumatics_m1", "pneumatics_m2", "leak", "arm"}
    assert all(v["unit"] in ("Pa", "rad") and math.isfinite(v["rmse"]) for v in res["fit"].values())
    # the goals are asserted on the deterministic headless run above; here, in real time, the check
    # is that the command works end to end: within 2× the goals, where the simulated valves switched
    # when they were told. A busy host makes the simulated I/O module handle writes late (beside two
    # or three CPU hogs 4-6 % of them more than 2 ms): the plant has run on, the valves switch late,
    # and the fit carries that (fresh-clone runs MA, MB: a critical ratio 0.55, a supply 723 kPa).
    # The command must then say so, and the values are not the simulated plant's to judge.
    late = res["sim_writes_late_share"]
    assert 0.0 <= late <= 1.0
    if late > identify_cli.LATE_WARN:
        assert "more than 2 ms late (a busy host)" in r.stderr, r.stderr[-2000:]
        print(f"[test_identify] {100 * late:.1f} % of the simulated valve writes late: accuracy not judged")
    else:
        act = actuator()
        # (not the 5 cm³ plant: the dead volume's run-to-run spread is ±0.5 cm³, 10 % there)
        check(res["identified"], truth(load_plant_params(config_file("plants/plant_id_high.yaml")), act), act,
              factor=2.0)
    # the overlay: only parameters the named nodes declare, the identified values
    from pam_actuator_ros.nodes.position_controller import PositionControllerNode
    from pam_actuator_ros.nodes.valve_driver import ValveDriver
    doc = yaml.safe_load(out.read_text())
    declared = {"valve_driver": {p.name for p in ValveDriver.PARAMS},
                "position_controller": {p.name for p in PositionControllerNode.PARAMS}}
    for section, body in doc.items():
        node = section.rsplit("/", 1)[-1]
        assert set(body["ros__parameters"]) <= declared.get(node, {"rig_file"}), section
    assert doc["/**/valve_driver"]["ros__parameters"]["valve.switching_delay"] == pytest.approx(
        res["identified"]["valves.switching_delay_s"])
    assert "identify" in out.read_text().splitlines()[0]
    assert (tmp_path / "identify_pneumatics.png").stat().st_size > 10_000


def test_a_limit_stops_the_excitation_and_nothing_is_written(tmp_path):
    lim = tmp_path / "limit.yaml"
    lim.write_text(yaml.safe_dump({"/**/valve_driver": {"ros__parameters": {"pressure_limit": 250e3}}}))
    out = tmp_path / "never.yaml"
    r = run_cli("--sim", "--overlay", str(lim), "--out", str(out))
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()[-1]
    assert "limit" in err and "all valves closed, nothing written" in err
    assert not out.exists()


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    r = run_cli("--sim", "--plant-file", "no_such_plant.yaml", "--out", str(tmp_path / "x.yaml"))
    assert r.returncode == 2 and "plant file not found" in r.stderr and "Traceback" not in r.stderr
    # hardware without a CAN interface (none here): the devices never come up
    r = run_cli("--hardware", "--ready-timeout", "2", "--out", str(tmp_path / "y.yaml"))
    assert r.returncode == 2 and "did not come up" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "y.yaml").exists()
