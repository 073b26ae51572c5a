"""`pam-actuator bench control --json`: shape of the output, one scenario (numbers are printed
by the benchmark; the claims about them are tested in test_control_closed_loop.py)."""
import math

import pytest

from pam_actuator_ros.benchmarks.control import measure

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)


def test_bench_control_reports_every_scenario_and_tuning():
    out = measure(scenarios=("target",))
    assert set(out) == {f"target.{t}.{m}" for t in ("defaults", "sim_yaml")
                        for m in ("settle_s_median", "settle_s_worst", "hold_err_deg_worst", "sine_rms_deg_median")}
    assert all(v is None or (isinstance(v, float) and math.isfinite(v) and v >= 0) for v in out.values())
    assert out["target.sim_yaml.sine_rms_deg_median"] > 0


def test_bench_safety_closed_time_by_hand():
    """bench safety's "all closed and staying so for 0.3 s" on hand-made output samples."""
    from pam_actuator_ros.benchmarks.safety import _closed_ms
    s = [(0.9, 5), (1.05, 5), (1.10, 0), (1.2, 0), (1.5, 0)]
    assert _closed_ms(s, 1.0, now=1.5) == pytest.approx(100.0)  # closed at 1.10 s, held since
    assert _closed_ms(s, 1.0, now=1.3) is None  # held only 0.2 s so far
    reopened = s[:3] + [(1.2, 1), (1.25, 0), (1.6, 0)]
    assert _closed_ms(reopened, 1.0, now=1.6) == pytest.approx(250.0)  # the closing that lasted
    assert _closed_ms([(1.1, 4), (1.5, 4)], 1.0, now=2.0) is None  # never closed


def test_bench_safety_respawn_summary_counts_the_trials_that_met_the_goals():
    """The worst of each figure, how many trials were back within 2 s, held within 1° and made
    the step after within the demo's goals, and how many had a spare take over; the step alone
    (nothing killed) is counted the same way."""
    from pam_actuator_ros.benchmarks.safety import _summary
    step = {"step_overshoot_pct": 1.0, "step_judged": True}
    rows = [{"back_s": 1.5, "peak_deviation_deg": 0.2, "closed_ms": None, "from_spare": True,
             "step_settle_s": 0.3, **step, "step_met": True},
            {"back_s": 2.5, "peak_deviation_deg": 1.4, "closed_ms": 30.0, "from_spare": False,
             "step_settle_s": None, **step, "step_met": False},
            {"back_s": None, "peak_deviation_deg": 0.5, "closed_ms": None, "from_spare": True,
             "step_settle_s": 0.4, "step_overshoot_pct": 4.0, "step_judged": True, "step_met": False}]
    out = _summary(rows)
    assert out == {"trials": 3, "from_spare": 2, "step_met": 1, "step_judged": 3, "back_s_max": 2.5,
                   "peak_deviation_deg_max": 1.4, "closed_ms_max": 30.0, "step_settle_s_max": 0.4,
                   "step_overshoot_pct_max": 4.0,
                   "back_within_2s": 1, "held_within_1deg": 2, "back_s_median": 2.0}
    alone = _summary([{"from_spare": False, "step_settle_s": 0.3, **step, "step_met": True}])
    assert alone == {"trials": 1, "from_spare": 0, "step_met": 1, "step_judged": 1, "step_settle_s_max": 0.3,
                     "step_overshoot_pct_max": 1.0}


class _ScriptedProbe:
    """As GraphProbe for bench safety's _step: ``arm(t)`` gives the true angle [deg] at each
    20-ms beat (None: nothing received), on a fake clock."""

    def __init__(self, arm, monkeypatch):
        import pam_actuator_ros.benchmarks.safety as safety
        self.now, self.arm, self.angle = 100.0, arm, []
        monkeypatch.setattr(safety.time, "monotonic", lambda: self.now)
        self.spin_for(1.0)

    def spin_for(self, seconds, each=None):
        end = self.now + seconds
        while self.now < end:
            self.now += 0.02
            deg = self.arm(self.now)
            if deg is not None:
                self.angle.append((self.now, math.radians(deg)))


@pytest.mark.parametrize("arm, judged, met", [
    (lambda t: 10.0 if t < 101.1 else 20.0, True, True),  # from the hold to the target at once
    (lambda t: 10.0 if t < 101.1 else 21.0, True, False),  # 10 % beyond: a real miss
    (lambda t: 20.0, False, False),  # already at the target: the loop had stopped there
    (lambda t: 10.0 if t < 101.1 else None, False, False),  # the probe heard nothing more
])
def test_bench_safety_judges_a_step_only_from_the_hold_and_with_the_angle_received(arm, judged, met, monkeypatch):
    from pam_actuator_ros.benchmarks.safety import _step
    probe = _ScriptedProbe(arm, monkeypatch)
    r = _step(probe, None, {"deg": 10.0})
    assert (r["step_judged"], r["step_met"]) == (judged, met), r
    assert judged or r["step_settle_s"] is None and r["step_overshoot_pct"] is None  # no figure


def _metrics(steps, sine, reports=None, overlaps=0):
    """A demo's metrics as graph_control reads them: the initial hold, ``steps`` as (settling,
    overshoot), one sine RMS."""
    segs = [{"kind": "step", "settling_s": 0.0, "overshoot_pct": 0.0}]
    segs += [{"kind": "step", "settling_s": s, "overshoot_pct": o} for s, o in steps]
    segs.append({"kind": "sine", "rms_error_deg": sine})
    return {"segments": segs, "safety": {"inlet_outlet_overlaps": overlaps, "fault_reports": reports or {
        "drift_detections": 0, "plausibility_trips": 0, "reading_steps": 0}}}


@pytest.mark.parametrize("steps, sine, reports, overlaps, meets", [
    ([(0.4, 5.0), (0.9, 19.9)], 1.4, None, 0, True),
    ([(0.4, 5.0), (1.1, 3.0)], 0.5, None, 0, False),  # settled too late
    ([(0.4, 5.0), (None, 3.0)], 0.5, None, 0, False),  # never settled
    ([(0.4, 20.5)], 0.5, None, 0, False),  # overshoot
    ([(0.4, 5.0)], 1.6, None, 0, False),  # sine
    ([(0.4, 5.0)], 0.5, {"drift_detections": 1, "plausibility_trips": 0, "reading_steps": 0}, 0, False),
    ([(0.4, 5.0)], 0.5, {"drift_detections": 0, "plausibility_trips": 0, "reading_steps": 0, "torque_check_trips": 1},
     0, False),  # the controller's torque check tripped on a fault-free run
    ([(0.4, 5.0)], 0.5, None, 1, False),  # an inlet and an outlet open together
])
def test_bench_graph_control_verdict_by_hand(steps, sine, reports, overlaps, meets):
    from pam_actuator_ros.benchmarks.graph_control import verdict
    ok, fig = verdict(_metrics(steps, sine, reports, overlaps))
    assert ok is meets
    assert fig["overshoot_pct"] == [round(o, 1) for _, o in steps]  # the initial hold is not a step


def test_bench_safety_refuses_the_layout_whose_one_process_is_the_plant_too():
    """composed_arm hosts every node with the simulated plant: killing or stopping a node there
    kills or stops the plant, so there is no fault to time. One line, before any graph starts."""
    import argparse

    from pam_actuator_ros.benchmarks import safety
    from pam_actuator_ros.cli.main import UsageError
    with pytest.raises(UsageError, match="hosts the simulated plant with every node"):
        safety.run(argparse.Namespace(config="composed_arm", trials=1))
