"""`pam-actuator bringup` as a user runs it: a subprocess, stopped by SIGINT/SIGTERM or --duration.

What is proven: every node (and the CAN bridge) starts, measured and ground-truth joint states
flow, on a signal the valve driver exits before any other node and the last valve state is 0,
no child process survives, exit code 0; --composed hosts the three hardware-facing nodes in one
process; --actuators 2 runs two namespaces on one bus with distinct node-IDs seen on the wire;
--hardware without can0 logs one clear error line and stops cleanly.
"""
from __future__ import annotations

import argparse
import math
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from _infra import ready  # noqa: E402
from test_bus_emulated import wait_for
from test_valve_driver import RosProbe

from pam_actuator_ros.cli import bringup as bringup_cli
from pam_actuator_ros.cli import demo as demo_cli
from pam_actuator_ros.nodes import registry
from pam_actuator_ros.nodes.registry import SPARE_ENV
from pam_actuator_ros.paths import config_file

NODES = tuple(registry.NODES) + tuple(registry.COMPOSED)  # every graph process's console script
#: the processes that host a valve driver
DRIVER_HOSTS = registry.hosts("valve_driver")


def role(proc: psutil.Process) -> str | None:
    """Which graph process this is: a node's console-script name, 'bridge', or None."""
    try:
        cmd = proc.cmdline()
    except psutil.Error:
        return None
    for part in cmd[:2]:
        if Path(part).name in NODES:
            return Path(part).name
    return "bridge" if "can_remote" in " ".join(cmd) else None


def _gone(proc: psutil.Process) -> bool:
    """Exited (or a zombie); a process that vanishes between the two questions counts as gone
    (psutil.NoSuchProcess: seen beside two CPU hogs in a fresh-clone run)."""
    try:
        return not proc.is_running() or proc.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


class Bringup:
    """`pam-actuator bringup ...` in a subprocess, its stdout in a file."""

    def __init__(self, tmp_path: Path, *args: str):
        self.log_dir = tmp_path / "logs"
        self.out_file = tmp_path / "bringup.out"
        self.t_start = time.monotonic()
        self.proc = subprocess.Popen([str(Path(sys.executable).parent / "pam-actuator"), "bringup", *args,
                                      "--log-dir", str(self.log_dir)],
                                     stdout=open(self.out_file, "w"), stderr=subprocess.STDOUT)
        self.children: list[psutil.Process] = []

    def output(self) -> str:
        return self.out_file.read_text()

    def bridge_url(self) -> str:
        assert wait_for(lambda: "CAN bridge" in self.output(), 20), self.output()
        return re.search(r"(ws://127\.0\.0\.1:\d+/)", self.output()).group(1)

    def snapshot(self, n_expected: int) -> dict[str, list[psutil.Process]]:
        """The graph's child processes by role (waits until ``n_expected`` of them exist)."""
        parent = psutil.Process(self.proc.pid)

        def ready():
            self.children = [c for c in parent.children(recursive=True) if role(c)]
            return len(self.children) >= n_expected
        assert wait_for(ready, 20), (self.children, self.output())
        by_role: dict[str, list[psutil.Process]] = {}
        for c in self.children:
            by_role.setdefault(role(c), []).append(c)
        return by_role

    def stop(self, sig=signal.SIGINT, timeout=60.0) -> tuple[int, dict[int, float]]:
        """Send ``sig``; returns the exit code and, per child pid, when it was seen gone."""
        t0 = time.monotonic()
        self.stopped_at = time.time()  # (the nodes' log stamps are on this clock)
        if sig is not None:
            self.proc.send_signal(sig)
        gone_at: dict[int, float] = {}
        while time.monotonic() - t0 < timeout:
            for c in self.children:
                if c.pid not in gone_at and _gone(c):
                    gone_at[c.pid] = time.monotonic() - t0
            if self.proc.poll() is not None and len(gone_at) == len(self.children):
                break
            time.sleep(0.005)
        rc = self.proc.wait(timeout=5)
        self.shutdown_s = time.monotonic() - t0
        return rc, gone_at

    def assert_no_orphans(self):
        alive = [c for c in self.children if not _gone(c)]
        for c in alive:  # leave nothing behind even when the test fails
            c.kill()
        assert not alive, f"orphaned processes: {[(c.pid, role(c)) for c in alive]}"

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for c in self.children:
            if c.is_running():
                c.kill()


@pytest.fixture
def bringup(tmp_path):
    made = []

    def start(*args):
        b = Bringup(tmp_path, *args)
        made.append(b)
        return b
    yield start
    for b in made:
        b.kill()


def drive_and_wait_for_data(ns: str, n: int = 20, timeout: float = 40.0):
    """A probe in namespace ``ns`` that publishes a target angle (so valves switch) and collects topics.

    The target steps between ±0.3 rad every second: a hold needs no switching once the pressures are
    there, and with one constant target the arm could reach it before sim/valve_outputs had matched
    (a fresh clone failed "the valves never switched": the first sample was already at 0.3 rad)."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, UInt8
    probe = RosProbe(ns=ns)
    topics = {"js": probe.subscribe(JointState, "joint_states"),
              "truth": probe.subscribe(JointState, "sim/joint_states"),
              "outputs": probe.subscribe(UInt8, "sim/valve_outputs"),
              "state": probe.subscribe(UInt8, "valves/state")}
    target = probe.node.create_publisher(Float64, "target_angle", 10)
    probe.node.create_timer(0.02, lambda: target.publish(Float64(data=0.3 if int(time.monotonic()) % 2 else -0.3)))
    # every topic the tests assert on must have matched: DDS matches each publisher on its own, and
    # waiting for two of the four let a late valves/state match leave that list empty (a CI failure)
    ok = wait_for(lambda: len(topics["js"]) > n and len(topics["truth"]) > n and topics["outputs"]
                  and topics["state"], timeout)
    return probe, topics, ok


def assert_valves_first(by_role, gone_at):
    vd = [p.pid for r in DRIVER_HOSTS for p in by_role.get(r, [])]
    assert vd
    others = [gone_at[p.pid] for r, ps in by_role.items() if r not in DRIVER_HOSTS + ("bridge",) for p in ps]
    assert max(gone_at[p] for p in vd) <= min(others, default=math.inf), (gone_at, by_role)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_sim_graph_runs_and_stops_cleanly(bringup, sig):
    b = bringup("--sim")
    by_role = b.snapshot(7)
    assert sorted(by_role) == sorted(["bridge"] + list(registry.NODES)), by_role
    assert all(len(v) == 1 for v in by_role.values())
    probe, topics, ok = drive_and_wait_for_data("/pam")
    try:
        ready(ok, f"no data: {len(topics['js'])} joint_states, {len(topics['truth'])} truth; {b.output()}")
        startup = time.monotonic() - b.t_start
        assert wait_for(lambda: any(m.data != 0 for m in topics["outputs"]), 20), "the valves never switched"
        rc, gone_at = b.stop(sig)
        time.sleep(0.3)  # the last messages reach the probe
    finally:
        probe.close()
    print(f"\n[bringup --sim] startup to data {startup:.1f} s, shutdown ({signal.Signals(sig).name}) "
          f"{b.shutdown_s:.1f} s")
    assert rc == 0, b.output()
    assert_valves_first(by_role, gone_at)
    assert topics["state"] and topics["state"][-1].data == 0
    assert topics["outputs"][-1].data == 0
    b.assert_no_orphans()
    out = b.output()
    aborted = "".join(f.read_text() for f in b.log_dir.glob("*.log") if "Fatal Python error" in f.read_text())
    assert "stopping: valves closed first" in out and "non-zero exit codes" not in out, out + aborted
    for f in b.log_dir.glob("*.log"):
        assert "Traceback" not in f.read_text(), f.read_text()
    assert_managed_and_stopped_without_error(b, {n: f"pam_{n}.log" for n in ("valve_driver", "sensor_bridge")})


def assert_managed_and_stopped_without_error(b, logs: dict[str, str]):
    """bringup drove the managed nodes (configure, activate; at stop deactivate, then the shutdown
    transition), and no node logged an ERROR after the stop was requested. ``logs``: node -> its
    log file's name."""
    assert "valve_driver, sensor_bridge configured and active (lifecycle)" in b.output(), b.output()
    for node in ("valve_driver", "sensor_bridge"):
        text = (b.log_dir / logs[node]).read_text()
        said = [m for m in re.findall(rf"\[pam\.{node}\]: (configured \(inactive\)|active|inactive|finalized)$",
                                      text, re.M)]
        assert said == ["configured (inactive)", "active", "inactive", "finalized"], (node, said)
    for f in b.log_dir.glob("*.log"):
        late = [line for line in f.read_text().splitlines() if line.startswith("[ERROR]")
                and float(line.split("[")[2].rstrip("] ")) >= b.stopped_at]
        assert not late, f"{f.name} logged an ERROR at a normal stop: {late}"


@pytest.mark.parametrize("what, process, processes", [
    ("rig", "composed_rig", ["composed_rig", "feedforward", "position_controller", "stiffness_manager"]),
    ("arm", "composed_arm", ["composed_arm"])], ids=["rig", "arm"])
def test_composed_hosts_its_nodes_in_one_process(bringup, what, process, processes):
    """--composed (rig): the plant, valve driver and sensor bridge in composed_rig, the control
    nodes in their own processes; --composed arm: all six nodes in composed_arm. Each node is in
    the graph under its own name, the arm is under control, and a stop closes the valves first."""
    b = bringup("--sim", "--composed", what)
    by_role = b.snapshot(len(processes))
    assert sorted(by_role) == processes, by_role
    assert len(by_role[process]) == 1
    probe, topics, ok = drive_and_wait_for_data("/pam")
    try:
        ready(ok, b.output())
        # node names come with DDS discovery's participant info, which can trail the topics' data
        # (a fresh-clone run at 12 % steal listed none of the composed process's three while its data flowed)
        names = lambda: {n for n, ns in probe.node.get_node_names_and_namespaces() if ns == "/pam"}  # noqa: E731
        assert wait_for(lambda: set(registry.COMPOSED[process]) <= names(), 15), names()
        # the hosted nodes live in the one composed process: no other process hosts them
        assert len([c for c in psutil.Process(b.proc.pid).children(recursive=True) if role(c)]) == len(processes)
        # under control: the arm follows the ±0.3 rad square wave (a valve driver without commands,
        # or a controller that is not running, leaves it where it is)
        assert wait_for(lambda: any(abs(m.position[0] - 0.3) < 0.03 for m in topics["truth"][-50:]), 15)
        assert wait_for(lambda: any(abs(m.position[0] + 0.3) < 0.03 for m in topics["truth"][-50:]), 15)
        cpu = psutil.Process(by_role[process][0].pid).cpu_percent(interval=1.0)
        rc, gone_at = b.stop(signal.SIGTERM)
        time.sleep(0.3)
    finally:
        probe.close()
    print(f"\n[bringup --composed {what}] {process} CPU {cpu:.0f} % of a core, shutdown {b.shutdown_s:.1f} s")
    assert rc == 0, b.output()
    assert_valves_first(by_role, gone_at)
    assert topics["state"] and topics["state"][-1].data == 0
    b.assert_no_orphans()
    assert_managed_and_stopped_without_error(b, {n: f"pam_{process}.log" for n in ("valve_driver", "sensor_bridge")})


def get_params(probe, node: str, names: list[str]) -> list[int]:
    from rcl_interfaces.srv import GetParameters
    cli = probe.node.create_client(GetParameters, f"{node}/get_parameters")
    assert cli.wait_for_service(timeout_sec=15), node
    fut = cli.call_async(GetParameters.Request(names=names))
    assert wait_for(fut.done, 10)
    return [v.integer_value for v in fut.result().values]


def test_two_actuators_share_one_bus_with_distinct_node_ids(bringup):
    import can
    b = bringup("--sim", "--actuators", "2")
    url = b.bridge_url()
    b.snapshot(13)
    p1, t1, ok1 = drive_and_wait_for_data("/pam/arm_1", n=5, timeout=50)
    p2, t2, ok2 = drive_and_wait_for_data("/pam/arm_2", n=5, timeout=50)
    try:
        assert ok1 and ok2, (len(t1["js"]), len(t2["js"]), b.output())
        names = ["can.io_node_id", "can.encoder_node_id", "can.master_node_id"]
        assert get_params(p2, "/pam/arm_2/valve_driver", names) == [0x11, 0x21, 0x02]
        assert get_params(p2, "/pam/arm_2/simulated_plant", names) == [0x11, 0x21, 0x02]
        assert get_params(p1, "/pam/arm_1/valve_driver", names) == [0x10, 0x20, 0x01]
        # on the wire: both I/O modules' and encoders' heartbeats, both masters' heartbeats, and
        # RPDO1 (valve outputs) to each I/O module
        seen = set()
        with can.Bus(interface="remote", channel=url) as bus:
            t_end = time.monotonic() + 2.0
            while time.monotonic() < t_end:
                m = bus.recv(0.1)
                if m is not None:
                    seen.add(m.arbitration_id)
        want = {0x710, 0x711, 0x720, 0x721, 0x701, 0x702, 0x210, 0x211}
        assert want <= seen, sorted(hex(i) for i in want - seen)
    finally:
        p1.close()
        p2.close()
    rc, gone_at = b.stop(signal.SIGINT, timeout=90)
    assert rc == 0, b.output()
    b.assert_no_orphans()


def _is_spare(proc: psutil.Process) -> bool:
    """Started as a spare (its environment at start: a spare that took over is the node now)."""
    return SPARE_ENV in proc.environ()


def _nice(proc: psutil.Process) -> tuple[int, int | None]:
    """(its nice value, its autogroup's; None without autogroups)."""
    group = Path(f"/proc/{proc.pid}/autogroup")
    return proc.nice(), int(group.read_text().split()[-1]) if group.exists() else None


def test_a_niced_node_is_niced_in_its_own_autogroup_too():
    """A node runs in a session of its own, hence (autogroups on) in a CPU group of its own,
    where its own nice value weighs nothing: child_setup sets the group's too."""
    from pam_actuator_ros.bringup.graph import child_setup
    p = subprocess.Popen(["sleep", "5"], start_new_session=True, preexec_fn=child_setup(7))
    try:
        proc = psutil.Process(p.pid)
        assert wait_for(lambda: proc.nice() == 7, 5)
        assert _nice(proc)[1] in (7, None)
    finally:
        p.kill()
        p.wait()


def test_respawn_starts_a_killed_node_again(bringup):
    """--respawn: each process gets a spare; kill -9 of feedforward is logged, its spare becomes
    the node (with its parameters) and a new spare follows; the graph runs on; a spare that dies is
    said and not replaced; a normal stop still ends everything, spares too, with exit 0. Without
    --respawn the same kill stops the whole graph (exit 1, the node named). Where the priority can
    be given back (CAP_SYS_NICE or RLIMIT_NICE), spares wait at nice 19 and the one that takes
    over runs at its node's."""
    from pam_actuator_ros.bringup.graph import SPARE_NICE
    from pam_actuator_ros.realtime import may_lower_nice_to
    b = bringup("--sim", "--composed", "--respawn", "--respawn-delay", "0.3")
    b.snapshot(4)
    probe, topics, ok = drive_and_wait_for_data("/pam")
    try:
        ready(ok, b.output())
        by_role = b.snapshot(8)  # the four processes and their spares
        assert all(sorted(map(_is_spare, ps)) == [False, True] for ps in by_role.values()), by_role
        old, spare = sorted(by_role["feedforward"], key=_is_spare)
        lowly = may_lower_nice_to(0)
        if lowly:
            assert _nice(spare) in ((SPARE_NICE, SPARE_NICE), (SPARE_NICE, None)), _nice(spare)
        old.kill()
        assert wait_for(lambda: "node feedforward started again" in b.output(), 15), b.output()
        assert "node feedforward exited with code -9" in b.output()
        assert spare.is_running() and not _gone(spare)
        if lowly:
            assert _nice(spare) in ((0, 0), (0, None)), _nice(spare)
        assert wait_for(lambda: len(b.snapshot(8)["feedforward"]) == 2, 15)  # the next spare
        assert spare.pid in [p.pid for p in b.children]
        n = len(topics["js"])
        assert wait_for(lambda: len(topics["js"]) > n + 50, 10)  # the graph runs on
        from diagnostic_msgs.msg import DiagnosticArray  # the new feedforward reports
        seen = []
        probe.node.create_subscription(DiagnosticArray, "/diagnostics",
                                       lambda m: seen.extend(st.name for st in m.status), 10)
        assert wait_for(lambda: "/pam/feedforward" in seen, 10)
        next_spare = next(p for p in b.children if role(p) == "feedforward" and p.pid != spare.pid)
        next_spare.kill()  # a spare that dies is not replaced: the node would respawn as a new process
        assert wait_for(lambda: "the spare of feedforward exited with code -9" in b.output(), 10), b.output()
        time.sleep(3.0)  # longer than a spare's start after the last take-over
        assert [p.pid for p in b.snapshot(7)["feedforward"]] == [spare.pid]
        rc, _ = b.stop(signal.SIGINT)
    finally:
        probe.close()
    assert rc == 0, b.output()
    b.assert_no_orphans()


def _run_cli(cmd, timeout=45.0) -> subprocess.CompletedProcess:
    """Run a short CLI command; one still running after ``timeout`` fails the test with where its
    threads were (SIGABRT, faulthandler). `command --payload 30` once printed all its lines and did
    not exit within 60 s (a fresh-clone CI run, 2026-12-24); 190 runs here since, 150 of them beside
    two CPU hogs, ended in 1-12 s."""
    import os
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONFAULTHANDLER": "1"})
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGABRT)
        out, err = p.communicate(timeout=15)
        pytest.fail(f"{cmd[1:]} still running {timeout:g} s after it started; stdout:\n{out}\n"
                    f"its threads on SIGABRT:\n{err}", pytrace=False)
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


def test_command_sets_targets_and_parameters_without_the_ros2_cli(bringup):
    """`pam-actuator command` against a running graph: the arm goes to the commanded angle; method
    and payload are set on their nodes; an out-of-range payload is refused with the node's reason
    (exit 1); --watch prints the measured state."""
    from sensor_msgs.msg import JointState
    b = bringup("--sim", "--composed")
    b.snapshot(4)
    probe = RosProbe(ns="/pam")
    truth = probe.subscribe(JointState, "sim/joint_states")
    cmd = [str(Path(sys.executable).parent / "pam-actuator"), "command"]
    try:
        ready(wait_for(lambda: len(truth) > 20, 40), b.output())
        r = _run_cli(cmd + ["--angle", "12", "--stiffness", "22", "--method", "antagonistic", "--payload", "0.2"])
        assert r.returncode == 0, r.stdout + r.stderr
        assert "stiffness_manager: method = antagonistic" in r.stdout
        assert "position_controller: payload_kg = 0.2" in r.stdout and "target_angle 12° published" in r.stdout
        assert wait_for(lambda: abs(math.degrees(truth[-1].position[0]) - 12.0) < 1.0, 10), truth[-1].position
        r = _run_cli(cmd + ["--payload", "30"])
        assert r.returncode == 1 and "feedforward: payload_kg refused" in r.stdout, r.stdout + r.stderr
        w = subprocess.Popen(cmd + ["--watch"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            # 2 lines per second; the first ones come before DDS has matched its subscriptions (more
            # than 2.5 s in a fresh-clone run; beside two CPU hogs valves/state matched a line before
            # joint_states): read until one has both (at most 15 s)
            lines = []
            while len(lines) < 30 and not any("valves 0x" in ln and "°" in ln for ln in lines):
                lines.append(w.stdout.readline())
            assert all(ln.startswith("angle ") for ln in lines), lines
            assert any("valves 0x" in ln and "°" in ln for ln in lines), lines
        finally:
            w.send_signal(signal.SIGINT)
            _, err = w.communicate(timeout=10)
        # Ctrl-C ends the watch quietly (it printed rclpy's ExternalShutdownException before)
        assert w.returncode == 0 and "Traceback" not in err, err
        rc, _ = b.stop(signal.SIGINT)
    finally:
        probe.close()
    assert rc == 0, b.output()


def test_respawn_configures_a_killed_valve_driver_again(bringup):
    """A managed node that respawns is configured and activated again by bringup's lifecycle
    manager. The killed process's change_state service stays matched for the length of its
    participant's lease, and a configure sent then was lost: bringup waited 30 s and stopped the
    graph ("'configure' not answered"). It now waits for an answer to get_state first."""
    b = bringup("--sim", "--respawn")
    b.snapshot(7)
    assert wait_for(lambda: "configured and active (lifecycle)" in b.output(), 40), b.output()
    old = next(p for p in b.snapshot(7)["valve_driver"] if not _is_spare(p))
    old.kill()
    assert wait_for(lambda: "node valve_driver started again" in b.output(), 15), b.output()
    assert wait_for(lambda: "/pam: valve_driver configured and active (lifecycle)" in b.output(), 20), b.output()
    assert "error" not in b.output(), b.output()
    rc, _ = b.stop(signal.SIGINT)
    assert rc == 0, b.output()
    b.assert_no_orphans()


def test_respawn_restarts_a_node_that_runs_but_left_the_graph(bringup):
    """A process alive but gone for the graph (a deadlocked Fast DDS participant no longer
    announces itself, its peers drop it when its lease ends; SIGSTOP stands in for it here): with
    --respawn, once none of its nodes has been in bringup's view of the graph for --hang-timeout
    s, bringup writes its threads' stacks to its log, kills it and its spare takes over; the new
    node reports. Without --respawn the absence is reported once and the process left as it is."""
    b = bringup("--sim", "--composed", "--respawn", "--hang-timeout", "3")
    b.snapshot(8)
    assert wait_for(lambda: "configured and active (lifecycle)" in b.output(), 40), b.output()
    old, spare = sorted(b.snapshot(8)["feedforward"], key=_is_spare)
    old.suspend()
    assert wait_for(lambda: "node feedforward runs but left the ROS graph" in b.output(), 20), b.output()
    assert wait_for(lambda: "node feedforward started again" in b.output(), 20), b.output()
    assert "node feedforward exited with code -9" in b.output()
    assert wait_for(lambda: _gone(old), 5)
    log = (b.log_dir / "pam_feedforward.log").read_text()
    assert "which had left the ROS graph (gdb)" in log or not shutil.which("gdb")
    probe = RosProbe(ns="/pam")
    try:
        from diagnostic_msgs.msg import DiagnosticArray
        seen = []
        probe.node.create_subscription(DiagnosticArray, "/diagnostics",
                                       lambda m: seen.extend(st.name for st in m.status), 10)
        assert wait_for(lambda: "/pam/feedforward" in seen, 15)  # the spare, now the node, reports
        assert spare.is_running() and not _gone(spare)
        # a spare is watched by its placeholder node, /pam/<process>_spare: each one is in the graph
        def spares_seen():
            return {f"{ns.rstrip('/')}/{n}" for n, ns in probe.node.get_node_names_and_namespaces()}
        assert wait_for(lambda: {f"/pam/{r}_spare" for r in ("composed_rig", "stiffness_manager", "position_controller",
                                                            "feedforward")} <= spares_seen(), 15), spares_seen()
        stopped_spare = next(p for p in b.snapshot(8)["stiffness_manager"] if _is_spare(p))
        stopped_spare.suspend()  # a hung spare would take over into a participant no one hears: replaced
        assert wait_for(lambda: "the spare of stiffness_manager left the ROS graph" in b.output(), 20), b.output()
        assert wait_for(lambda: _gone(stopped_spare), 5)
        assert wait_for(lambda: len(b.snapshot(7)["stiffness_manager"]) == 2, 15)  # the next spare
    finally:
        probe.close()
    assert b.output().count("runs but left the ROS graph") == 1, b.output()  # the others stayed
    assert b.output().count("left the ROS graph") == 2, b.output()
    rc, _ = b.stop(signal.SIGINT)
    assert rc == 0, b.output()
    b.assert_no_orphans()

    quiet = bringup("--sim", "--composed", "--hang-timeout", "3")
    by_role = quiet.snapshot(4)
    assert wait_for(lambda: "configured and active (lifecycle)" in quiet.output(), 40), quiet.output()
    stopped = by_role["stiffness_manager"][0]
    stopped.suspend()
    assert wait_for(lambda: "node stiffness_manager runs but left the ROS graph" in quiet.output(), 20), quiet.output()
    time.sleep(4.0)  # longer than the timeout again: still once, and not killed
    assert quiet.output().count("runs but left the ROS graph") == 1, quiet.output()
    assert "hung?" in quiet.output() and not _gone(stopped)
    stopped.resume()
    rc, _ = quiet.stop(signal.SIGINT)
    assert rc == 0, quiet.output()
    quiet.assert_no_orphans()


def test_without_respawn_a_killed_node_stops_the_graph(bringup):
    b = bringup("--sim", "--composed")
    by_role = b.snapshot(4)
    by_role["feedforward"][0].kill()
    rc, _ = b.stop(None, timeout=30)
    assert rc == 1 and "node feedforward exited with code -9" in b.output(), b.output()
    b.assert_no_orphans()


def test_duration_ends_the_graph_with_exit_0(bringup):
    b = bringup("--hardware", "--duration", "2")
    b.snapshot(5)
    rc, _ = b.stop(None)  # no signal: --duration ends it
    assert rc == 0, b.output()
    assert "stopping: valves closed first" in b.output()
    b.assert_no_orphans()


def test_hardware_without_can0_reports_once_and_stops_cleanly(bringup):
    b = bringup("--hardware")
    by_role = b.snapshot(5)
    assert "simulated_plant" not in by_role and "bridge" not in by_role, by_role
    vd_log = b.log_dir / "pam_valve_driver.log"
    assert wait_for(lambda: vd_log.exists() and "cannot open CAN bus" in vd_log.read_text(), 20)
    probe = RosProbe()
    try:
        assert wait_for(lambda: "/pam/valve_driver" in probe.diag, 15)
        time.sleep(3.0)  # several retries (0.5, 1, 2 s back-off) in this time
        level, message, values = probe.diag["/pam/valve_driver"]
    finally:
        probe.close()
    assert level == 2 and "CAN bus not open" in message, (level, message)
    assert by_role["valve_driver"][0].is_running()  # still retrying, not exited
    rc, gone_at = b.stop(signal.SIGINT)
    assert rc == 0, b.output()
    assert_valves_first(by_role, gone_at)
    b.assert_no_orphans()
    errors = [ln for ln in vd_log.read_text().splitlines() if "ERROR" in ln]
    assert len(errors) == 1, errors
    assert "can0" in errors[0] and "ip link" in errors[0], errors[0]


# (here, not in the pure tier: building a graph checks the params file against the nodes' tables,
# which live in the node modules and import rclpy)
def test_plant_file_resolves_by_name_and_reaches_the_plant_in_every_layout(tmp_path):
    plant = bringup_cli.plant_file_arg("plants/plant_fast_valves.yaml")
    assert plant.is_absolute() and plant == config_file("plants/plant_fast_valves.yaml").resolve()
    sim = config_file("sim.yaml")
    for composed, first in ((None, "simulated_plant"), ("rig", "composed_rig"), ("arm", "composed_arm")):
        args = argparse.Namespace(sim=True, composed=composed, actuators=2, log_dir=str(tmp_path))
        graphs = bringup_cli.graphs_for(args, sim, plant)
        for g in graphs:
            assert g.nodes[0] == first
            assert g.overlay_doc()["/**/simulated_plant"]["ros__parameters"]["plant_file"] == str(plant)
        # arm 2 keeps its own node-IDs next to the plant file
        assert graphs[1].overlay_doc()["/**/simulated_plant"]["ros__parameters"]["can.io_node_id"] == 0x11
    for config in ("composed", "composed_arm", "processes"):
        args = argparse.Namespace(namespace="/pam", out=str(tmp_path), config=config)
        g = demo_cli.make_graph(args, sim, plant)
        assert g.overlay_doc()["/**/simulated_plant"]["ros__parameters"] == {"plant_file": str(plant)}
        assert "/**/simulated_plant" not in demo_cli.make_graph(args, sim, None).overlay_doc()


def test_each_composed_process_gets_a_cpu_unless_the_params_bind_the_driver(tmp_path, monkeypatch):
    """bringup and the demo bind arm K's composed process (either layout) to a CPU of its own, the
    last one first, in turn (the valve driver's cpu_affinity). The processes layout, or a params
    file that sets cpu_affinity itself: left unbound."""
    import os
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    sim = config_file("sim.yaml")
    own = tmp_path / "own.yaml"
    own.write_text("/**/valve_driver:\n  ros__parameters:\n    cpu_affinity: [0]\n")

    def bound(composed, actuators, overlay=()):
        args = argparse.Namespace(sim=True, composed=composed, actuators=actuators, log_dir=str(tmp_path),
                                  overlay=list(overlay))
        graphs = bringup_cli.graphs_for(args, sim)
        if composed:
            bringup_cli.connect_bus(graphs, sim, True)
        return [g.overlay.get("cpu_affinity") for g in graphs]
    assert bound("arm", 3) == [[1], [0], [1]]
    assert bound("rig", 2) == [[1], [0]] and bound("arm", 1) == [[1]]
    assert bound(None, 2) == [None, None]
    assert bound("arm", 2, [str(own)]) == [None, None]  # the user's binding, from their file, stays

    def demo(config, overlay=()):
        args = argparse.Namespace(namespace="/pam", out=str(tmp_path), config=config, overlay=list(overlay))
        return demo_cli.make_graph(args, sim, None).overlay.get("cpu_affinity")
    assert demo("composed") == [1] and demo("composed_arm") == [1]
    assert demo("processes") is None and demo("composed_arm", [str(own)]) is None


def test_lockstep_gives_each_composed_arm_its_own_clock_and_refuses_a_shared_bus(tmp_path):
    """Two arms in lockstep: each plant steps its own time, so each arm's processes remap /clock to
    the arm's own topic; one arm keeps /clock. On one shared bus the plants' TIME frames would mix:
    refused with a line that says why."""
    sim = config_file("sim.yaml")
    args = argparse.Namespace(sim=True, composed="rig", actuators=2, log_dir=str(tmp_path), lockstep=True)
    for k, g in enumerate(bringup_cli.graphs_for(args, sim), start=1):
        for node in g.nodes:
            cmd = g.command(node)
            assert cmd[-2:] == ["-r", f"/clock:=/pam/arm_{k}/clock"], cmd
        assert g.overlay_doc()["/**"]["ros__parameters"]["use_sim_time"] is True
    one = bringup_cli.graphs_for(argparse.Namespace(sim=True, composed="rig", actuators=1, log_dir=str(tmp_path),
                                                    lockstep=True), sim)[0]
    assert not any(a.startswith("/clock:=") for a in one.command("composed_rig"))
    shared = argparse.Namespace(sim=True, hardware=False, composed=None, actuators=2, lockstep=True, plant_file=None)
    with pytest.raises(bringup_cli.UsageError, match="--composed for more than one actuator"):
        bringup_cli.run(shared)


def test_a_node_that_ignores_the_stop_signals_is_aborted_with_its_tracebacks(tmp_path):
    """A process that ignores SIGINT and SIGTERM (a node hung at its exit) gets SIGABRT before
    SIGKILL: with the fault handler on, as NodeGraph sets it, its log shows where it hung; before
    it gdb (where installed) writes every thread's native stack there."""
    import os

    from pam_actuator_ros.bringup.graph import interrupt_all
    code = ("import signal, sys, time\n"
            "signal.signal(signal.SIGINT, signal.SIG_IGN); signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            "def stuck_at_exit():\n"
            "    print('ready', flush=True)\n"
            "    while True: time.sleep(1)\n"
            "stuck_at_exit()\n")
    log = tmp_path / "node.log"
    with log.open("a") as f:  # as NodeGraph opens a node's log: the fault handler's lines come after gdb's
        p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=f,
                             env={**os.environ, "PYTHONFAULTHANDLER": "1"})
        assert p.stdout.readline().strip() == b"ready"
        (rc,) = interrupt_all([p], timeout=0.2)
    assert rc == -signal.SIGABRT
    text = log.read_text()
    assert "Fatal Python error: Aborted" in text and "stuck_at_exit" in text, text
    if shutil.which("gdb"):  # and before it, every thread's native stack (the lock a native call waits for)
        assert "native stacks of process" in text and "Thread 1" in text and "#0 " in text, text
