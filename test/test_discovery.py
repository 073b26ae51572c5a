"""How a (re)started node is found: the package's Fast DDS profile (faster participant
announcements, config/fastdds_discovery.xml) is loaded unless the user names one, Fast DDS
parses it, and a node's first status goes out once /diagnostics has a subscriber instead of
one diagnostics period after start."""
import os
import subprocess
import sys
import time

import rclpy  # noqa: F401  (a missing ROS install fails here, never skips)
from diagnostic_msgs.msg import DiagnosticArray
from test_control_harness import Harness, start, stop

from pam_actuator_ros.nodes._runtime import network_defaults

PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def test_the_package_profile_is_the_default_and_a_users_own_wins(monkeypatch):
    for var in PROFILE_VARS:
        monkeypatch.delenv(var, raising=False)
    network_defaults()
    path = os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"]
    assert path.endswith("fastdds_discovery.xml") and os.path.isfile(path)
    for var in PROFILE_VARS:
        for v in PROFILE_VARS:
            monkeypatch.delenv(v, raising=False)
        monkeypatch.setenv(var, "/somewhere/mine.xml")
        network_defaults()
        assert os.environ[var] == "/somewhere/mine.xml"
        assert all(v not in os.environ for v in PROFILE_VARS if v != var)


def test_fast_dds_parses_the_profile(monkeypatch):
    for var in PROFILE_VARS:
        monkeypatch.delenv(var, raising=False)
    network_defaults()
    code = "import rclpy; rclpy.init(); n = rclpy.create_node('profile_check'); n.destroy_node(); rclpy.shutdown()"
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ), capture_output=True, text=True,
                       timeout=60)
    out = r.stdout + r.stderr  # (Fast DDS logs to stdout)
    assert r.returncode == 0, out
    assert "XMLPARSER" not in out and "Error" not in out, out  # (a broken file prints both)


def test_topic_data_goes_over_udp_not_shared_memory(monkeypatch):
    """With the package's profile a participant opens no shared-memory port for topic data: a
    subscriber killed -9 while its port's lock was held stalled its publishers for 0.3-2 s (once
    for good) in Fast DDS 2.14 (docs/reliability.md, twentieth session). Its samples still
    arrive (over UDP)."""
    for var in PROFILE_VARS:
        monkeypatch.delenv(var, raising=False)
    network_defaults()
    code = ("import os, time, rclpy\n"
            "from std_msgs.msg import Float64\n"
            "rclpy.init(); n = rclpy.create_node('udp_check')\n"
            "got = []; n.create_subscription(Float64, 'udp_check', got.append, 10)\n"
            "pub = n.create_publisher(Float64, 'udp_check', 10)\n"
            "end = time.monotonic() + 20\n"
            "while len(got) < 5 and time.monotonic() < end:\n"
            "    pub.publish(Float64(data=1.0)); rclpy.spin_once(n, timeout_sec=0.05)\n"
            "ports = sorted({l.split()[-1] for l in open('/proc/self/maps') if 'fastrtps_port' in l})\n"
            "print('received', len(got), 'ports', ports)\n")
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ), capture_output=True, text=True,
                       timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "received 5 ports []" in out, out


def test_first_status_once_someone_listens_not_one_period_later(bin_dir):
    """With a 30-s diagnostics period the only status within 15 s is the first one."""
    h = Harness()
    got = []

    def on_diag(m):
        got.extend(time.monotonic() for st in m.status if st.name == "/pam/stiffness_manager")
    h.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    t0 = time.monotonic()
    proc = start(bin_dir, "stiffness_manager", "diagnostic_updater.period:=30.0")
    try:
        assert h.spin_until(lambda: got, 15.0), "no status within 15 s"
        print(f"first status {got[0] - t0:.2f} s after the process started")
    finally:
        print(stop(proc)[-2000:])
        h.close()


def test_a_killed_node_is_forgotten_within_its_lease_not_fast_dds_20_s(bin_dir):
    """kill -9 leaves a participant's readers matched until its lease runs out: until then every
    writer of the graph goes on sending to them. With Fast DDS's 20 s that cost the processes graph
    the CPU its CAN path needed (docs/reliability.md, 2026-12-24); the profile's lease is 3 s."""
    h = Harness()
    topic = "/pam/target_stiffness"
    proc = start(bin_dir, "stiffness_manager")
    try:
        assert h.spin_until(lambda: h.node.count_subscribers(topic) >= 1, 20.0), "stiffness_manager never seen"
        proc.kill()
        proc.wait(5)
        t_kill = time.monotonic()
        assert h.spin_until(lambda: h.node.count_subscribers(topic) == 0, 12.0), \
            "the killed node's subscription still matched 12 s later: the profile's lease (3 s) not in force"
        print(f"killed node forgotten {time.monotonic() - t_kill:.2f} s after kill -9")
    finally:
        if proc.poll() is None:
            proc.kill()
        print(proc.stdout.read()[-2000:] if proc.stdout else "")
        h.close()
