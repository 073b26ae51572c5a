"""Real-time options (thread_priority, lock_memory, cpu_affinity): granted or refused, never fatal,
one warning when refused, reported in the valve driver's diagnostics."""
import os
import subprocess
import sys
import threading
import types

import pytest
from _infra import LogLines

from pam_actuator_ros import realtime


def _refuse(*args):
    raise PermissionError(1, "Operation not permitted")


def test_thread_priority_off_at_zero(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: pytest.fail("must not be called"))
    assert realtime.set_thread_priority(0) == (False, "off")


def test_thread_priority_refused_says_how_to_grant_it(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    ok, text = realtime.set_thread_priority(50)
    assert not ok and "refused" in text and "rtprio" in text


def test_thread_priority_applies_to_the_calling_thread(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, policy, param: calls.append((pid, policy,
                                                                                           param.sched_priority)))
    assert realtime.set_thread_priority(50) == (True, "SCHED_FIFO 50")
    assert calls == [(0, os.SCHED_FIFO, 50)]  # 0: the calling thread, not the process


def test_cpu_affinity_binds_every_thread(monkeypatch):
    seen = []
    monkeypatch.setattr(os, "sched_setaffinity", lambda tid, cpus: seen.append((tid, list(cpus))))
    ev = threading.Event()
    th = threading.Thread(target=ev.wait)
    th.start()
    try:
        assert realtime.set_cpu_affinity([1, 0, 1]) == (True, "CPUs [0, 1]")
        tids = {tid for tid, _ in seen}
        assert th.native_id in tids and threading.get_native_id() in tids
        assert all(c == [0, 1] for _, c in seen)
    finally:
        ev.set()
        th.join()
    assert realtime.set_cpu_affinity([]) == (False, "off")


def test_cpu_affinity_refused(monkeypatch):
    monkeypatch.setattr(os, "sched_setaffinity", _refuse)
    ok, text = realtime.set_cpu_affinity([0])
    assert not ok and "refused" in text


def test_lock_memory_refused(monkeypatch):
    class Libc:
        def mlockall(self, flags):
            assert flags == realtime.MCL_CURRENT | realtime.MCL_FUTURE
            return -1
    monkeypatch.setattr(realtime.ctypes, "CDLL", lambda *a, **k: Libc())
    monkeypatch.setattr(realtime.ctypes, "get_errno", lambda: 1)
    ok, text = realtime.lock_memory()
    assert not ok and "memlock" in text


def test_process_priority_applies_to_every_thread(monkeypatch):
    """Every thread, not only the loop's: one at normal priority holding the GIL holds the loop back."""
    seen = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda tid, policy, param: seen.append((tid, policy,
                                                                                          param.sched_priority)))
    ev = threading.Event()
    th = threading.Thread(target=ev.wait)
    th.start()
    try:
        assert realtime.set_process_priority(50) == (True, "SCHED_FIFO 50, every thread")
        assert {th.native_id, threading.get_native_id()} <= {tid for tid, _, _ in seen}
        assert all(policy == os.SCHED_FIFO and prio == 50 for _, policy, prio in seen)
    finally:
        ev.set()
        th.join()
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    ok, text = realtime.set_process_priority(50)
    assert not ok and "refused" in text and "rtprio" in text
    assert realtime.set_process_priority(0) == (False, "off")


def test_process_priority_is_inherited_by_threads_started_later():
    """The CAN receive thread starts after the driver set its priority (and again at a reconnect):
    it must run at it too. Real scheduling, in a child process; where this host refuses SCHED_FIFO
    the child reports the refusal instead."""
    code = ("import os, threading; from pam_actuator_ros import realtime\n"
            "ok, text = realtime.set_process_priority(7)\n"
            "got = []; th = threading.Thread(target=lambda: got.append(os.sched_getscheduler(0)\n"
            "    == os.SCHED_FIFO and os.sched_getparam(0).sched_priority)); th.start(); th.join()\n"
            "print(ok, got[0], text)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30, check=True)
    ok, got, text = out.stdout.split(" ", 2)
    if ok == "True":
        assert got == "7", out.stdout
    else:
        assert "refused" in text and got == "False", out.stdout


def _fake_node(log):
    return types.SimpleNamespace(p={"lock_memory": False, "cpu_affinity": []}, rt={}, get_logger=lambda: log)


def test_a_node_refused_its_priority_warns_once_and_goes_on(monkeypatch):
    """A refused priority: one warning that says how to grant it; the report says refused."""
    from pam_actuator_ros.nodes._runtime import PamNode
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    log = LogLines()
    fake = _fake_node(log)
    PamNode._apply_priority(fake, 50)
    assert [lvl for lvl, _ in log.lines] == ["WARN"]
    assert "normal priority" in log.lines[0][1] and "rtprio" in log.lines[0][1]
    assert fake.rt == {"thread_priority": "refused"}


def test_a_node_granted_its_priority_reports_it(monkeypatch):
    from pam_actuator_ros.nodes._runtime import PamNode
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)
    log = LogLines()
    fake = _fake_node(log)
    PamNode._apply_priority(fake, 60)
    assert fake.rt == {"thread_priority": "SCHED_FIFO 60, every thread"}
    assert log.lines == [("INFO", "thread_priority: SCHED_FIFO 60, every thread")]
    log.lines.clear()
    fake = _fake_node(log)
    PamNode._apply_priority(fake, 0)
    assert log.lines == [] and fake.rt == {"thread_priority": "off"}  # 0: off, nothing to say


@pytest.mark.parametrize("node", ["valve_driver", "sensor_bridge", "position_controller", "simulated_plant"])
def test_the_control_path_nodes_have_a_priority_and_the_set_point_nodes_not(node):
    """The loops (and the plant standing in for physics) at SCHED_FIFO 50 by default, as
    ros2_control's controller_manager; feedforward and stiffness_manager only pass set-points on."""
    import importlib

    from pam_actuator_ros.nodes._runtime import parameter_names
    from pam_actuator_ros.nodes.registry import NODES
    mod, cls = NODES[node].split(":")
    assert {p.name: p for p in getattr(importlib.import_module(mod), cls).PARAMS}["thread_priority"].default == 50
    assert "thread_priority" not in parameter_names("feedforward") | parameter_names("stiffness_manager")
