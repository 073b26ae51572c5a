"""stiffness_manager + feedforward as processes: the set-point chain, method switch at run time,
clamping report, rejection of invalid targets, joint_command input; a spare process (respawn)."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import time

import pytest
import rclpy  # noqa: E402,F401  (a missing ROS install fails here, never skips)
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64, Float64MultiArray  # noqa: E402
from test_control_harness import Harness, diag_values, start, stop  # noqa: E402

from pam_actuator_ros.control.closed_loop import default_actuator  # noqa: E402
from pam_actuator_ros.control.stiffness import StiffnessCommand  # noqa: E402
from pam_actuator_ros.nodes.registry import SPARE_ENV  # noqa: E402

ATM = 101325.0


def test_set_point_chain(bin_dir):
    procs = [start(bin_dir, "stiffness_manager", "publish_rate:=10.0"), start(bin_dir, "feedforward")]
    h = Harness()
    act = default_actuator()
    try:
        n = h.node
        sps, cmds, diags = [], [], {}
        n.create_subscription(Float64MultiArray, "feedforward/set_point", lambda m: sps.append(list(m.data)), 50)
        n.create_subscription(Float64MultiArray, "stiffness/command",
                              lambda m: cmds.append(StiffnessCommand.from_array(m.data)), 50)

        def on_diag(m):
            for name in ("/pam/stiffness_manager", "/pam/feedforward"):
                d = diag_values(m, name)
                if d:
                    diags[name] = d
        n.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
        k_pub = n.create_publisher(Float64, "target_stiffness", 10)
        a_pub = n.create_publisher(Float64, "target_angle", 10)
        j_pub = n.create_publisher(JointState, "joint_command", 10)

        def until_angle(phi, publish):
            return h.spin_until(lambda: (publish() or True) and sps and abs(sps[-1][0] - phi) < 1e-9
                                and cmds and abs(cmds[-1].k_requested - 18.0) < 1e-9)

        assert until_angle(0.3, lambda: (k_pub.publish(Float64(data=18.0)), a_pub.publish(Float64(data=0.3))))
        # the set-point that followed both inputs (the feed-forward publishes on each; under load its
        # copy of the stiffness command can come after the angle: run R's 541 kPa for 497 after 0.3 s)
        ref = act.inverse(0.3, stiffness=18.0)
        h.spin_until(lambda: abs(sps[-1][1] - float(ref.p1) - ATM) < 1.0, 10)
        assert sps[-1][1] == pytest.approx(float(ref.p1) + ATM, rel=1e-6)
        assert sps[-1][2] == pytest.approx(float(ref.p2) + ATM, rel=1e-6)
        # invalid targets are rejected; the last valid set-point stays
        for bad in (math.nan, math.inf, 5.0):
            a_pub.publish(Float64(data=bad))
        j_pub.publish(JointState(name=["wrong"], position=[0.1]))
        j_pub.publish(JointState(name=["pam_joint"], position=[]))
        assert h.spin_until(lambda: "/pam/feedforward" in diags
                            and int(diags["/pam/feedforward"][2].get("rejected.target_angle", 0)) >= 3
                            and int(diags["/pam/feedforward"][2].get("rejected.joint_command", 0)) >= 2)
        assert sps[-1][0] == pytest.approx(0.3)
        # joint_command works as an angle target; its stamp goes on with the set-point (input_stamp_s,
        # the last field): the controller shapes from when the target was given
        assert until_angle(-0.2, lambda: j_pub.publish(JointState(name=["pam_joint"], position=[-0.2])))
        from builtin_interfaces.msg import Time
        stamp = int(time.time()) + 1000  # later than any arrival so far (the stamp never goes back)
        stamped = JointState(name=["pam_joint"], position=[-0.25])
        stamped.header.stamp = Time(sec=stamp, nanosec=250_000_000)
        assert until_angle(-0.25, lambda: j_pub.publish(stamped))
        assert sps[-1][6] == pytest.approx(stamp + 0.25, abs=1e-6)
        # method switch at run time: passive_spring with muscle 2 passive below the set-up point
        cli = n.create_client(SetParameters, "/pam/stiffness_manager/set_parameters")
        assert h.spin_until(lambda: cli.service_is_ready())
        req = SetParameters.Request(parameters=[Parameter(name="method", value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value="passive_spring"))])
        fut = cli.call_async(req)
        assert h.spin_until(lambda: fut.done()) and fut.result().results[0].successful
        assert h.spin_until(lambda: sps and sps[-1][3] == 2.0)
        assert sps[-1][2] - ATM == pytest.approx(580e3)
        # passive_spring sets the stiffness itself: the request is not followed, and the node says so
        assert h.spin_until(lambda: cmds and cmds[-1].method == "passive_spring")
        assert abs(cmds[-1].k_expected - 18.0) > 1.8, cmds[-1]
        assert h.spin_until(lambda: "sets the stiffness itself" in diags.get("/pam/stiffness_manager", (0, ""))[1]
                            and diags["/pam/stiffness_manager"][2].get("request_honoured") == "False")
        # an infeasible stiffness is clamped and reported with the feasible range
        req.parameters[0].value.string_value = "stiffness"
        fut = cli.call_async(req)
        assert h.spin_until(lambda: fut.done())
        assert h.spin_until(lambda: (k_pub.publish(Float64(data=80.0)) or True) and cmds and cmds[-1].clamped
                            and cmds[-1].method == "stiffness")
        lo, hi = act.stiffness_range(-0.25)  # at the last target (the stamped joint_command)
        assert cmds[-1].k_max == pytest.approx(float(hi))
        assert h.spin_until(lambda: diags.get("/pam/stiffness_manager", (0,))[0] == DiagnosticStatus.WARN
                            and diags["/pam/stiffness_manager"][2].get("clamped") == "True")
        assert float(diags["/pam/stiffness_manager"][2]["feasible_max"]) == pytest.approx(float(hi), rel=1e-4)
        assert sps[-1][1] - ATM <= act.p_max and sps[-1][2] - ATM <= act.p_max
    finally:
        h.close()
        outs = [stop(p) for p in procs]
    for out in outs:
        assert "Traceback" not in out, out


def test_no_command_before_the_first_target(bin_dir):
    """A (re)started manager knows no target: a command worked out for 0° would give the
    feed-forward the wrong passive muscle at a hold below 0° (and keep it where the target was
    published once). It publishes nothing until a target comes, then the command for it."""
    proc = start(bin_dir, "stiffness_manager", "method:=passive_spring", "publish_rate:=20.0")
    h = Harness()
    try:
        n = h.node
        cmds, diags = [], {}
        n.create_subscription(Float64MultiArray, "stiffness/command",
                              lambda m: cmds.append(StiffnessCommand.from_array(m.data)), 50)

        def on_diag(m):
            d = diag_values(m, "/pam/stiffness_manager")
            if d:
                diags["sm"] = d
        n.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
        a_pub = n.create_publisher(Float64, "target_angle", 10)
        assert h.spin_until(lambda: "sm" in diags)  # up, and heard from here
        h.spin_for(1.0)  # 20 publish periods
        assert cmds == [] and diags["sm"][0] == DiagnosticStatus.WARN and "no target yet" in diags["sm"][1], diags
        assert h.spin_until(lambda: (a_pub.publish(Float64(data=-0.2)) or True) and cmds)
        assert cmds[0].method == "passive_spring" and cmds[0].fixed_muscle == 2, cmds[0]
    finally:
        h.close()
        out = stop(proc)
    assert "Traceback" not in out, out


def test_feedforward_publishes_a_changed_set_point_per_input_and_an_unchanged_one_at_its_rate(bin_dir):
    """A target streamed at 100 Hz: each new angle gives its set-point, the same angle again gives
    none beyond the publish_rate refresh (the controller ignores an unchanged one; re-published per
    input, it cost both processes CPU in the saturated processes layout)."""
    proc = start(bin_dir, "feedforward", "publish_rate:=2.0")
    h = Harness()
    try:
        n = h.node
        sps = []
        n.create_subscription(Float64MultiArray, "feedforward/set_point", lambda m: sps.append(list(m.data)), 200)
        pub = n.create_publisher(Float64, "target_angle", 10)
        assert h.spin_until(lambda: (pub.publish(Float64(data=0.1)) or True) and sps)
        h.spin_for(0.3)
        k, t0 = len(sps), time.monotonic()
        for _ in range(100):  # the same target 100 times: no more than the 2-Hz refreshes meanwhile
            pub.publish(Float64(data=0.1))
            h.spin_for(0.01)
        h.spin_for(0.1)  # what was in flight
        same, refreshes = len(sps) - k, int(2.0 * (time.monotonic() - t0)) + 2  # (a loaded host: a longer loop)
        assert same <= refreshes, f"{same} set-points for one unchanged target sent 100 times ({refreshes} refreshes)"
        angles = [0.1 + 0.001 * i for i in range(1, 51)]
        for a in angles:  # a changing target: a set-point for each
            pub.publish(Float64(data=a))
            h.spin_for(0.01)
        assert h.spin_until(lambda: sps and abs(sps[-1][0] - angles[-1]) < 1e-12, 5)
        wanted, seen = {round(a, 9) for a in angles}, {round(sp[0], 9) for sp in sps}
        assert wanted <= seen, sorted(wanted - seen)
    finally:
        h.close()
        out = stop(proc)
    assert "Traceback" not in out, out


def test_a_spare_builds_its_node_only_when_told(bin_dir):
    """bringup --respawn's spare (nodes._runtime.SPARE_ENV) has made its imports and joined the
    domain as <node>_spare; it builds its node only when a line comes on stdin, and then is that
    node (it reports; the placeholder is gone). Told to stop before that (stdin closed, SIGINT)
    it exits 0 having built nothing."""
    env = {**os.environ, SPARE_ENV: "1"}
    h = Harness()
    seen = set()
    h.node.create_subscription(DiagnosticArray, "/diagnostics",
                               lambda m: seen.update(st.name for st in m.status), 10)

    def names():
        return {ns.rstrip("/") + "/" + n for n, ns in h.node.get_node_names_and_namespaces()}

    def spare():
        proc = subprocess.Popen([str(bin_dir / "feedforward"), "--ros-args", "-r", "__ns:=/pam"], env=env,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert h.spin_until(lambda: "/pam/feedforward_spare" in names(), 30), stop(proc)
        return proc

    procs = []
    try:
        procs.append(spare())
        h.spin_for(1.5)  # a built node reports at once: its first status waits for a subscriber (here)
        assert "/pam/feedforward" not in seen | names()
        procs[0].stdin.write("go\n")
        procs[0].stdin.flush()
        assert h.spin_until(lambda: "/pam/feedforward" in seen)
        assert h.spin_until(lambda: "/pam/feedforward_spare" not in names())
        outs = [stop(procs[0])]
        for tell in (lambda p: p.stdin.close(), lambda p: p.send_signal(signal.SIGINT)):
            procs.append(spare())
            tell(procs[-1])
            assert procs[-1].wait(timeout=15) == 0
            outs.append(procs[-1].stdout.read())
            assert "configured" not in outs[-1] and "running" not in outs[-1], outs[-1]
        h.spin_for(0.5)
        assert "/pam/feedforward" not in names()
    finally:
        h.close()
        for p in procs:
            if p.poll() is None:
                stop(p)
    assert procs[0].returncode == 0
    for out in outs:
        assert "Traceback" not in out, out
