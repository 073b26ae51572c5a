"""Pressure plausibility (control/plausibility.py) alone and inside the closed loop: trips on a
reading that does not follow the valves, never on the nominal plant."""
from __future__ import annotations

import pytest

from pam_actuator_ros.control.params import REGULATOR_PARAMS
from pam_actuator_ros.control.plausibility import PressurePlausibility
from pam_actuator_ros.params import validate

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

P_MAX = 600e3
DT = 0.002


def shipped(**changed) -> PressurePlausibility:
    """The check as the valve driver builds it from its parameter table, with ``changed`` keys
    (``timeout`` for ``plausibility.timeout``, ...) set."""
    p = validate(REGULATOR_PARAMS, {f"plausibility.{k}": v for k, v in changed.items()})
    return PressurePlausibility.from_params(P_MAX, p)


def run(check, pressure_of, action, seconds, t0=0.0):
    """Feed ``action`` for both muscles with measured pressures pressure_of(t); returns the outputs."""
    out, t = [], t0
    while t < t0 + seconds:
        p = pressure_of(t)
        out.append((t, check.update(t, (action, action), (p, p))))
        t += DT
    return out


def test_fill_without_rise_trips_and_closes_the_muscle():
    check = shipped(timeout=0.3)
    out = run(check, lambda t: 0.0, 1, 0.5)  # transducer reads atmospheric
    first = next(t for t, a in out if a[0] == 0)
    assert 0.3 <= first <= 0.3 + 2 * DT
    assert all(a == (0, 0) for t, a in out if t > first)
    assert check.tripped(0) and check.tripped(1) and check.trips == 2
    assert "pressure not following valves (muscle 1: inlet open, pressure not rising)" in check.faults


def test_a_trip_outlives_a_reset_of_the_loop_until_its_retry():
    """The loop's reset at a command timeout keeps a tripped muscle closed (a dropped-out sensor is
    the hardware's state); a reset without ``latched`` (the operator's re-arm) clears it."""
    check = shipped(timeout=0.3)
    run(check, lambda t: 0.0, 1, 0.5)
    assert check.tripped(0)
    check.reset(latched=True)
    assert check.tripped(0) and check.update(0.6, (1, 1), (0.0, 0.0)) == (0, 0)
    check.reset()
    assert not check.tripped(0) and check.update(0.7, (1, 1), (0.0, 0.0)) == (1, 1)


def test_exhaust_without_fall_trips():
    check = shipped(timeout=0.3)
    out = run(check, lambda t: 300e3, -1, 0.5)  # e.g. an inlet stuck open against the outlet
    assert out[-1][1] == (0, 0)
    assert "outlet open, pressure not falling" in check.faults[0]


def test_following_pressure_never_trips():
    check = shipped(timeout=0.3)
    run(check, lambda t: 50e3 + 0.5e6 * t, 1, 0.9)  # fills at 0.5 MPa/s up to the margin
    run(check, lambda t: 500e3 - 0.5e6 * (t - 1.0), -1, 0.8, t0=1.0)
    assert check.trips == 0 and not check.faults


def test_cumulative_and_off_near_the_range_ends():
    check = shipped(timeout=0.3)
    # short fill pulses separated by holds add up
    t = 0.0
    while t < 2.0:  # 20 % duty: 0.4 s open in total
        check.update(t, (1 if (t % 0.05) < 0.01 else 0, 0), (100e3, 100e3))
        t += DT
    assert check.tripped(0) and not check.tripped(1)
    # filling against the supply (within the margin of p_max) and exhausting at atmospheric are normal
    check = shipped(timeout=0.3)
    run(check, lambda t: P_MAX - 20e3, 1, 1.0)
    run(check, lambda t: 10e3, -1, 1.0, t0=1.0)
    assert check.trips == 0


def test_retry_rearms_and_zero_timeout_is_off():
    check = shipped(timeout=0.3, retry=1.0)
    run(check, lambda t: 0.0, 1, 0.4)
    assert check.tripped(0)
    out = run(check, lambda t: 0.0, 1, 0.02, t0=1.5)
    assert out[-1][1] == (1, 1) and not check.tripped(0)  # driven again, re-checked
    off = shipped(timeout=0.0)
    assert run(off, lambda t: 0.0, 1, 1.0)[-1][1] == (1, 1) and off.trips == 0


def test_no_trip_in_the_nominal_closed_loop():
    """Steps up to high stiffness (pressures near p_max), a sine and a method switch against the
    plant model, without and with the graph's transport-delay model: the check stays quiet."""
    from pam_actuator_ros.control.closed_loop import simulate
    start = {"t": 0.0, "angle_deg": 0.0, "stiffness": 20.0, "method": "stiffness"}
    scenarios = [
        [start, {"t": 0.2, "angle_deg": 30.0}, {"t": 1.2, "angle_deg": -30.0}, {"t": 2.2, "stiffness": 150.0},
         {"t": 3.0, "method": "antagonistic"}],
        [start, {"t": 0.2, "sine": {"amplitude_deg": 20.0, "frequency_hz": 0.5, "duration": 2.0}}],
    ]
    for delay in (None, "target"):
        for ev in scenarios:
            res = simulate(ev, 3.6 if len(ev) > 2 else 2.2, seed=1, delay=delay)
            plaus = res["pressure_loop"].plausibility
            assert plaus.trips == 0, (delay, ev, plaus.faults)
