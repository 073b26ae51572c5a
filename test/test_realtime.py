"""Real-time options (thread_priority, lock_memory, cpu_affinity): granted or refused, never fatal,
one warning when refused, reported in the valve driver's diagnostics."""
import os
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


def test_valve_driver_warns_once_and_goes_on(monkeypatch):
    """A refused priority: one warning for the first CAN thread, none for a later one (a bus
    reconnect starts a new receive thread), and the report says refused."""
    from pam_actuator_ros.nodes.valve_driver import ValveDriver
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    log = LogLines()
    fake = types.SimpleNamespace(p={"thread_priority": 50}, rt={}, _rt_thread=None, get_logger=lambda: log)
    ValveDriver._realtime_thread(fake)
    th = threading.Thread(target=ValveDriver._realtime_thread, args=(fake,))
    th.start()
    th.join()
    assert [lvl for lvl, _ in log.lines] == ["WARN"]
    assert "normal priority" in log.lines[0][1]
    assert fake.rt == {"thread_priority": "refused"}


def test_valve_driver_granted_priority_is_reported(monkeypatch):
    from pam_actuator_ros.nodes.valve_driver import ValveDriver
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)
    log = LogLines()
    fake = types.SimpleNamespace(p={"thread_priority": 60}, rt={}, _rt_thread=None, get_logger=lambda: log)
    ValveDriver._realtime_thread(fake)
    assert fake.rt == {"thread_priority": "SCHED_FIFO 60"} and fake._rt_thread == threading.get_ident()
    assert log.lines == [("INFO", "thread_priority: pressure loop thread at SCHED_FIFO 60")]
