"""stiffness_manager node: target_stiffness + method (+ target angle) → stiffness/command.

Subscribes target_stiffness (std_msgs/Float64, N·m/rad), target_angle (std_msgs/Float64, rad)
and joint_command (sensor_msgs/JointState, position = target angle). Publishes
stiffness/command (std_msgs/Float64MultiArray, internal; layout in control/stiffness.py
ARRAY_LABELS, also written into layout.dim[0].label) on every change and at publish_rate, from
the first target angle on: before it, the command would be worked out for 0° (the passive
muscle's role, the feasible range), and a restarted manager at a hold below 0° would swap the
feed-forward's roles (passive_spring at -10°: 580/600 kPa for 476/580), or keep them swapped for
good where the target is published once; the feed-forward keeps its last command meanwhile.
The feasible stiffness range at the current target is in /diagnostics; a request outside it
is clamped (the inverse map keeps the torque) and reported with a throttled warning.
"""
from __future__ import annotations

import math
import time

from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from ..control.inputs import InputError, finite, joint_position
from ..control.params import STIFFNESS_PARAMS
from ..control.stiffness import ARRAY_LABELS, StiffnessManager
from ._runtime import COMMON_PARAMS, OK, WARN, PamNode, RateMeter, load_actuator, run

COMMAND_LABEL = "stiffness_command:" + ",".join(ARRAY_LABELS)


def command_message(cmd) -> Float64MultiArray:
    msg = Float64MultiArray()
    data = cmd.to_array()
    msg.layout.dim = [MultiArrayDimension(label=COMMAND_LABEL, size=len(data), stride=len(data))]
    msg.data = data
    return msg


class StiffnessManagerNode(PamNode):
    PARAMS = COMMON_PARAMS + STIFFNESS_PARAMS
    RUNTIME_PARAMS = frozenset({"method", "payload_kg", "load_torque"})
    ACKS_SIM_TIME = True  # lockstep: the plant waits for its set-points when it lags

    def __init__(self):
        super().__init__("stiffness_manager")
        self.act = load_actuator(self)
        self.core = StiffnessManager(self.act, {k: self.p[k] for k in (q.name for q in STIFFNESS_PARAMS)})
        self.max_angle = self.p["max_angle"] if self.p["max_angle"] >= 0 else self.act.rig.max_angle_rad
        self.pub = self.create_publisher(Float64MultiArray, "stiffness/command", 10)
        self.create_subscription(Float64, "target_stiffness", self._on_stiffness, 10)
        self.create_subscription(Float64, "target_angle", self._on_angle, 10)
        self.create_subscription(JointState, "joint_command", self._on_joint_command, 10)
        self.create_timer(1.0 / self.p["publish_rate"], self._publish)
        self.last = None
        self.have_target = False
        self.published = RateMeter()

    def on_param_change(self, name, value):
        if name == "method":
            self.core.set_method(value)
        else:
            self.core.p[name] = value
        self._publish()

    def _on_stiffness(self, msg):
        try:
            k = finite(msg.data, "target_stiffness", 0.0, self.p["max_stiffness"])
        except InputError as e:
            return self.reject(e.key, f"{e}; keeping {self.core.stiffness:.4g} N·m/rad")
        self.core.stiffness = k
        self._publish_if_changed()

    def _set_angle(self, value, key):
        try:
            phi = finite(value, key, -self.max_angle, self.max_angle)
        except InputError as e:
            return self.reject(e.key, f"{e}; keeping {self.core.angle:.4g} rad")
        self._target(phi)

    def _target(self, phi):
        self.core.angle = phi
        self.have_target = True
        self._publish_if_changed()

    def _on_angle(self, msg):
        self._set_angle(msg.data, "target_angle")

    def _on_joint_command(self, msg):
        try:
            phi = joint_position(msg.name, msg.position, self.p["joint_name"], "joint_command", self.max_angle)
        except InputError as e:
            return self.reject(e.key, f"{e}; keeping {self.core.angle:.4g} rad")
        self._target(phi)

    def _publish_if_changed(self):
        """Publish at once only when what the feed-forward acts on changed; the timer covers the
        slowly varying rest (feasible range at the current angle). Keeps the topic at ~publish_rate
        while target_angle streams at 100+ Hz."""
        if not self.have_target:  # a target_stiffness before any target: kept for the first command
            return
        cmd = self.core.command()
        last = self.last
        if (last is None or cmd.method != last.method or cmd.mode != last.mode or cmd.fixed_muscle != last.fixed_muscle
                or cmd.clamped != last.clamped or abs(cmd.value - last.value) > 1e-6 * max(1.0, abs(last.value))):
            self._publish(cmd)

    def _publish(self, cmd=None):
        if not self.have_target:
            return
        cmd = cmd if cmd is not None else self.core.command()
        if cmd.clamped and not (self.last is not None and self.last.clamped
                                and self.last.k_requested == cmd.k_requested):
            self.count("clamped")
        if cmd.clamped:
            self.warn_throttled(cmd)
        self.last = cmd
        self.pub.publish(command_message(cmd))
        self.published.tick()

    def warn_throttled(self, cmd):
        now = time.monotonic()
        if now - getattr(self, "_clamp_warned", -1e9) >= 2.0:
            self._clamp_warned = now
            self.get_logger().warning(
                f"stiffness {cmd.k_requested:.4g} N·m/rad ({cmd.method}) not reachable at "
                f"{math.degrees(self.core.angle):.1f}°: feasible {cmd.k_min:.4g}…{cmd.k_max:.4g}, "
                f"using {cmd.k_expected:.4g}")

    def diagnostics(self):
        rate = self.published.rate()
        c = self.last
        if c is None:
            return WARN, "no target yet: publishing no stiffness command (the feed-forward keeps its last one)", {}
        vals = {"publish_rate_hz": rate, "method": c.method, "target_angle": self.core.angle,
                "stiffness_requested": c.k_requested,
                "stiffness_expected": c.k_expected, "feasible_min": c.k_min, "feasible_max": c.k_max,
                "clamped": c.clamped}
        # passive_spring and stiff fix one muscle's pressure: the stiffness follows from the method
        honoured = math.isfinite(c.k_expected) and abs(c.k_expected - c.k_requested) <= 0.1 * max(c.k_requested, 1e-9)
        vals["request_honoured"] = honoured
        if c.clamped:
            return WARN, f"stiffness clamped to the feasible range {c.k_min:.3g}…{c.k_max:.3g} N·m/rad", vals
        if not honoured and c.mode == "fixed":
            return WARN, (f"method {c.method} sets the stiffness itself: {c.k_expected:.3g} N·m/rad for "
                          f"{c.k_requested:.3g} requested (target_stiffness is followed by the stiffness and "
                          f"antagonistic methods)"), vals
        return OK, "running", vals


def main(args=None):
    raise SystemExit(run(StiffnessManagerNode, args))


if __name__ == "__main__":
    main()
