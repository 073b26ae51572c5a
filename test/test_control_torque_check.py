"""The torque check (control/torque_check.py): by hand, then in the headless closed loop."""
from __future__ import annotations

import math

import pytest

from pam_actuator_ros.control.closed_loop import graph_tuning, simulate
from pam_actuator_ros.control.torque_check import TorqueResidual
from pam_actuator_ros.paths import config_file
from pam_actuator_ros.plant.params import load_plant_params

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

G1, G2 = 5e-5, 4e-5  # N·m per Pa: |∂τ/∂p| of each muscle


def check(**kw):
    return TorqueResidual(**{"threshold": 0.5, "hold": 0.5, "max_velocity": 0.3, "settle": 0.3, **kw})


def feed(c, t0, t1, d, omega=0.0, shaping=False, dt=0.004):
    """Samples every ``dt`` from t0 to t1 (exclusive); returns the first time it was held, or None."""
    first = None
    n = int(round((t1 - t0) / dt))
    for i in range(n):
        t = t0 + i * dt
        if c.update(t, d, omega, shaping, G1, G2) and first is None:
            first = t
    return first


def test_trips_after_hold_seconds_beyond_the_threshold_and_names_both_readings():
    c = check()
    c.pause(0.0)
    assert feed(c, 0.0, 1.0, 0.4) is None  # within the threshold: friction and model error
    first = feed(c, 1.0, 3.0, -1.5)  # muscle 1 reads 30 kPa high (d = −g1·b1), or muscle 2 37.5 low
    assert first == pytest.approx(1.5, abs=0.005) and c.trips == 1
    b1, b2 = c.offsets
    assert b1 == pytest.approx(30e3) and b2 == pytest.approx(-37.5e3)
    assert "muscle 1's reading off by +30 kPa" in c.message() and "muscle 2's by -38 kPa" in c.message()


def test_not_judged_while_settling_shaping_or_moving_fast():
    c = check()
    c.pause(0.0)
    assert feed(c, 0.0, 0.3, 5.0) is None  # the settle time after a start
    assert feed(c, 0.3, 2.0, 5.0, shaping=True) is None
    assert feed(c, 2.0, 4.0, 5.0, omega=0.5) is None  # its first 0.09 s judged: the speed is low-passed
    # the speed falls from 0.5 to below 0.3 in 17 samples (0.1 + 0.4·0.96^k < 0.3), then 0.5 s
    assert feed(c, 4.0, 6.0, 5.0, omega=-0.1) == pytest.approx(4.0 + 17 * 0.004 + 0.5, abs=0.005)


def test_a_residual_that_changes_sign_or_dips_starts_the_hold_afresh():
    c = check()
    for k in range(10):  # 0.3 s one way, 0.3 s the other: a load swinging, never 0.5 s of one sign
        feed(c, 0.6 * k, 0.6 * k + 0.3, 1.0)
        feed(c, 0.6 * k + 0.3, 0.6 * k + 0.6, -1.0)
    assert c.trips == 0
    feed(c, 6.0, 6.4, 1.0)
    feed(c, 6.4, 6.5, 0.2)  # a dip within the bound
    assert feed(c, 6.5, 6.9, 1.0) is None and c.trips == 0


def test_samples_not_judged_in_between_start_the_run_again():
    """Still moments between shaped steps (or swings) do not add up: every 0.1 s judged, 0.1 s not."""
    c = check()
    for k in range(15):
        feed(c, 0.2 * k, 0.2 * k + 0.1, 1.0)
        feed(c, 0.2 * k + 0.1, 0.2 * k + 0.2, 1.0, shaping=True)
    assert c.trips == 0
    assert feed(c, 3.0, 4.0, 1.0) == pytest.approx(3.5, abs=0.005)


def test_clears_after_hold_seconds_within_half_the_threshold():
    c = check()
    assert feed(c, 0.0, 1.0, 1.0) is not None
    assert feed(c, 1.0, 2.0, 0.3) == 1.0  # within the threshold but not within half of it: still held
    held = [c.update(2.0 + i * 0.004, 0.2, 0.0, False, G1, G2) for i in range(200)]
    assert held.index(False) == 125  # 0.5 s within 0.25 N·m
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
    goes again: the loop is let go within a second, starts from the measured state and drives the
    valves again."""
    r = moving_target(faults={"pressure_bias_1_pa": 40e3}, at=0.0)
    assert (r["held"][r["t"] < 2.0] > 0.5).any()
    r = moving_target(faults={"pressure_bias_2_pa": -30e3}, at=0.5, seconds=6.0, cleared_at=3.0)
    t, held = r["t"], r["held"] > 0.5
    assert held[(t > 0.5) & (t < 3.0)].any() and not held[t > 4.0].any()
    assert (r["valves"][t > 4.0] != 0).any()
