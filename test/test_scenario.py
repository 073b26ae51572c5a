"""Scenario parsing (segment kinds, clear errors naming the field) and the demo metrics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pam_actuator_ros.model import Muscle, RotaryActuator, load_load, load_muscle, load_rig
from pam_actuator_ros.paths import config_file
from pam_actuator_ros.scenario import ScenarioError, load_scenario, parse_scenario
from pam_actuator_ros.scenario.metrics import Traces, evaluate, goals, overlaps, step_metrics, valve_openings_per_s

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

EXAMPLE = {"duration": 20.0, "events": [
    {"t": 0.0, "angle_deg": 0.0, "stiffness": 20.0, "method": "stiffness"},
    {"t": 1.0, "angle_deg": 30.0},
    {"t": 5.0, "angle_deg": -20.0},
    {"t": 9.0, "sine": {"amplitude_deg": 20.0, "frequency_hz": 0.5, "offset_deg": 0.0, "duration": 6.0}},
    {"t": 16.0, "stiffness": 28.0},
    {"t": 18.0, "payload_kg": 0.5}]}


def test_segment_kinds_and_bounds():
    sc = parse_scenario(EXAMPLE)
    assert [s.kind for s in sc.segments] == ["step", "step", "step", "sine", "stiffness", "payload"]
    assert [s.t_end for s in sc.segments] == [1.0, 5.0, 9.0, 16.0, 18.0, 20.0]
    assert sc.segments[1].previous_angle_deg == 0.0 and sc.segments[1].angle_deg == 30.0
    assert sc.segments[4].stiffness == 28.0 and sc.segments[4].method == "stiffness"
    assert sc.segments[5].payload_kg == 0.5 and sc.segments[5].stiffness == 28.0


def test_sine_target_and_hold_after_it_ends():
    sc = parse_scenario(EXAMPLE)
    assert sc.angle_deg(9.5) == pytest.approx(20.0 * math.sin(2 * math.pi * 0.5 * 0.5))
    assert sc.angle_deg(15.5) == pytest.approx(0.0, abs=1e-9)  # 3 whole periods → back at offset
    assert sc.angle_deg(3.0) == 30.0


def test_default_scenario_file_parses():
    sc = load_scenario(config_file("scenarios/default.yaml"))
    assert sc.duration > 0 and len(sc.segments) >= 5


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d.pop("duration"), "duration"),
    (lambda d: d["events"][1].update(angle_deg="thirty"), "events[1].angle_deg"),
    (lambda d: d["events"][0].update(method="magic"), "events[0].method"),
    (lambda d: d["events"][2].update(t=0.5), "events[2].t"),
    (lambda d: d["events"][3]["sine"].pop("frequency_hz"), "events[3].sine.frequency_hz"),
    (lambda d: d["events"][4].update(stiffnes=3.0), "events[4].stiffnes"),
    (lambda d: d["events"][4].update(stiffness=-3.0), "events[4].stiffness"),
    (lambda d: d["events"][5].update(t=25.0), "events[5].t"),
    (lambda d: d["events"][1].update(angle_deg=float("nan")), "events[1].angle_deg"),
])
def test_malformed_scenario_names_the_field(mutate, field):
    import copy
    d = copy.deepcopy(EXAMPLE)
    mutate(d)
    with pytest.raises(ScenarioError) as e:
        parse_scenario(d)
    assert str(e.value).startswith(field)


def test_step_metrics_on_a_known_response():
    # first-order response to a 30° step with time constant 0.1 s: settles into ±0.5° at
    # t = τ·ln(30/0.5) ≈ 0.409 s, no overshoot, no steady-state error at the end
    t = np.arange(0, 4, 1e-3)
    a = 30.0 * (1 - np.exp(-t / 0.1))
    m = step_metrics(t, a - 30.0, a, 30.0, 0.0, 0.0, 4.0)
    assert m["settling_s"] == pytest.approx(0.1 * math.log(60), abs=2e-3)
    assert m["overshoot_pct"] == 0.0
    assert m["ss_error_deg"] < 1e-9 and m["limit_cycle_pp_deg"] < 1e-9
    # a 10 % overshoot is seen as such, and an error that never settles gives None
    a2 = a + 3.0 * np.exp(-((t - 2.0) / 0.1) ** 2)  # +3° bump where a ≈ 30°
    assert step_metrics(t, a2 - 30, a2, 30.0, 0.0, 0.0, 4.0)["overshoot_pct"] == pytest.approx(10.0, abs=0.05)
    never = step_metrics(t, np.full_like(t, 1.0), a, 30.0, 0.0, 0.0, 4.0)
    assert never["settling_s"] is None
    # a hand-made limit cycle: ±0.2° at 4 Hz around 30.3° (2 whole periods in the 0.5 s window):
    # mean |err| 0.3°, max 0.5°, 0.4° peak to peak
    lc = 30.3 + 0.2 * np.sin(2 * np.pi * 4 * t)
    m = step_metrics(t, lc - 30.0, lc, 30.0, 0.0, 0.0, 4.0)
    assert m["ss_error_max_deg"] == pytest.approx(0.5, abs=1e-4) and m["limit_cycle_pp_deg"] == pytest.approx(0.4,
                                                                                                              abs=1e-4)
    assert m["ss_error_deg"] == pytest.approx(0.3, abs=1e-3)
    # a recording with a gap over the steady-state window gives no steady-state figure (not a crash)
    early = t < 2.0
    gap = step_metrics(t[early], a[early] - 30.0, a[early], 30.0, 0.0, 0.0, 4.0)
    assert gap["ss_error_deg"] is None and gap["limit_cycle_pp_deg"] is None


def test_valve_counters():
    bits = np.array([0, 1, 1, 0, 1, 0, 0b0011, 0b1100, 0b0110])
    assert overlaps(bits) == 2
    per_s = valve_openings_per_s(np.arange(bits.size), bits, 2.0)
    assert per_s["muscle_1_inlet"] == pytest.approx(3 / 2.0)  # rises at index 1, 4, 6
    assert per_s["muscle_2_outlet"] == pytest.approx(1 / 2.0)


def test_evaluate_on_ideal_traces_gives_zero_errors_and_real_stiffness_error():
    rig = config_file("rig.yaml")
    act = RotaryActuator(Muscle(load_muscle(config_file("muscle_mas20.yaml"))), load_rig(rig), load_load(rig))
    sc = parse_scenario({"duration": 3.0, "events": [{"t": 0.0, "angle_deg": 0.0, "stiffness": 20.0},
                                                      {"t": 1.0, "angle_deg": 10.0}]})
    t = np.arange(0, 3, 2e-3)
    target = np.array([sc.angle_deg(x) for x in t])
    inv = act.inverse(np.radians(target), stiffness=np.full(t.size, 20.0))
    # pressures 5 % above the stiffness solution: the stiffness error must show it
    tr = Traces(t=t, phi=np.radians(target), t_p=t, p1_gauge=inv.p1, p2_gauge=inv.p2,
                t_valves=t, valves=np.zeros(t.size, int), t_cmd=t, latency_s=np.full(t.size, 1e-3))
    res = evaluate(sc, tr, act)
    s1 = res["segments"][1]
    assert s1["settling_s"] == 0.0 and s1["ss_error_deg"] == 0.0 and s1["feasible"]
    assert s1["stiffness_error_pct"] == pytest.approx(0.0, abs=1e-6)
    assert res["safety"]["inlet_outlet_overlaps"] == 0
    assert res["loop"]["rate_hz"] == pytest.approx(500.0, rel=1e-6)
    assert res["loop"]["latency_p99_ms"] == pytest.approx(1.0)
    tr.p1_gauge = inv.p1 * 1.05
    tr.p2_gauge = inv.p2 * 1.05
    assert evaluate(sc, tr, act)["segments"][1]["stiffness_error_pct"] > 1.0


def test_infeasible_stiffness_is_marked_not_counted():
    rig = config_file("rig.yaml")
    act = RotaryActuator(Muscle(load_muscle(config_file("muscle_mas20.yaml"))), load_rig(rig), load_load(rig))
    sc = parse_scenario({"duration": 2.0, "events": [{"t": 0.0, "angle_deg": 0.0, "stiffness": 60.0}]})
    t = np.arange(0, 2, 2e-3)
    z = np.zeros(t.size)
    res = evaluate(sc, Traces(t=t, phi=z, t_p=t, p1_gauge=z + 6e5, p2_gauge=z + 6e5, t_valves=t,
                              valves=z.astype(int)), act)
    assert res["segments"][0]["feasible"] is False and res["segments"][0]["stiffness_error_pct"] is None


def test_evaluate_on_a_hand_made_response():
    """Non-ideal traces with answers worked out by hand: a 10° step that ramps to 11° in 0.2 s and
    back to 10.2° in 0.1 s (overshoot 10 %, inside ±0.5° from t = 1.2625 s, so the first 2 ms sample
    in the band is 1.264 s: settling 0.264 s; steady state 0.2°, no limit cycle); a ±20° 0.5 Hz sine
    tracked with a 0.3° ripple at 2 Hz over whole periods (RMS 0.3/√2); latencies 1…100 ms (p99
    99.01 ms, median 50.5 ms, numpy's linear percentile); command periods alternating 2 and 6 ms
    (250 Hz, every period 2 ms off the median)."""
    rig = config_file("rig.yaml")
    act = RotaryActuator(Muscle(load_muscle(config_file("muscle_mas20.yaml"))), load_rig(rig), load_load(rig))
    sc = parse_scenario({"duration": 5.0, "events": [
        {"t": 0.0, "angle_deg": 0.0, "stiffness": 20.0}, {"t": 1.0, "angle_deg": 10.0},
        {"t": 3.0, "sine": {"amplitude_deg": 20.0, "frequency_hz": 0.5, "offset_deg": 0.0, "duration": 2.0}}]})
    t = np.arange(2500) * 2e-3
    phi = np.interp(t, [0.0, 1.0, 1.2, 1.3, 3.0], [0.0, 0.0, 11.0, 10.2, 10.2])
    sine = t >= 3.0 - 1e-9
    phi[sine] = np.array([sc.angle_deg(x) for x in t[sine]]) + 0.3 * np.sin(2 * np.pi * 2.0 * (t[sine] - 3.0))
    z = np.zeros(t.size)
    periods = np.tile([2e-3, 6e-3], 200)
    tr = Traces(t=t, phi=np.radians(phi), t_p=t, p1_gauge=z + 2e5, p2_gauge=z + 2e5, t_valves=t,
                valves=z.astype(int), t_cmd=np.concatenate([[0.0], np.cumsum(periods)]),
                latency_s=np.random.default_rng(0).permutation(np.arange(1, 101)) * 1e-3)
    res = evaluate(sc, tr, act)
    hold, step, sin = res["segments"]
    assert hold["settling_s"] == 0.0 and hold["overshoot_pct"] is None
    assert step["overshoot_pct"] == pytest.approx(10.0, rel=1e-9)
    assert step["settling_s"] == pytest.approx(0.264, abs=1e-9)
    assert step["ss_error_deg"] == pytest.approx(0.2, abs=1e-9)
    assert step["ss_error_max_deg"] == pytest.approx(0.2, abs=1e-9)
    assert step["limit_cycle_pp_deg"] == pytest.approx(0.0, abs=1e-9)
    assert sin["rms_error_deg"] == pytest.approx(0.3 / math.sqrt(2), rel=2e-3)
    assert res["loop"]["latency_p99_ms"] == pytest.approx(99.01, rel=1e-9)
    assert res["loop"]["latency_median_ms"] == pytest.approx(50.5, rel=1e-9)
    assert res["loop"]["rate_hz"] == pytest.approx(250.0, rel=1e-9)
    assert res["loop"]["period_p99_error_ms"] == pytest.approx(2.0, rel=1e-6)
    # 10 % of a 10° step is 1°, beyond max(3 %, 0.3°): missed; the sine's 0.21° is within 0.5°
    assert step["step_deg"] == 10.0 and hold["step_deg"] is None
    assert res["goals"] == {"steps": 1, "steps_met": 0, "steps_missed_at_s": [1.0], "sines": 1, "sines_met": 1}


def test_goals_count_steps_by_the_larger_of_3_percent_and_0_3_degrees():
    """A 30° step may overshoot up to 0.9° (3 %: 0.89° passes, 0.95° not), a 5° step 0.3° (not
    0.15°: 0.29° passes); settling counts up to 0.5 s; an unsettled step (None) misses; the first target and a
    step within the settling band are not judged."""
    def step(t, size, settle, over_deg):
        return {"kind": "step", "t_start": t, "step_deg": size, "settling_s": settle,
                "overshoot_pct": None if not size or size <= 0.5 else over_deg / size * 100.0}
    segs = [step(0.0, None, 0.0, 0.0), step(1.0, 30.0, 0.5, 0.89), step(2.0, 30.0, 0.3, 0.95),
            step(3.0, 5.0, 0.3, 0.29), step(4.0, 5.0, 0.51, 0.0), step(5.0, 5.0, None, 0.0),
            step(6.0, 0.4, 0.0, 0.0), {"kind": "sine", "t_start": 7.0, "rms_error_deg": 0.5},
            {"kind": "sine", "t_start": 8.0, "rms_error_deg": 0.51}]
    assert goals(segs) == {"steps": 5, "steps_met": 2, "steps_missed_at_s": [2.0, 4.0, 5.0], "sines": 2, "sines_met": 1}


def test_plots_name_the_changes_the_angle_does_not_show():
    from pam_actuator_ros.scenario.plots import event_labels
    assert event_labels(load_scenario(config_file("scenarios/default.yaml"))) == [(16.0, "K* 28"),
                                                                                 (18.0, "payload 0.5 kg")]
    sc = parse_scenario({"duration": 3.0, "events": [
        {"t": 0.0, "angle_deg": 0.0, "stiffness": 20.0, "method": "stiffness"},
        {"t": 1.0, "angle_deg": 5.0},
        {"t": 2.0, "method": "antagonistic", "stiffness": 15.0}]})
    assert event_labels(sc) == [(2.0, "K* 15, method antagonistic")]


def test_demo_reports_every_parameter_change_a_node_refused_or_left_unanswered():
    """The scenario's method/payload changes are fire-and-forget inside the timed loop; afterwards
    each answer is checked: a refusal or a silence is said and lands in the metrics."""
    from types import SimpleNamespace as NS

    from pam_actuator_ros.cli.demo import _check_parameter_sets

    class Future:
        def __init__(self, result):
            self._result = result

        def done(self):
            return self._result is not None

        def result(self):
            return self._result

    def answer(ok, reason=""):
        return Future(NS(results=[NS(successful=ok, reason=reason)]))
    sets = [(0.0, "stiffness_manager", "method", "stiff", answer(True)),
            (4.0, "stiffness_manager", "method", "bogus", answer(False, "method: not one of ...")),
            (9.0, "feedforward", "payload_kg", 0.3, Future(None))]
    said = []
    refused = _check_parameter_sets(sets, NS(spin_once=lambda timeout_sec: None), said.append, timeout=0.05)
    assert [(r["node"], r["value"], r["reason"]) for r in refused] == [
        ("stiffness_manager", "bogus", "method: not one of ..."), ("feedforward", 0.3, "no answer")]
    assert len(said) == 2 and "bogus" in said[0] and "no answer" in said[1]
