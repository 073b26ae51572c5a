"""The package is a correct ament_python package: colcon builds it and every executable starts."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from pam_actuator_ros.bringup.graph import child_setup, native_stacks
from pam_actuator_ros.nodes.registry import NODES as REGISTRY

pytestmark = pytest.mark.simtime  # the build and the nodes' start, no timing: beside the real-time tests
ROOT = Path(__file__).resolve().parents[1]
NODES = list(REGISTRY)


def test_package_xml_format3_with_ros_dependencies():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "pam_actuator_ros"
    deps = {e.text for e in root if e.tag.endswith("depend")}
    for d in ("rclpy", "std_msgs", "sensor_msgs", "diagnostic_msgs", "python3-numpy", "python3-scipy",
              "python3-can", "python3-yaml"):
        assert d in deps, d
    assert root.find("export/build_type").text == "ament_python"


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    """`colcon build` of this package into a fresh workspace (what a full ROS install does)."""
    colcon = Path(sys.executable).parent / "colcon"
    assert colcon.exists(), "colcon is installed by scripts/bootstrap.sh"
    ws = tmp_path_factory.mktemp("ws")
    (ws / "src").mkdir()
    src = ws / "src" / "pam_actuator_ros"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "build", "install", "log",
                                                             "__pycache__", "*.egg-info", "out"))
    env = dict(os.environ, COLCON_HOME=str(ws / ".colcon"))
    r = subprocess.run([str(colcon), "build", "--base-paths", "src"], cwd=ws, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return ws / "install"


def test_colcon_puts_every_executable_where_ros2_run_looks(colcon_install):
    lib = colcon_install / "pam_actuator_ros" / "lib" / "pam_actuator_ros"
    share = colcon_install / "pam_actuator_ros" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "pam_actuator_ros").exists()
    assert (share / "pam_actuator_ros" / "package.xml").exists()
    assert (share / "pam_actuator_ros" / "config" / "sim.yaml").exists()
    for n in NODES:
        assert (lib / n).exists() and os.access(lib / n, os.X_OK), n


@pytest.fixture(scope="module")
def started(colcon_install):
    """Every colcon-installed script started as `ros2 run` would, all at once, each in its own
    namespace; once each has its node in the ROS graph (the imports take seconds beside the other
    lane of ./scripts/test: a fixed 2-s wait sent SIGINT into them), 2 s more, then stopped with
    SIGINT: node -> (alive until then, exit code, output)."""
    lib = colcon_install / "pam_actuator_ros" / "lib"
    site = next(lib.glob("python3*/site-packages"))
    # PYTHONFAULTHANDLER: a node that does not end on SIGINT is sent SIGABRT below, and prints where
    # each of its threads stood (fresh-clone run IB, 2026-12-22: the plant did not end within 15 s)
    env = dict(os.environ, PYTHONPATH=f"{site}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
               AMENT_PREFIX_PATH=f"{colcon_install / 'pam_actuator_ros'}{os.pathsep}{sys.prefix}",
               PYTHONFAULTHANDLER="1")
    cwd = colcon_install.parent  # not the checkout: `ros2 run` works from anywhere
    procs = {n: subprocess.Popen([sys.executable, str(lib / "pam_actuator_ros" / n), "--ros-args",
                                  "-r", f"__ns:=/pam_test_{n}"], env=env, cwd=cwd,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                 preexec_fn=child_setup()) for n in NODES}
    _wait_until_up(procs)
    time.sleep(2.0)
    alive = {n: p.poll() is None for n, p in procs.items()}
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    results = {n: (alive[n], *_exit_and_output(p)) for n, p in procs.items()}
    # the package those scripts import is the colcon-installed one, not the venv's editable checkout
    where = subprocess.run([sys.executable, "-c", "import pam_actuator_ros; print(pam_actuator_ros.__file__)"],
                           env=env, cwd=cwd, capture_output=True, text=True, timeout=30).stdout.strip()
    return results, where


def _wait_until_up(procs: dict, timeout=60.0):
    """Until every process has a node in its namespace /pam_test_<name>, one has exited, or
    ``timeout``."""
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    probe = rclpy.create_node("package_probe", context=ctx)
    want = {f"/pam_test_{n}" for n in procs}
    try:
        end = time.monotonic() + timeout
        while time.monotonic() < end and all(p.poll() is None for p in procs.values()):
            if want <= {ns for _, ns in probe.get_node_names_and_namespaces()}:
                return
            time.sleep(0.2)
    finally:
        probe.destroy_node()
        rclpy.shutdown(context=ctx)


def _exit_and_output(p: subprocess.Popen, timeout=15.0):
    """(exit code, output) of a process sent SIGINT; one still running after ``timeout`` gets its
    native stacks written to its output (gdb, where installed: the plant hung in rclpy's
    destroy_node here, fresh clone 2026-12-25, and the Python traceback does not say on what), then
    SIGABRT (its threads' tracebacks, by faulthandler) and the code None."""
    try:
        p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        native_stacks(p.pid)
        p.send_signal(signal.SIGABRT)
        out = p.communicate(timeout=15)[0]
        return None, f"still running {timeout:g} s after SIGINT; its threads on SIGABRT:\n{out}"
    return p.returncode, p.communicate(timeout=15)[0]


@pytest.mark.parametrize("node", NODES)
def test_colcon_installed_executable_starts(colcon_install, started, node):
    """Up (its node in the graph) and still running 2 s later, then a clean exit on SIGINT, from
    the colcon install."""
    results, where = started
    alive, code, out = results[node]
    assert alive, out
    assert code == 0, out
    assert "Traceback" not in out
    assert Path(where).resolve().is_relative_to(colcon_install.resolve()), where


def test_importing_the_nodes_leaves_the_environment_alone():
    """The network defaults are set by the processes that start rclpy (run(), the CLI tools),
    not as a side effect of an import: a library user's environment stays theirs."""
    code = ("import os\n"
            "for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'AMENT_PREFIX_PATH'): os.environ.pop(k, None)\n"
            "from pam_actuator_ros.nodes import _runtime, position_controller  # noqa\n"
            "assert 'ROS_AUTOMATIC_DISCOVERY_RANGE' not in os.environ, 'set at import'\n"
            "_runtime.network_defaults()\n"
            "assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'\n"
            "os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'\n"
            "_runtime.network_defaults()\n"
            "assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET', 'a user setting was overridden'\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]


def test_a_node_started_by_the_graph_hears_sigint_though_its_parent_ignores_it(tmp_path):
    """A background job's SIGINT is ignored, and inherited: NodeGraph starts each node with SIGINT at
    its default (child_setup), so a SIGINT during the node's imports ends it instead of being lost."""
    code = ("import signal, sys\n"
            "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
            "from pam_actuator_ros.bringup import NodeGraph\n"
            "from pam_actuator_ros.paths import config_file\n"
            "g = NodeGraph(config_file('sim.yaml'), log_dir=sys.argv[1])\n"
            "g.command = lambda name: [sys.executable, '-c', 'import signal; print(signal.getsignal(signal.SIGINT))']\n"
            "sys.exit(g.start_node('feedforward').wait(30))\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "default_int_handler" in (tmp_path / "pam_feedforward.log").read_text()
