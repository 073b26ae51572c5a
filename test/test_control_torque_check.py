"""The torque check (control/torque_check.py): by hand, then in the headless closed loop."""
from __future__ import annotations

import math

import pytest
import yaml

from pam_actuator_ros.control.closed_loop import graph_tuning, simulate
from pam_actuator_ros.control.torque_check import TorqueResidual
from pam_actuator_ros.paths import config_file
from pam_actuator_ros.plant.params import load_plant_params

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

G1, G2 = 5e-5, 4e-5  # N·m per Pa: |∂τ/∂p| of each muscle


def check(**kw):
    return TorqueResidual(**{"threshold": 0.5, "window": 1.0, "settle": 0.3, **kw})


def feed(c, t0, t1, d, shaping=False, dt=0.004):
    """Samples every ``dt`` from t0 to t1 (exclusive); returns the first time it was held, or None."""
    first = None
    n = int(round((t1 - t0) / dt))
    for i in range(n):
        t = t0 + i * dt
        if c.update(t, d, shaping, G1, G2) and first is None:
            first = t
    return first


def test_trips_when_the_window_mean_passes_the_threshold_and_names_both_readings():
    c = check()
    c.pause(0.0)
    assert feed(c, 0.0, 2.0, 0.4) is None  # within the threshold: friction and model error
    # muscle 1 reads 30 kPa high (d = −g1·b1), or muscle 2 37.5 low: the 1-s mean 0.4·(1−x) − 1.5·x
    # passes −0.5 once the bias fills x = 0.9/1.9 of the window
    first = feed(c, 2.0, 2.5, -1.5)
    assert first == pytest.approx(2.0 + 0.9 / 1.9, abs=0.005) and c.trips == 1
    assert "by at least -0.50 N·m" in c.message() and "muscle 1's reading off by at least +10 kPa" in c.message()
    feed(c, 2.5, 4.0, -1.5)
    b1, b2 = c.offsets  # the first whole window after the trip: the bias alone
    assert b1 == pytest.approx(30e3) and b2 == pytest.approx(-37.5e3)
    assert "by -1.50 N·m: muscle 1's reading off by +30 kPa" in c.message() and "muscle 2's by -38 kPa" in c.message()


def test_a_residual_that_swings_with_the_motion_averages_out_and_a_bias_on_it_does_not():
    """A moving arm: d swings ±1.5 N·m at 0.8 Hz (the model's error at speed) and never trips it
    (a 1-s mean of it stays within 1.5·sin(0.8π)/(0.8π) = 0.35 N·m); the same swing around −0.9 N·m
    (a bias) trips it within the window."""
    c = check()
    for i in range(2500):  # 10 s
        t = i * 0.004
        assert not c.update(t, 1.5 * math.sin(2 * math.pi * 0.8 * t), False, G1, G2)
    assert c.peak == pytest.approx(1.5 * math.sin(0.8 * math.pi) / (0.8 * math.pi), abs=0.005)  # the margin left
    for i in range(2500, 5000):
        t = i * 0.004
        if c.update(t, -0.9 + 1.5 * math.sin(2 * math.pi * 0.8 * t), False, G1, G2):
            break
    assert c.trips == 1 and t - 10.0 < 1.0


def test_not_judged_while_settling_or_shaping_and_a_restart_empties_the_window():
    c = check()
    c.pause(0.0)
    assert feed(c, 0.0, 0.3, 5.0) is None  # the settle time after a start
    assert feed(c, 0.3, 2.0, 5.0, shaping=True) is None
    assert feed(c, 2.0, 2.9, 5.0) is None  # 0.9 s judged: not a whole window yet
    c.pause(2.9)  # a (re)start: the window starts again after the settle time
    assert feed(c, 2.9, 4.1, 5.0) is None
    assert feed(c, 4.1, 5.0, 5.0) == pytest.approx(4.2, abs=0.005)  # 3.2 + 1.0 s


def test_the_window_skips_over_what_is_not_judged():
    """Still moments between shaped steps add up: every 0.1 s judged, 0.1 s not; a stall in the
    samples counts as at most MAX_GAP_S."""
    c = check()
    for k in range(9):
        assert feed(c, 0.2 * k, 0.2 * k + 0.1, 1.0) is None
        feed(c, 0.2 * k + 0.1, 0.2 * k + 0.2, 1.0, shaping=True)
    assert feed(c, 1.8, 2.0, 1.0) == pytest.approx(1.9, abs=0.001)  # 0.896 s judged before it, then 26 samples
    c = check()
    feed(c, 0.0, 0.5, 1.0)
    assert feed(c, 5.0, 5.6, 1.0) == pytest.approx(5.484, abs=0.001)  # 0.496 + 0.02 + 121 samples


def test_clears_after_a_whole_window_within_half_the_threshold():
    c = check()
    assert feed(c, 0.0, 1.1, 1.0) is not None
    assert feed(c, 1.1, 2.5, 0.3) == 1.1  # within the threshold but not within half of it: still held
    held = [c.update(2.5 + i * 0.004, 0.2, False, G1, G2) for i in range(300)]
    # the window after 2.5 s: 0.3 and 0.2 N·m mixed, within 0.25 once 0.2 fills half of it
    assert held.index(False) == pytest.approx(125, abs=1)
    assert not c.tripped and c.trips == 1


def test_threshold_0_is_off():
    c = check(threshold=0.0)
    assert feed(c, 0.0, 5.0, 10.0) is None and c.trips == 0


def moving_target(plant=None, faults=None, at=1.5, seconds=4.0, seed=1, delay="loaded", cleared_at=None):
    """The graph fault tests' moving target (0.05 rad plus a 2° 0.5 Hz sine, targets every 20 ms),
    the graph's tuning; ``faults`` on the plant from ``at`` s (from the first sample if 0) until
    ``cleared_at``."""
    cp, rp, max_open = graph_tuning(config_file("sim.yaml"))
    events = [{"t": i * 0.02, "angle_deg": math.degrees(0.05) + 2.0 * math.sin(math.pi * i * 0.02)}
              for i in range(int(seconds / 0.02))]
    if faults:
        events[int(round(at / 0.02))]["faults"] = faults
    if cleared_at is not None:
        events[int(round(cleared_at / 0.02))]["faults"] = {}
    pp = load_plant_params(config_file(plant)) if plant else None
    return simulate(events, seconds, controller_params=cp, regulator_params=rp, plant_params=pp, seed=seed,
                    delay=delay, max_open_time=max_open)


@pytest.mark.parametrize("plant", [None, "plants/plant_id_high.yaml", "plants/plant_fast_valves.yaml"])
@pytest.mark.parametrize("muscle,bias", [(1, 30e3), (1, -30e3), (2, 30e3), (2, -30e3)])
def test_a_30_kpa_bias_holds_the_loop_off_within_2_s_and_the_valves_close(plant, muscle, bias):
    """Either muscle, either sign, three plants (two the check was not set on): held off within 2 s
    of the bias arriving; the driver's command timeout then closes every valve; the offset the
    message names for the biased muscle is the bias within 30 %."""
    r = moving_target(plant, {f"pressure_bias_{muscle}_pa": bias})
    t, held = r["t"], r["held"] > 0.5
    assert not held[t < 1.5].any()
    first = t[held][0]
    assert first - 1.5 <= 2.0
    assert (r["valves"][(t > first + 0.15) & held] == 0).all()  # command timeout 0.1 s, then all closed
    assert r["controller"].torque_check.offsets[muscle - 1] == pytest.approx(bias, rel=0.3)


def test_a_bias_present_from_the_start_is_found_and_one_that_goes_lets_the_loop_go():
    """From the first sample on (the reading-step check cannot see it: no step); and a bias that
    goes again: the loop is let go within the window (1.5 s), starts from the measured state and
    drives the valves again."""
    r = moving_target(faults={"pressure_bias_1_pa": 40e3}, at=0.0)
    assert (r["held"][r["t"] < 2.0] > 0.5).any()
    r = moving_target(faults={"pressure_bias_2_pa": -30e3}, at=0.5, seconds=6.0, cleared_at=3.0)
    t, held = r["t"], r["held"] > 0.5
    assert held[(t > 0.5) & (t < 3.0)].any() and not held[t > 4.5].any()
    assert (r["valves"][t > 4.5] != 0).any()


@pytest.mark.parametrize("plant", [None, "plants/plant_id_high.yaml"])
@pytest.mark.parametrize("muscle,bias", [(1, 30e3), (2, -30e3)])
def test_a_bias_arriving_while_the_arm_swings_is_found_within_2_s(plant, muscle, bias):
    """The `sines` scenario's ±12° at 0.8 Hz (up to 1.2 rad/s), the bias arriving mid-sine with the
    bridge's delays: held off within 2 s. Judged on a still arm only, as before, it waited for the
    next hold (4.2–15 s headless)."""
    cp, rp, max_open = graph_tuning(config_file("sim.yaml"))
    events = yaml.safe_load(config_file("scenarios/sines.yaml").read_text())["events"]
    events = [*events, {"t": 2.5, "faults": {f"pressure_bias_{muscle}_pa": bias}}]
    pp = load_plant_params(config_file(plant)) if plant else None
    r = simulate(events, 5.0, controller_params=cp, regulator_params=rp, plant_params=pp, seed=2, delay="bridge",
                 max_open_time=max_open)
    t, held = r["t"], r["held"] > 0.5
    assert not held[t < 2.5].any()
    assert held.any() and t[held][0] - 2.5 <= 2.0
