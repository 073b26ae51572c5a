"""bringup's watch for processes that run but have left the ROS graph (bringup/hang.py):
which process is hung, when, and when nothing may be concluded (bringup itself sees no node)."""
from __future__ import annotations

import math

import pytest

from pam_actuator_ros.bringup.hang import HangWatch

pytestmark = pytest.mark.core


def _graph(timeout=10.0, start_grace=30.0):
    w = HangWatch(timeout, start_grace)
    w.started("driver", ["/pam/valve_driver"], 0.0)
    w.started("rig", ["/pam/simulated_plant", "/pam/sensor_bridge"], 0.0)
    w.started("controller", ["/pam/position_controller"], 0.0)
    return w


def _report(w, t, names=("/pam/valve_driver", "/pam/simulated_plant", "/pam/position_controller")):
    for n in names:
        w.seen(n, t)


ALL = ("driver", "rig", "controller")


def test_a_process_silent_for_longer_than_the_timeout_is_hung_while_the_others_report():
    w = _graph()
    for t in range(1, 6):
        _report(w, float(t))
    for t in range(6, 17):  # the controller falls silent after t = 5
        _report(w, float(t), ("/pam/valve_driver", "/pam/sensor_bridge"))
    assert w.hung(15.0, ALL) == []  # silent 10 s: not more than the timeout
    assert w.hung(15.5, ALL) == ["controller"]
    assert w.unseen_for("controller", 15.5) == pytest.approx(10.5)


def test_one_node_of_a_composed_process_reporting_keeps_it_alive():
    w = _graph()
    for t in range(1, 30):
        _report(w, float(t), ("/pam/valve_driver", "/pam/sensor_bridge", "/pam/position_controller"))
    assert w.hung(29.5, ALL) == []  # rig heard through its sensor bridge, its plant silent


def test_nothing_is_hung_while_bringup_itself_hears_nothing():
    """Every process silent at once: bringup's own reception may be the one stuck."""
    w = _graph()
    _report(w, 1.0)
    assert w.sees_any(5.0) and not w.sees_any(11.5)
    assert w.hung(40.0, ALL) == []


def test_a_process_not_yet_heard_from_has_the_start_grace():
    w = _graph()
    for t in range(1, 40):
        _report(w, float(t), ("/pam/valve_driver", "/pam/simulated_plant"))  # the controller never reports
    assert w.hung(29.0, ALL) == []
    assert w.hung(31.0, ALL) == ["controller"]


def test_a_restart_gives_a_process_the_start_grace_again_and_dead_ones_are_not_judged():
    w = _graph()
    for t in range(1, 12):
        _report(w, float(t), ("/pam/valve_driver", "/pam/simulated_plant"))
    _report(w, 1.0, ("/pam/position_controller",))
    assert w.hung(11.5, ALL) == ["controller"]
    assert w.hung(11.5, ("driver", "rig")) == []  # not alive (killed): not judged
    w.started("controller", ["/pam/position_controller"], 12.0)  # respawned
    for t in range(12, 40):
        _report(w, float(t), ("/pam/valve_driver", "/pam/simulated_plant"))
    assert w.hung(41.0, ALL) == []
    assert w.hung(42.5, ALL) == ["controller"]


def test_status_names_of_no_watched_process_and_a_zero_timeout_change_nothing():
    w = _graph()
    for t in range(1, 40):
        w.seen("/other/robot/driver", float(t))  # another graph in the domain
    assert not w.sees_any(39.0) and w.hung(39.0, ALL) == []
    off = HangWatch(0.0)
    off.started("driver", ["/pam/valve_driver"], 0.0)
    off.seen("/pam/valve_driver", 1.0)
    assert off.hung(100.0, ["driver"]) == []


def test_a_spare_is_judged_only_once_it_has_been_seen():
    """A spare not yet in the graph (slow at nice 19 beside CPU hogs) is no worse than a cold
    start: never judged before it was seen; after, as any process."""
    w = _graph()
    w.started("spare", ["/pam/valve_driver_spare"], 0.0, grace=math.inf)
    for t in range(1, 100):
        _report(w, float(t))
    assert w.hung(99.0, ALL + ("spare",)) == []
    w.seen("/pam/valve_driver_spare", 99.0)
    for t in range(100, 111):
        _report(w, float(t))
    assert w.hung(109.0, ("spare",)) == [] and w.hung(109.5, ("spare",)) == ["spare"]
