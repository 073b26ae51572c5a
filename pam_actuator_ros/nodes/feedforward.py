"""feedforward node: target angle + stiffness/command + configured load → feedforward/set_point.

Subscribes target_angle (std_msgs/Float64, rad), joint_command (sensor_msgs/JointState,
position = target angle) and stiffness/command (Float64MultiArray from stiffness_manager).
Publishes feedforward/set_point (std_msgs/Float64MultiArray, internal) with
data = [target_angle_rad, p1_abs_pa, p2_abs_pa, passive_muscle, stiffness_expected, clamped,
input_stamp_s]: pressures ABSOLUTE Pa like the muscle_*/pressure topics, always within atm … atm +
p_max; passive_muscle 0 = both active, 1/2 = that muscle is the passive spring; input_stamp_s the
ROS time [s] of the input it answers (a joint_command's header stamp, else the arrival of the
target or stiffness command), so the controller shapes from when the target was given, not from
when it got there. Published on an input that changes it and at publish_rate: re-published
unchanged on each sample of a 100-Hz target stream it cost its CPU and the controller's, which
ignores it (docs/performance.md). Until a stiffness command arrives it uses the stiffness method
with the stiffness manager's default stiffness.
"""
from __future__ import annotations

import math

from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from ..control.feedforward import FeedForward
from ..control.inputs import InputError, finite, joint_position
from ..control.params import FEEDFORWARD_PARAMS, STIFFNESS_PARAMS
from ..control.stiffness import StiffnessCommand
from ._runtime import COMMON_PARAMS, OK, WARN, PamNode, RateMeter, load_actuator, run, stamp_ns

SET_POINT_LABELS = ("target_angle_rad", "p1_abs_pa", "p2_abs_pa", "passive_muscle", "stiffness_expected",
                    "clamped", "input_stamp_s")
SET_POINT_LABEL = "feedforward_set_point:" + ",".join(SET_POINT_LABELS)


class FeedForwardNode(PamNode):
    PARAMS = COMMON_PARAMS + FEEDFORWARD_PARAMS
    RUNTIME_PARAMS = frozenset({"payload_kg", "load_torque"})
    ACKS_SIM_TIME = True  # lockstep: the plant waits for its set-points when it lags

    def __init__(self):
        super().__init__("feedforward")
        self.act = load_actuator(self)
        self.core = FeedForward(self.act, {q.name: self.p[q.name] for q in FEEDFORWARD_PARAMS})
        self.max_angle = self.p["max_angle"] if self.p["max_angle"] >= 0 else self.act.rig.max_angle_rad
        self.atm = self.act.rig.atmospheric_pressure_pa
        k0 = next(q.default for q in STIFFNESS_PARAMS if q.name == "default_stiffness")
        self.cmd = StiffnessCommand(method="stiffness", mode="stiffness", value=k0, k_requested=k0)
        # no target yet: nothing published, so a (re)started feed-forward never sends the arm to 0;
        # the controller holds the measured state, or its last set-point, until a target comes
        self.angle = None
        self.stamp_s = 0.0  # ROS time of the input the set-point answers
        self.last = None
        self._published_values = None  # the set-point last published, less its stamp
        self.published = RateMeter()
        self.have_command = False
        self.pub = self.create_publisher(Float64MultiArray, "feedforward/set_point", 10)
        self.create_subscription(Float64, "target_angle", self._on_angle, 10)
        self.create_subscription(JointState, "joint_command", self._on_joint_command, 10)
        self.create_subscription(Float64MultiArray, "stiffness/command", self._on_command, 10)
        self.create_timer(1.0 / self.p["publish_rate"], self._publish)

    def on_param_change(self, name, value):
        self.core.p[name] = value
        self._publish(self.ros_time_s())

    def _on_angle(self, msg):
        try:
            self.angle = finite(msg.data, "target_angle", -self.max_angle, self.max_angle)
        except InputError as e:
            return self.reject(e.key, f"{e}; keeping {self._angle_text()}")
        self._publish(self.ros_time_s(), changed_only=True)

    def _angle_text(self):
        return "no target" if self.angle is None else f"{self.angle:.4g} rad"

    def _on_joint_command(self, msg):
        try:
            self.angle = joint_position(msg.name, msg.position, self.p["joint_name"], "joint_command",
                                        self.max_angle)
        except InputError as e:
            return self.reject(e.key, f"{e}; keeping {self._angle_text()}")
        stamp = stamp_ns(msg.header.stamp) * 1e-9
        self._publish(stamp if stamp > 0 else self.ros_time_s(), changed_only=True)  # unstamped: when it came

    def _on_command(self, msg):
        try:
            self.cmd = StiffnessCommand.from_array(msg.data)
        except ValueError as e:
            return self.reject("stiffness_command", f"stiffness/command: {e}")
        self.have_command = True
        self._publish(self.ros_time_s(), changed_only=True)

    def _publish(self, stamp_s: float | None = None, changed_only: bool = False):
        """The set-point for the current inputs; ``stamp_s``: a new input's time (else the last
        one's); ``changed_only``: not when it equals the last one published."""
        if stamp_s is not None:
            self.stamp_s = max(self.stamp_s, stamp_s)
        if self.angle is None:
            return
        r = self.core.compute(self.cmd, self.angle)
        self.last = r
        values = [self.angle, r.p1 + self.atm, r.p2 + self.atm, float(r.passive_muscle), r.stiffness,
                  1.0 if r.clamped else 0.0]
        if changed_only and values == self._published_values:
            return
        self._published_values = values
        if r.clamped:
            self.count("clamped_outputs")
        msg = Float64MultiArray()
        n = len(SET_POINT_LABELS)
        msg.layout.dim = [MultiArrayDimension(label=SET_POINT_LABEL, size=n, stride=n)]
        msg.data = values + [self.stamp_s]
        self.pub.publish(msg)
        self.published.tick()

    def diagnostics(self):
        rate = self.published.rate()
        r = self.last
        if r is None:
            return WARN, "no target yet: publishing no set-point (the controller holds its last one)", {}
        vals = {"publish_rate_hz": rate, "target_angle": self.angle, "p1_set_point_kpa_gauge": r.p1 / 1e3,
                "p2_set_point_kpa_gauge": r.p2 / 1e3,
                "stiffness_expected": r.stiffness, "method": self.cmd.method, "torque_feasible": r.torque_feasible,
                "stiffness_command_received": self.have_command}
        if not r.torque_feasible:
            return WARN, f"target {math.degrees(self.angle):.1f}° cannot be held: pressures saturated", vals
        return OK, "running", vals


def main(args=None):
    raise SystemExit(run(FeedForwardNode, args))


if __name__ == "__main__":
    main()
