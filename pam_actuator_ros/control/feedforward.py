"""Feed-forward: the inverse torque/pressure map at the target angle for a StiffnessCommand.

Gives the gauge pressure pair that holds the target angle against gravity, payload and a
constant load torque with the stiffness (or pressure sum, or fixed muscle) the manager asked
for. Smoothing of changes is the controller's job (SetPointShaper), not done here.
"""
from __future__ import annotations

from dataclasses import dataclass

from .stiffness import StiffnessCommand, solve_fixed


@dataclass(frozen=True)
class FeedForwardResult:
    p1: float  # gauge Pa, within [0, p_max]
    p2: float
    clamped: bool  # request (stiffness/torque) not exactly feasible
    torque_feasible: bool
    stiffness: float  # model stiffness of (p1, p2) at the angle [N·m/rad]
    passive_muscle: int  # passive_spring: the muscle left alone (0 = both active)


class FeedForward:
    def __init__(self, actuator, p: dict):
        self.act = actuator
        self.p = dict(p)

    @property
    def payload_kg(self):
        return None if self.p["payload_kg"] < 0 else self.p["payload_kg"]

    def compute(self, cmd: StiffnessCommand, phi: float) -> FeedForwardResult:
        act, tau, m = self.act, self.p["load_torque"], self.payload_kg
        if cmd.mode == "fixed":
            p1, p2, ok = solve_fixed(act, phi, cmd.fixed_muscle, min(cmd.value, act.p_max), tau, m)
            torque_ok = ok
            clamped = not ok
        else:
            kw = {"stiffness": cmd.value} if cmd.mode == "stiffness" else {"pressure_sum": cmd.value}
            r = act.inverse(phi, load_torque=tau, payload_kg=m, **kw)
            p1, p2, clamped, torque_ok = float(r.p1), float(r.p2), bool(r.clamped), bool(r.torque_feasible)
        p1 = min(max(p1, 0.0), act.p_max)
        p2 = min(max(p2, 0.0), act.p_max)
        passive = cmd.fixed_muscle if cmd.method == "passive_spring" else 0
        return FeedForwardResult(p1, p2, clamped or cmd.clamped, torque_ok,
                                 float(act.stiffness(p1, p2, phi)), passive)
