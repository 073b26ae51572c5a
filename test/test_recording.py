"""`pam-actuator demo` as a user runs it, and the rosbag2 it records.

What is proven: a short scenario runs to exit 0 with progress lines, the summary table and a
last JSON line (segments/loop/safety); the recording is a rosbag2 with MCAP storage and
metadata.yaml that rosbags' Reader opens, with the measured, ground-truth, command and
diagnostics topics, message counts > 0 and message definitions (what `ros2 bag info`,
Foxglove and PlotJuggler need); --foxglove serves during the run on 127.0.0.1; a malformed
scenario is one error line naming the field, exit 2. Control accuracy is not asserted here.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from _infra import domain_id

SCENARIO = {"description": "3 s smoke test", "duration": 3.0,
            "events": [{"t": 0.0, "angle_deg": 0.0, "stiffness": 20.0, "method": "stiffness"},
                       {"t": 1.0, "angle_deg": 10.0}]}


def demo(tmp_path, *args, timeout=120):
    return subprocess.run([str(Path(sys.executable).parent / "pam-actuator"), "demo", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=tmp_path)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo")
    (tmp / "short.yaml").write_text(yaml.safe_dump(SCENARIO))
    # a module fixture: the autouse per-test domain is not applied yet, so pick one here
    import os
    env_domain = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = str(domain_id("recording", module=True))
    try:
        r = demo(tmp, "--scenario", str(tmp / "short.yaml"), "--out", str(tmp / "out"), "--json",
                 "--foxglove", "--foxglove-port", "0")
    finally:
        if env_domain is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = env_domain
    return r, tmp / "out"


def test_demo_exits_0_with_progress_summary_and_json(demo_run):
    r, out = demo_run
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.strip().splitlines()
    assert any(ln.strip().startswith("t=") and "target" in ln and "error" in ln for ln in lines), r.stdout
    assert any(ln.startswith("segment") and "settle s" in ln for ln in lines), r.stdout  # the table header
    assert any(ln.startswith("loop:") for ln in lines) and any(ln.startswith("safety:") for ln in lines)
    assert any("[demo] Foxglove:" in ln and "ws://127.0.0.1:" in ln for ln in lines), r.stdout
    metrics = json.loads(lines[-1])
    assert {"segments", "loop", "safety"} <= set(metrics)
    assert len(metrics["segments"]) == 2
    assert (out / "metrics.json").is_file()
    # the outer loop and its first part, each sample's way to the controller (every command answers
    # a sample that reached the controller before it, so the part's median cannot exceed the whole's)
    loop = metrics["loop"]
    assert 0.0 < loop["sample_age_median_ms"] <= loop["outer_latency_median_ms"], loop
    assert loop["sample_age_p99_ms"] >= loop["sample_age_median_ms"], loop


def test_recording_is_an_mcap_rosbag2_with_all_topics(demo_run):
    from rosbags.rosbag2 import Reader
    r, out = demo_run
    assert r.returncode == 0, r.stderr
    bag = out / "recording"
    assert (bag / "metadata.yaml").is_file()
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert [Path(p).suffix for p in meta["relative_file_paths"]] == [".mcap"]
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        defs = {c.topic: c.msgdef for c in reader.connections}
        for topic, typ in {"/pam/joint_states": "sensor_msgs/msg/JointState",
                           "/pam/sim/joint_states": "sensor_msgs/msg/JointState",
                           "/pam/muscle_1/pressure_command": "sensor_msgs/msg/FluidPressure",
                           "/pam/valves/state": "std_msgs/msg/UInt8",
                           "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}.items():
            assert counts.get(topic, 0) > 0, (topic, counts)
            assert types[topic] == typ
            assert defs[topic].data.strip(), topic  # the message definition, for readers without the types
        # the CDR payloads decode with the bag's own definitions
        from rosbags.typesys import Stores, get_typestore
        ts = get_typestore(Stores.ROS2_JAZZY)
        conn = [c for c in reader.connections if c.topic == "/pam/sim/joint_states"]
        _, _, raw = next(reader.messages(connections=conn))
        msg = ts.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
        assert len(msg.position) == 1
    assert sum(counts.values()) == meta["message_count"]


def test_bag_info_lists_the_recording(demo_run, capsys):
    """`pam-actuator bag-info`: duration, total and per-topic counts as the bag's metadata has them."""
    from pam_actuator_ros.cli.main import main
    _, out = demo_run
    bag = out / "recording"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert main(["bag-info", str(bag)]) == 0
    text = capsys.readouterr().out
    assert f"messages: {meta['message_count']}" in text and "recording.mcap" in text
    for t in meta["topics_with_message_count"]:
        name, count = t["topic_metadata"]["name"], t["message_count"]
        assert any(ln.split()[:2] == [name, str(count)] for ln in text.splitlines()), (name, count, text)
    assert main(["bag-info", str(out)]) == 2  # not a bag: one line, exit 2


def test_malformed_scenario_is_one_line_exit_2(tmp_path):
    bad = dict(SCENARIO, events=[{"t": 0.0, "angle_deg": "up"}])
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(bad))
    r = demo(tmp_path, "--scenario", str(tmp_path / "bad.yaml"), "--out", str(tmp_path / "out"), timeout=30)
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "angle_deg" in err[0] and "events[0]" in err[0], r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "out" / "recording").exists()


def test_ctrl_c_stops_the_demo_and_its_graph(tmp_path):
    """Ctrl-C during the scenario: the graph is stopped, one line says so, exit 130, no traceback
    (rclpy's own handler raised KeyboardInterrupt inside the executor's C++ call)."""
    import os
    import signal
    import time
    long = dict(SCENARIO, duration=60.0)
    (tmp_path / "long.yaml").write_text(yaml.safe_dump(long))
    p = subprocess.Popen([str(Path(sys.executable).parent / "pam-actuator"), "demo", "--scenario",
                          str(tmp_path / "long.yaml"), "--out", str(tmp_path / "out")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                         env=dict(os.environ, ROS_DOMAIN_ID=str(domain_id("recording_ctrl_c", module=True))))
    try:
        # a progress line every 0.5 s of the scenario, "t=  1.0/60.0 s ..." (beside two CPU hogs
        # a fresh-clone run printed t=  1.1 and this waited for "t=  1.0" to the demo's end)
        def progressed(ln):
            m = re.search(r"t=\s*([\d.]+)/", ln)
            return m is not None and float(m.group(1)) >= 1.0
        lines = []
        while not any(progressed(ln) for ln in lines) and p.poll() is None and len(lines) < 200:
            lines.append(p.stdout.readline())
        assert any(progressed(ln) for ln in lines), lines
        children = [int(c) for c in Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()]
        assert children, "the demo started no processes"
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    time.sleep(0.5)
    assert not [c for c in children if Path(f"/proc/{c}").exists()], "a node of the graph outlived the demo"
