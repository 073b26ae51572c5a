"""Closed loop against the simulated plant core (deterministic seeds, simulated time: not timed)."""
from __future__ import annotations


import numpy as np
import pytest

pytest.importorskip("pam_actuator_ros.plant")
from pam_actuator_ros.control.closed_loop import segment_metrics, simulate  # noqa: E402

START = {"t": 0.0, "angle_deg": 0.0, "stiffness": 20.0, "method": "stiffness"}


def test_step_0_to_30_deg_meets_the_targets():
    res = simulate([START, {"t": 0.3, "angle_deg": 30.0}], 1.8, seed=3)
    m = segment_metrics(res)[1]
    print("step", m)
    assert m["settling_s"] is not None and m["settling_s"] <= 0.5
    assert m["overshoot_pct"] <= 3.0
    assert m["ss_error_deg"] <= 0.2 and m["ss_error_max_deg"] <= 0.3
    assert m["limit_cycle_pp_deg"] <= 0.5
    assert np.all((res["command"] & 3) != 3) and np.all((res["command"] & 12) != 12)
    assert res["sp1"].max() <= 600e3 and res["sp2"].max() <= 600e3


def test_feedforward_cuts_the_sine_error():
    ev = [START, {"t": 0.2, "sine": {"amplitude_deg": 20.0, "frequency_hz": 0.5, "duration": 2.0}}]
    with_ff = segment_metrics(simulate(ev, 2.2, seed=1))[1]["rms_error_deg"]
    without = segment_metrics(simulate(ev, 2.2, seed=1, controller_params={"feedforward.enabled": False}))[1][
        "rms_error_deg"]
    print("sine rms with/without FF", with_ff, without)
    assert with_ff <= 0.5 and with_ff <= 0.5 * without


@pytest.mark.parametrize("method", ["antagonistic", "passive_spring", "stiff"])
def test_methods_reach_the_angle(method):
    ev = [{**START, "method": method}, {"t": 0.2, "angle_deg": 15.0}]
    m = segment_metrics(simulate(ev, 1.4, seed=2))[1]
    assert m["ss_error_max_deg"] < 0.5


def test_stiffness_switch_does_not_move_the_arm():
    ev = [{**START, "angle_deg": 10.0}, {"t": 0.5, "stiffness": 28.0}, {"t": 1.3, "method": "antagonistic"}]
    res = simulate(ev, 2.0, seed=4)
    segs = segment_metrics(res)
    assert segs[1]["kind"] == "stiffness" and segs[1]["angle_drift_deg"] < 0.5
    assert segs[1]["stiffness_error_pct"] < 10.0 and segs[1]["feasible"]


def test_infeasible_stiffness_is_marked():
    res = simulate([{**START, "angle_deg": 20.0, "stiffness": 60.0}], 0.6, seed=0)
    assert not segment_metrics(res)[0]["feasible"]
