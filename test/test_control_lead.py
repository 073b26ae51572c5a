"""feedforward.lead: the feed-forward pressures lead a moving set-point, and only a moving one."""
from __future__ import annotations

import pytest

from pam_actuator_ros.control.closed_loop import default_actuator, step_and_sine
from pam_actuator_ros.control.controller import Controller
from pam_actuator_ros.control.params import CONTROLLER_PARAMS
from pam_actuator_ros.params import validate

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)


def _controller(lead):
    return Controller(default_actuator(), validate(CONTROLLER_PARAMS, {"feedforward.lead": lead}))


def test_lead_follows_the_set_point_rate_and_vanishes_when_it_stops():
    c = _controller(0.02)
    # set-points at 100 Hz, muscle 1 rising 1 MPa/s (10 kPa per message), muscle 2 falling
    for i in range(30):
        c.set_point(i * 0.01, 0.001 * i, 300e3 + 1e4 * i, 300e3 - 1e4 * i)
    l1, l2 = c._lead(0.295)
    assert l1 == pytest.approx(0.02 * 1e6, rel=0.05) and l2 == pytest.approx(-0.02 * 1e6, rel=0.05)
    assert c._lead(0.29 + 0.2) == (0.0, 0.0)  # no set-point for 0.2 s: no lead
    for i in range(30, 60):  # the set-point holds still: the lead decays to nothing
        c.set_point(i * 0.01, 0.029, 590e3, 10e3)
    assert abs(c._lead(0.595)[0]) < 1e3


def test_a_jump_is_left_to_the_shaper_not_led():
    c = _controller(0.02)
    c.set_point(0.00, 0.0, 300e3, 300e3)
    c.set_point(0.01, 0.0, 300e3, 300e3)
    c.set_point(0.02, 0.5, 500e3, 100e3)  # 29° jump: min-jerk shaping, no lead spike
    assert c._lead(0.021) == (0.0, 0.0)


def test_lead_cuts_the_sine_error_without_touching_the_step():
    """Zero delay, seed 1: ±20° 0.5 Hz sine RMS falls with a 20 ms lead; the step is unchanged."""
    base = step_and_sine({"feedforward.lead": 0.0}, seed=1, hold_s=1.0)
    led = step_and_sine({"feedforward.lead": 0.02}, seed=1, hold_s=1.0)
    assert led["sine_rms_deg"] < 0.8 * base["sine_rms_deg"]
    assert led["settling_s"] == base["settling_s"]


def test_a_pressure_only_jump_is_not_led():
    """A stiffness change at a constant angle is a pressure jump: blended by the shaper, no lead
    (a lead on it once put a 75 kPa common-mode kick on both muscles in the graph)."""
    c = _controller(0.02)
    c.set_point(0.00, 0.1, 380e3, 380e3)
    c.set_point(0.01, 0.1, 380e3, 380e3)
    c.set_point(0.02, 0.1, 530e3, 530e3)
    assert c._lead(0.021) == (0.0, 0.0)
