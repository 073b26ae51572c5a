"""The excitation sequence: valve patterns chosen from the latest measurement (pure, no ROS).

``Excitation.update(t, p1, p2, phi)`` returns the valve byte to drive now; the same object runs
headless against the plant core (tests) and in real time through the valve driver (the rig).
Experiments, in order (about 25 s of rig time):

- ``fill``: both inlets open from empty to near the top pressure (choked, then subsonic inflow:
  inlet C, b and the supply pressure), ``exhaust``: both outlets open back to empty;
- ``pulses``: at three pressure levels, inlet and outlet pulses of 3–24 ms on each muscle, each
  followed by a quiet hold (switching delays, conductances at several pressure ratios; the arm's
  motion between them changes the volumes: dead volume);
- ``volume_m*``: one muscle closed while the other moves the arm (its pressure follows the
  volume alone: dead volume);
- ``arm_*``: antagonistic pulses that kick the arm, then free motion (inertia and friction);
- ``leak``: everything closed for 3 s at a mid pressure.

Safety is the caller's (valve driver rules, pressure and angle limits); this only ever asks for
one valve per muscle (never inlet and outlet of the same muscle).
"""
from __future__ import annotations

IN1, OUT1, IN2, OUT2 = 0x1, 0x2, 0x4, 0x8
PULSE_WIDTHS = (0.003, 0.006, 0.012, 0.024)
LEVELS = (120e3, 300e3, 480e3)
STILL_TIME = 0.1  # s without an encoder count
ARM_LEVELS = (200e3, 300e3, 420e3)


class Excitation:
    def __init__(self, top_pressure: float, hold: float = 0.12, arm_free: float = 1.5, leak_hold: float = 3.0):
        self.top = top_pressure
        self.steps = self._plan(hold, arm_free, leak_hold)
        self.i = 0
        self.t_step = None
        self.marks: dict = {}  # experiment -> (t_start, t_end)
        self.done = False
        self._phi = None  # last angle seen and since when it has not changed (a still arm)
        self._still_since = None

    def _plan(self, hold, arm_free, leak_hold):
        s = [("vent", "timed", OUT1 | OUT2, 1.0),
             ("fill", "until_above", IN1 | IN2, (self.top, 4.0)),
             ("exhaust", "until_below", OUT1 | OUT2, (15e3, 4.0))]
        for level in LEVELS:
            s.append((f"level_{level / 1e3:.0f}", "level", level, 2.0))
            for pin, pout in ((IN1, OUT1), (IN2, OUT2)):
                for w in PULSE_WIDTHS:
                    s += [("pulses", "timed", pin, w), ("pulses", "timed", 0, hold),
                          ("pulses", "timed", pout, w), ("pulses", "timed", 0, hold)]
        # one muscle closed while the other moves the arm: its pressure follows the volume alone
        for closed, (pin, pout) in (("volume_m1", (IN2, OUT2)), ("volume_m2", (IN1, OUT1))):
            s.append((f"level_{closed}", "level", 300e3, 2.0))
            for valve, width in ((pin, 0.04), (pin, 0.04), (pout, 0.08), (pin, 0.04), (pout, 0.04)) * 2:
                s += [(closed, "timed", valve, width), (closed, "timed", 0, 0.25)]
        # a kick (antagonistic pulses), then free motion: kick and motion form one window
        for k, level in enumerate(ARM_LEVELS):
            s.append((f"level_arm_{k}", "level", level, 2.0))
            s += [(f"rest_arm_{k}_a", "until_still", 0, 3.0),
                  (f"arm_{k}_a", "timed", IN1 | OUT2, 0.025), (f"arm_{k}_a", "timed", 0, arm_free),
                  (f"rest_arm_{k}_b", "until_still", 0, 3.0),
                  (f"arm_{k}_b", "timed", OUT1 | IN2, 0.025), (f"arm_{k}_b", "timed", 0, arm_free)]
        s += [("level_leak", "level", 350e3, 2.0), ("leak", "timed", 0, leak_hold)]
        # after every level change a quiet hold: the valves close one switching delay after the
        # command, and no experiment may start while air still flows
        out = []
        for step in s:
            out.append(step)
            if step[1] == "level":
                out.append((f"settle_{step[0]}", "timed", 0, 0.1))
        return out

    def _mark(self, name, t, end=False):
        a, b = self.marks.get(name, (t, t))
        self.marks[name] = (a, t) if end else (min(a, t), max(b, t))

    def update(self, t: float, p1: float, p2: float, phi: float) -> int:
        """The valve byte for now, from the latest gauge pressures [Pa]."""
        if phi != self._phi:
            self._phi, self._still_since = phi, t
        self._now = t
        while not self.done:
            name, kind, arg, limit = self.steps[self.i]
            if self.t_step is None:
                self.t_step = t
                self._mark(name, t)
            el = t - self.t_step
            bits, finished = self._step(kind, arg, limit, el, p1, p2)
            if not finished:
                self._mark(name, t, end=True)
                return bits
            self._mark(name, t, end=True)
            self.i += 1
            self.t_step = None
            self.done = self.i >= len(self.steps)
        return 0

    def _step(self, kind, arg, limit, el, p1, p2):
        if kind == "timed":
            return arg, el >= limit
        if kind == "until_still":  # the arm stuck (friction): a motion window can start from rest
            return arg, self._now - self._still_since >= STILL_TIME or el >= limit
        if kind == "until_above":
            level, timeout = limit
            return arg, (p1 >= level and p2 >= level) or el >= timeout
        if kind == "until_below":
            level, timeout = limit
            return arg, (p1 <= level and p2 <= level) or el >= timeout
        # "level": bang-bang both muscles to ``arg`` (±8 kPa), then done (or after ``limit`` s)
        bits = 0
        for p, (pin, pout) in ((p1, (IN1, OUT1)), (p2, (IN2, OUT2))):
            if p < arg - 8e3:
                bits |= pin
            elif p > arg + 8e3:
                bits |= pout
        return bits, bits == 0 or el >= limit
