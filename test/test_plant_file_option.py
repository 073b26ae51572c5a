"""`--plant-file` of demo and bringup --sim, the plant variants and the extra scenarios (fast, no ROS).

What is proven: a missing or bad plant file, or --plant-file with --hardware, is refused with one
line and exit 2 before anything starts (that the file reaches the simulated_plant node in every
layout is in test_bringup.py: building a graph imports the nodes' tables, so ROS); every
scenario under config/scenarios/ loads and stays within ±35° and 30 s; the two plant variants load
and differ from config/plant.yaml exactly in the keys their headers name; the demo evaluates with
the muscle_file/rig_file its params file names.
"""
from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import pytest

from pam_actuator_ros.cli import demo as demo_cli
from pam_actuator_ros.cli.main import main
from pam_actuator_ros.paths import config_file
from pam_actuator_ros.plant.params import load_plant_params
from pam_actuator_ros.scenario import load_scenario

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

ROOT = Path(__file__).resolve().parents[1]


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("argv", [["demo", "--no-bag"], ["bringup", "--sim"], ["bringup", "--sim", "--composed"]])
def test_missing_plant_file_is_one_line_usage_error(capsys, tmp_path, argv):
    err = _one_line_error(capsys, argv + ["--plant-file", "no_such_plant.yaml", "--out" if argv[0] == "demo"
                                          else "--log-dir", str(tmp_path)])
    assert "plant file not found" in err and "no_such_plant.yaml" in err


def test_bad_plant_file_names_the_key(capsys, tmp_path):
    bad = tmp_path / "bad_plant.yaml"
    bad.write_text("plant:\n  valves:\n    critical_pressure_ratio: 1.5\n")
    err = _one_line_error(capsys, ["bringup", "--sim", "--plant-file", str(bad), "--log-dir", str(tmp_path)])
    assert "plant.valves.critical_pressure_ratio" in err


def test_hardware_refuses_plant_file(capsys, tmp_path):
    err = _one_line_error(capsys, ["bringup", "--hardware", "--plant-file", "plants/plant_fast_valves.yaml",
                                   "--log-dir", str(tmp_path)])
    assert "--plant-file needs --sim" in err


@pytest.mark.parametrize("name", ["small_steps", "large_steps", "sines"])
def test_scenario_files_load_within_limits(name):
    sc = load_scenario(config_file(f"scenarios/{name}.yaml"))
    assert sc.duration <= 30.0
    for seg in sc.segments:
        lo_hi = [seg.angle_deg] if seg.sine is None else [seg.sine.offset_deg - seg.sine.amplitude_deg,
                                                         seg.sine.offset_deg + seg.sine.amplitude_deg]
        assert all(abs(a) <= 35.0 for a in lo_hi), (name, seg)
        assert 12.0 <= seg.stiffness <= 28.0
    if name == "small_steps":
        sizes = {round(s.angle_deg - s.previous_angle_deg, 6) for s in sc.segments if s.previous_angle_deg is not None}
        assert sizes == {d * sign for d in (1.0, 2.0, 5.0, 10.0) for sign in (1, -1)}
    if name == "large_steps":
        assert max(abs(s.angle_deg - s.previous_angle_deg) for s in sc.segments if s.kind == "step"
                   and s.previous_angle_deg is not None) == 55.0
        assert {s.stiffness for s in sc.segments} == {12.0, 20.0, 28.0}
        assert {s.payload_kg for s in sc.segments if s.kind == "payload"} == {0.0, 0.5}
    if name == "sines":
        sines = [(s.sine.amplitude_deg, s.sine.frequency_hz, s.sine.offset_deg) for s in sc.segments if s.sine]
        assert sines == [(12.0, 0.8, 0.0), (12.0, 1.0, 0.0), (8.0, 0.3, 10.0), (20.0, 0.5, 0.0)]
        assert all(4.0 <= s.sine.duration <= 5.0 for s in sc.segments if s.sine)


def _flat(params) -> dict:
    out = {}
    for k, v in asdict(params).items():
        out.update({f"{k}.{kk}": vv for kk, vv in v.items()} if isinstance(v, dict) else {k: v})
    return out


@pytest.mark.parametrize("name, expected", [
    ("plant_fast_valves", {"valves.inlet_conductance_m3_s_pa": 0.5e-8, "valves.outlet_conductance_m3_s_pa": 0.5e-8,
                           "valves.critical_pressure_ratio": 0.4, "pneumatics.dead_volume_m3": 5e-6,
                           "mechanics.viscous_friction_nms_rad": 0.05, "mechanics.coulomb_friction_nm": 0.025}),
    ("plant_slow_valves", {"valves.inlet_conductance_m3_s_pa": 0.3e-8, "valves.outlet_conductance_m3_s_pa": 0.3e-8,
                           "valves.critical_pressure_ratio": 0.2, "valves.switching_delay_s": 0.005,
                           "pneumatics.dead_volume_m3": 15e-6,
                           "mechanics.viscous_friction_nms_rad": 0.2, "mechanics.coulomb_friction_nm": 0.1}),
])
def test_plant_variants_differ_from_the_default_in_the_intended_keys(name, expected):
    default = _flat(load_plant_params(config_file("plant.yaml")))
    variant = _flat(load_plant_params(config_file(f"plants/{name}.yaml")))
    changed = {k: v for k, v in variant.items() if not math.isclose(v, default[k], rel_tol=1e-12)}
    assert changed.keys() == expected.keys()
    for k, v in expected.items():
        assert math.isclose(changed[k], v, rel_tol=1e-9), k


def test_setup_installs_the_new_config_folders():
    text = (ROOT / "setup.py").read_text()
    assert 'glob("config/plants/*.yaml")' in text and 'glob("config/scenarios/*.yaml")' in text


def test_demo_model_files_come_from_the_params_file(tmp_path):
    assert demo_cli.model_files(config_file("sim.yaml")) == (config_file("muscle_mas20.yaml"), config_file("rig.yaml"))
    muscle, rig = tmp_path / "m.yaml", tmp_path / "r.yaml"
    muscle.write_text("x")
    rig.write_text("x")
    params = tmp_path / "p.yaml"
    params.write_text(f"/**:\n  ros__parameters:\n    muscle_file: {muscle}\n    rig_file: rig.yaml\n"
                      f"/**/simulated_plant:\n  ros__parameters:\n    rig_file: {rig}\n")
    assert demo_cli.model_files(params) == (muscle, rig)  # the plant's own section wins over /**
    params.write_text("/**/valve_driver:\n  ros__parameters:\n    command_timeout: 0.1\n")
    assert demo_cli.model_files(params) == (config_file("muscle_mas20.yaml"), config_file("rig.yaml"))
