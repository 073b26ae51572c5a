"""The arm angle at a pressure sample's instant, from the encoder's last two samples.

The I/O module and the encoder send separate PDOs (the simulated rig sends the pressures first in
each cycle), so when a pressure sample arrives the newest angle is one period older. The checks
remove the arm's motion from a closed muscle's pressure through its volume at that angle: on an arm
swinging at 170–360 °/s one period's lag (2–8 ms) is 0.3–3° (0.1–1 % of a muscle's volume) and
showed as 5–80 kPa/s of closed-valve "drift" with no fault. Extrapolating linearly to the sample's
time leaves only the acceleration's term. Pure: times are arguments [s], angles rad.
"""
from __future__ import annotations

import math


class AngleAt:
    """``max_gap``: the longest time between two encoder samples, and from the newest to a pressure
    sample, across which the angle is extrapolated (beyond it the encoder stalled: its last angle);
    ``min_step``: the encoder's count [rad]. Two samples that differ by one count or none are not
    drawn a line through: an arm at rest flickers by a count, and a line through a flicker doubles
    it (the pressure regulator learns its flow only from pulses during which the arm moved less
    than about two counts)."""

    def __init__(self, max_gap: float = 0.02, min_step: float = 0.0):
        self.max_gap, self.min_step = max_gap, min_step
        self._last = self._prev = None  # (t, phi) of the newest two encoder samples

    def add(self, t: float, phi: float):
        if not (math.isfinite(t) and math.isfinite(phi)):
            self._last = self._prev = None
            return
        self._prev, self._last = self._last, (t, phi)

    def at(self, t: float) -> float:
        """The angle at ``t``: on the line through the last two samples, from the older one's time
        to ``max_gap`` after the newest one (no further past it than the two are apart); the
        newest angle otherwise."""
        if self._last is None:
            return math.nan
        t1, phi1 = self._last
        if self._prev is None or not math.isfinite(t):
            return phi1
        t0, phi0 = self._prev
        if not 0.0 < t1 - t0 <= self.max_gap or not t0 <= t <= t1 + self.max_gap:
            return phi1
        if abs(phi1 - phi0) <= self.min_step * 1.001:  # (a count, less the float's rounding)
            return phi1
        # ahead of the newest sample by at most the two samples' own interval: through two samples
        # stamped a microsecond apart the line put the arm 18 rad away 4 ms on (headless), and an
        # angle beyond the end stops once made a valve driver's checks fail for 2 s (docs/reliability.md)
        return phi1 + (phi1 - phi0) * min(t - t1, t1 - t0) / (t1 - t0)
