"""A bug in the valve driver's own code is no unsafe valve state and no crash: the pressure loop
raising on a sample closes every valve and says so (ERROR), a failing status report is reported
as such. In-process (test_lifecycle's composed rig on a virtual bus) against the simulated plant."""
from __future__ import annotations

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from test_lifecycle import MANAGED, Rig

from pam_actuator_ros.nodes import valve_driver


@pytest.fixture
def active(tmp_path):
    """test_lifecycle's rig, its managed nodes configured and active."""
    r = Rig(tmp_path)
    try:
        _activate(r)
        yield r
    finally:
        r.close()


def _activate(rig):
    for n in MANAGED:
        assert rig.transition(n, Transition.TRANSITION_CONFIGURE)
        assert rig.transition(n, Transition.TRANSITION_ACTIVATE)
    assert rig.spin(3, lambda: set(rig.plant.rig.states.values()) == {"OPERATIONAL"}), rig.plant.rig.states


def _filling(rig) -> bool:
    """A command well above the plant's pressures, sent: whether an inlet is open."""
    rig.command(450e3)
    return rig.plant.rig.outputs & 0x5 != 0


def _closed(rig) -> bool:
    rig.command(450e3)
    return rig.plant.rig.outputs == 0


def test_a_pressure_loop_that_raises_closes_every_valve_and_reports_it(active):
    rig = active
    assert rig.spin(3, lambda: _filling(rig)), f"no inlet opened: 0x{rig.plant.rig.outputs:02X}"
    loop_update = rig.driver.loop.update

    def broken(*args, **kw):
        raise TypeError("a bug in the loop")
    rig.driver.loop.update = broken
    assert rig.spin(1, lambda: _closed(rig)), \
        f"valves left as the last decision set them: 0x{rig.plant.rig.outputs:02X}"
    for _ in range(20):  # commands keep coming, every sample fails: nothing opens
        assert _closed(rig)
        rig.spin(0.02)
    level, message, values = rig.driver.diagnostics()
    assert level == DiagnosticStatus.ERROR and "pressure loop failed (TypeError: a bug in the loop)" in message, message
    assert rig.driver.counters["loop_errors"] > 5
    rig.driver.loop.update = loop_update  # mended: the loop, started afresh, regulates again
    assert rig.spin(3, lambda: _filling(rig)), "the loop did not come back"
    rig.driver.loop_error = (rig.driver.loop_error[0] - valve_driver.LOOP_ERROR_LOG_S, rig.driver.loop_error[1])
    assert "pressure loop failed" not in rig.driver.diagnostics()[1]


def test_a_status_report_that_raises_is_an_error_status_not_an_exit(active):
    rig = active

    def broken():
        raise TypeError("a bug in a report")
    rig.driver.diagnostics = broken
    seen = []
    rig.probe.create_subscription(DiagnosticArray, "/diagnostics", lambda m: seen.extend(
        (s.level, s.message) for s in m.status if s.name == "/pam/valve_driver"), 10)
    assert rig.spin(3, lambda: any("diagnostics failed: TypeError: a bug in a report" in m for _, m in seen)), seen
    assert all(level == DiagnosticStatus.ERROR for level, m in seen if "diagnostics failed" in m)
    assert rig.spin(1, lambda: _filling(rig)), "the driver stopped regulating"
