"""The paper's stiffness methods: which point of the torque line the feed-forward should take.

Holding a target angle fixes one equation (torque); the method fixes the second:
- ``stiffness``: the commanded stiffness K at the target angle (RotaryActuator.inverse);
- ``antagonistic``: a constant pressure sum (the sum that gives K at φ = 0), so stiffness falls
  as the arm turns away from the centre (paper, classic method);
- ``passive_spring``: the passive muscle held at a high fixed pressure, the active one moves the
  arm; roles swap at the set-up point with hysteresis;
- ``stiff``: set-up at equal low pressure, the active muscle raised to turn the arm.
The manager's output, a StiffnessCommand, travels to the feed-forward as a Float64MultiArray.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

METHODS = ("antagonistic", "passive_spring", "stiff", "stiffness")
MODES = ("stiffness", "pressure_sum", "fixed")  # what `value` means
# layout of the Float64MultiArray on the internal topic stiffness/command
ARRAY_LABELS = ("method", "mode", "value", "fixed_muscle", "k_requested", "k_min", "k_max", "clamped",
                "k_expected")


@dataclass(frozen=True)
class StiffnessCommand:
    """How to pick the pressure pair: mode 'stiffness' (value = K [N·m/rad]), 'pressure_sum'
    (value = p1 + p2 [Pa gauge]) or 'fixed' (muscle ``fixed_muscle`` held at value [Pa gauge],
    the other one solves the torque). k_min/k_max: feasible stiffness at the target angle;
    clamped: the request was outside it; k_expected: the model stiffness this command gives there."""

    method: str
    mode: str
    value: float
    fixed_muscle: int = 0
    k_requested: float = math.nan
    k_min: float = math.nan
    k_max: float = math.nan
    clamped: bool = False
    k_expected: float = math.nan

    def to_array(self) -> list[float]:
        d = asdict(self)
        d["method"] = float(METHODS.index(self.method))
        d["mode"] = float(MODES.index(self.mode))
        d["clamped"] = 1.0 if self.clamped else 0.0
        return [float(d[k]) for k in ARRAY_LABELS]

    @classmethod
    def from_array(cls, data) -> "StiffnessCommand":
        """Inverse of to_array; raises ValueError on a malformed array."""
        data = [float(x) for x in data]
        if len(data) != len(ARRAY_LABELS):
            raise ValueError(f"expected {len(ARRAY_LABELS)} values, got {len(data)}")
        d = dict(zip(ARRAY_LABELS, data))
        mi, mo, fm = int(d["method"]), int(d["mode"]), int(d["fixed_muscle"])
        if not (0 <= mi < len(METHODS) and 0 <= mo < len(MODES) and fm in (0, 1, 2)
                and math.isfinite(d["value"])):
            raise ValueError(f"malformed stiffness command {data}")
        if MODES[mo] == "fixed" and fm == 0:
            raise ValueError("mode 'fixed' needs fixed_muscle 1 or 2")
        return cls(method=METHODS[mi], mode=MODES[mo], value=d["value"], fixed_muscle=fm,
                   k_requested=d["k_requested"], k_min=d["k_min"], k_max=d["k_max"],
                   clamped=d["clamped"] > 0.5, k_expected=d["k_expected"])


class StiffnessManager:
    """Turns (method, target stiffness, target angle, load) into a StiffnessCommand.

    ``actuator`` is a RotaryActuator; ``p`` a dict validated against STIFFNESS_PARAMS.
    """

    def __init__(self, actuator, p: dict):
        self.act = actuator
        self.p = dict(p)
        self.method = p["method"]
        self.stiffness = p["default_stiffness"]
        self.angle = 0.0
        self._passive = 0  # muscle currently passive (passive_spring) / raised (stiff); 0 = undecided

    @property
    def payload_kg(self):
        return None if self.p["payload_kg"] < 0 else self.p["payload_kg"]

    def set_method(self, method: str):
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; one of {METHODS}")
        self.method = method

    def feasible_range(self, phi=None) -> tuple[float, float]:
        phi = self.angle if phi is None else phi
        lo, hi = self.act.stiffness_range(phi, self.p["load_torque"], self.payload_kg)
        return float(lo), float(hi)

    def _role(self, phi: float) -> int:
        """The muscle on the far side of the set-up point, with hysteresis around φ = 0:
        1 while φ > +h (muscle 1 shortened), 2 while φ < −h, unchanged in between."""
        h = self.p["role_hysteresis"]
        if phi > h:
            self._passive = 1
        elif phi < -h:
            self._passive = 2
        elif self._passive == 0:
            self._passive = 1 if phi >= 0 else 2
        return self._passive

    def command(self, stiffness: float | None = None, angle: float | None = None) -> StiffnessCommand:
        if stiffness is not None:
            self.stiffness = float(stiffness)
        if angle is not None:
            self.angle = float(angle)
        act, phi, k_req = self.act, self.angle, self.stiffness
        tau, m = self.p["load_torque"], self.payload_kg
        k_min, k_max = self.feasible_range(phi)
        p_max = act.p_max
        if self.method == "stiffness":
            res = act.inverse(phi, stiffness=k_req, load_torque=tau, payload_kg=m)
            cmd = dict(mode="stiffness", value=float(np.clip(k_req, k_min, k_max)) if math.isfinite(k_min)
                       else k_req, fixed_muscle=0, clamped=bool(res.clamped), k_expected=float(res.stiffness))
        elif self.method == "antagonistic":
            # the sum that gives K at the set-up point (clamped there), kept while the arm turns
            r0 = act.inverse(0.0, stiffness=k_req, load_torque=tau, payload_kg=m)
            s = float(r0.p1 + r0.p2)
            res = act.inverse(phi, pressure_sum=s, load_torque=tau, payload_kg=m)
            cmd = dict(mode="pressure_sum", value=s, fixed_muscle=0, clamped=bool(r0.clamped),
                       k_expected=float(res.stiffness))
        else:
            side = self._role(phi)
            if self.method == "passive_spring":
                # the muscle that must pull harder is held high and acts as the spring
                fixed, value = side, min(self.p["passive_pressure"], p_max)
            else:  # stiff: the other muscle stays at the low set-up pressure, `side` is raised
                fixed, value = 3 - side, min(self.p["setup_pressure"], p_max)
            p1, p2, ok = solve_fixed(act, phi, fixed, value, tau, m)
            cmd = dict(mode="fixed", value=value, fixed_muscle=fixed, clamped=not ok,
                       k_expected=float(act.stiffness(p1, p2, phi)))
        return StiffnessCommand(method=self.method, k_requested=k_req, k_min=k_min, k_max=k_max, **cmd)


def solve_fixed(act, phi, fixed_muscle, p_fixed, load_torque=0.0, payload_kg=None):
    """Pressures (p1, p2, feasible) holding φ with one muscle at ``p_fixed`` [Pa gauge]; the other
    is solved from the (affine in p) torque equation and clamped to [slack pressure, p_max]."""
    m = act.muscle
    k1, k2 = act.contractions(phi)
    torque = float(act.required_torque(phi, load_torque, payload_kg))
    c = torque / act.r - float(m.h(k1)) + float(m.h(k2))  # p1·g1 − p2·g2 = c
    g1, g2 = float(m.g(k1)), float(m.g(k2))
    if fixed_muscle == 1:
        p1 = p_fixed
        p2 = (p1 * g1 - c) / g2
        lo, other = float(m.slack_pressure(k2)), p2
    else:
        p2 = p_fixed
        p1 = (c + p2 * g2) / g1
        lo, other = float(m.slack_pressure(k1)), p1
    clipped = min(max(other, lo), act.p_max)
    ok = abs(clipped - other) < 1e-6
    if fixed_muscle == 1:
        p2 = clipped
    else:
        p1 = clipped
    return float(p1), float(p2), ok
