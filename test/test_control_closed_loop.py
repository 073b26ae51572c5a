"""Closed loop against the simulated plant core (deterministic seeds, simulated time: not timed)."""
from __future__ import annotations


import numpy as np
import pytest

pytest.importorskip("pam_actuator_ros.plant")
from pam_actuator_ros.control.closed_loop import (DelayModel, PathDelay, delay_model, segment_metrics,  # noqa: E402
                                                  simulate, step_and_sine)
from pam_actuator_ros.control.params import ZERO_DELAY_TUNING  # noqa: E402

START = {"t": 0.0, "angle_deg": 0.0, "stiffness": 20.0, "method": "stiffness"}


def test_step_0_to_30_deg_meets_the_targets():
    """Zero transport delay with the zero-delay tuning (the defaults are tuned for delay)."""
    res = simulate([START, {"t": 0.3, "angle_deg": 30.0}], 1.8, ZERO_DELAY_TUNING, seed=3)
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
    with_ff = segment_metrics(simulate(ev, 2.2, ZERO_DELAY_TUNING, seed=1))[1]["rms_error_deg"]
    without = segment_metrics(simulate(ev, 2.2, seed=1, controller_params={
        **ZERO_DELAY_TUNING, "feedforward.enabled": False}))[1]["rms_error_deg"]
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


# --- transport delay (the node graph's sensor→controller→valve latency) ---------------------

def test_delay_model_is_seeded_and_shaped_like_the_graph():
    a, b = delay_model("target", seed=5), delay_model("target", seed=5)
    assert a.total_stats() == b.total_stats()
    st = a.total_stats()
    assert 0.004 <= st["median_s"] <= 0.006 and 0.010 <= st["p99_s"] <= 0.025
    assert delay_model("spikes").total_stats()["p99_s"] > 0.02
    assert delay_model(None) is None and delay_model("none") is None


def test_zero_delay_model_equals_the_ideal_loop():
    ev = [START, {"t": 0.1, "angle_deg": 10.0}]
    ideal = simulate(ev, 0.3, seed=2)
    zero = simulate(ev, 0.3, seed=2, delay=DelayModel(PathDelay(), PathDelay()))
    assert np.array_equal(ideal["phi"], zero["phi"]) and np.array_equal(ideal["command"], zero["command"])


def test_defaults_with_zero_delay_stay_good():
    r = step_and_sine(seed=3, hold_s=1.2)
    print("zero delay, defaults", r)
    assert r["settling_s"] is not None and r["settling_s"] <= 0.6 and r["overshoot_pct"] <= 4.5
    assert r["ss_error_max_deg"] <= 0.3 and r["limit_cycle_pp_deg"] <= 0.5 and r["hold_openings_per_s"] < 25
    assert r["sine_rms_deg"] <= 0.8 and r["sine_rms_deg"] <= 0.5 * r["sine_rms_fb_deg"]


def test_defaults_hold_with_target_delay_where_the_old_tuning_oscillates():
    """~5 ms median, p99 ~15 ms sensor→valve delay at 500 Hz."""
    new = step_and_sine(delay="target", seed=1, hold_s=1.2, sine=False)
    old = step_and_sine(ZERO_DELAY_TUNING, delay="target", seed=1, hold_s=1.2, sine=False)
    print("target delay new", new, "old", old)
    assert new["settling_s"] is not None and new["settling_s"] <= 1.0 and new["overshoot_pct"] <= 6.0
    assert new["ss_error_max_deg"] <= 0.5 and new["limit_cycle_pp_deg"] <= 1.0
    assert new["hold_openings_per_s"] < 25
    assert old["limit_cycle_pp_deg"] > 3 * max(new["limit_cycle_pp_deg"], 0.5)


def test_delay_spikes_degrade_gracefully():
    """20-30 ms spikes on 1.5 % of the messages: no sustained large oscillation."""
    r = step_and_sine(delay="spikes", seed=1, hold_s=1.5, sine=False)
    old = step_and_sine(ZERO_DELAY_TUNING, delay="spikes", seed=1, hold_s=1.5, sine=False)
    print("spikes new", r, "old", old)
    assert r["ss_error_max_deg"] <= 6.0 and r["limit_cycle_pp_deg"] <= 10.0
    assert old["limit_cycle_pp_deg"] > 3 * r["limit_cycle_pp_deg"]


def test_sim_yaml_tuning_survives_a_loaded_machine():
    """config/sim.yaml's regulator settings against the "loaded" delays (10-40 ms spikes on 3 % of
    the messages, both paths) with the graph's stall guards: the hold stays within a few degrees
    where the core defaults keep the arm oscillating. Four seeds, simulated time."""
    from pam_actuator_ros.control.closed_loop import graph_tuning
    from pam_actuator_ros.paths import config_file
    tuned, max_open_time = graph_tuning(config_file("sim.yaml"))
    guards = {"max_sample_age": tuned["max_sample_age"]}
    runs = {name: [step_and_sine(cp, delay="loaded", seed=s, hold_s=1.5, sine=False,
                                 max_open_time=max_open_time) for s in range(4)]
            for name, cp in (("sim.yaml", tuned), ("defaults", guards))}
    worst = {n: max(r["max_abs_error_last_1s_deg"] for r in rs) for n, rs in runs.items()}
    cycle = {n: float(np.mean([r["limit_cycle_pp_deg"] for r in rs])) for n, rs in runs.items()}
    print("loaded delays: worst |error| in the last 1 s of the hold", worst, "mean limit cycle", cycle)
    assert worst["sim.yaml"] <= 5.0 and cycle["sim.yaml"] <= 2.0
    assert worst["defaults"] > 1.5 * worst["sim.yaml"] and cycle["defaults"] > 3 * cycle["sim.yaml"]
