"""Test environment: DDS on localhost only and a ROS_DOMAIN_ID of its own for every test.

Set once here (autouse) so that every rclpy started by a test, in-process or as a subprocess
that inherits os.environ, obeys the network rule and cannot see another test's graph.
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest
from _infra import domain_id

ROOT = Path(__file__).resolve().parents[1]
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# the PyPI Fast DDS has no DDS-Security plugins (docs/security.md): the suite runs, and must pass,
# with security off; a shell that enabled it would make every node fail to start here
if os.environ.get("ROS_SECURITY_ENABLE", "").lower() == "true":
    raise pytest.UsageError("ROS_SECURITY_ENABLE=true: this venv's Fast DDS has no security plugins (docs/security.md)")
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
os.environ.setdefault("MPLBACKEND", "Agg")
# rclpy's log files and the valve driver's fault traces of every node a test starts go to one
# directory per run (the xdist workers inherit the main process's), not the user's ~/.ros/log:
# thousands of files per suite run otherwise
if "PAM_TEST_ROS_LOG_DIR" not in os.environ:
    os.environ["PAM_TEST_ROS_LOG_DIR"] = tempfile.mkdtemp(prefix="pam-test-ros-log-")
os.environ["ROS_LOG_DIR"] = os.environ["PAM_TEST_ROS_LOG_DIR"]


@pytest.fixture(autouse=True)
def ros_domain(request, monkeypatch):
    """A per-test domain id of this worker's range (_infra.domain_id: stable per test name,
    shifted by the pid to avoid clashes between concurrent runs)."""
    domain = domain_id(request.node.nodeid)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return domain


@pytest.fixture
def bin_dir() -> Path:
    """Where the venv's console scripts are."""
    return Path(sys.executable).parent


@pytest.fixture
def bridge():
    """A python-can-remote bridge on 127.0.0.1 (a free port); yields its ws:// URL."""
    from pam_actuator_ros.bus.bridge import start_bridge, stop_bridge
    proc, url = start_bridge()
    yield url
    stop_bridge(proc)


@pytest.fixture
def rig(bridge):
    """The emulated I/O module and encoder on that bridge."""
    from pam_actuator_ros.bus.emulated import EmulatedRig
    r = EmulatedRig(bridge)
    yield r
    r.close()


@pytest.fixture(autouse=True)
def core_stays_pure(request, monkeypatch):
    """A test marked ``core`` (the --fast tier) may start no process and no ROS: both fail here."""
    if request.node.get_closest_marker("core") is None:
        return
    import subprocess

    def no_process(*a, **k):
        raise RuntimeError("a core test starts no process: unmark it or move it out of the fast tier")
    monkeypatch.setattr(subprocess.Popen, "__init__", no_process)
    if "rclpy" not in sys.modules:
        monkeypatch.setitem(sys.modules, "rclpy", None)  # `import rclpy` raises ImportError


def pytest_collection_modifyitems(config, items):
    """Two lanes under pytest-xdist (``--dist loadgroup``, ./scripts/test): every test that runs
    in real time goes to one group, run one after another on one worker, as the suite always ran:
    they assert timing and need the CPU they were written for. A test on simulated time or none
    (``core``, ``simtime``: its result does not depend on the host's load) runs on the other worker
    meanwhile; a ``simtime`` module's tests stay together (one module graph)."""
    for item in items:
        if item.get_closest_marker("core") is not None:
            continue
        group = "simtime" if item.get_closest_marker("simtime") is not None else "realtime"
        item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture(autouse=True)
def simtime_lane_yields(request):
    """A worker that runs a test of the simulated-time lane goes to nice 10 for good (and the
    graphs it starts with it): it takes the CPU the real-time lane leaves, so the tests that assert
    timing run as they would alone. The real-time group is one unit of work on one worker, which
    gets another unit only when two of its tests are left, so it is never slowed by this. (At the
    same priority, a quiet fresh-clone run failed two real-time tests: identify's supply pressure
    10 % off, the velocity test's samples short. Beside CPU hogs at nice 0, though, this lane
    starves: there ``./scripts/test`` runs one lane, having found too little idle CPU.)"""
    groups = {m.args[0] for m in request.node.iter_markers("xdist_group") if m.args}
    if "PYTEST_XDIST_WORKER" in os.environ and "realtime" not in groups and os.nice(0) < 10:
        os.nice(10 - os.nice(0))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Each phase's report on the item (``item.rep_call``): a module's graph fixture looks at it
    to rebuild a graph a failed test left broken (_infra.rebuild_after_failure)."""
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)
