"""Pure measurements on recorded (time, value) series: valve overlap, time to all-closed, peak
deviation. Times are time.monotonic() seconds of receipt."""
from __future__ import annotations

import math

M1_IN, M1_OUT, M2_IN, M2_OUT = 0x1, 0x2, 0x4, 0x8


def overlap(bits: int) -> bool:
    """True when one muscle's inlet and outlet are open together (the unsafe pattern)."""
    return bool((bits & M1_IN and bits & M1_OUT) or (bits & M2_IN and bits & M2_OUT))


def overlaps(samples) -> list:
    """The (t, bits) samples with an unsafe pattern."""
    return [(t, b) for t, b in samples if overlap(int(b))]


def time_to_closed(samples, t_fault: float):
    """Seconds from ``t_fault`` until the valve outputs are 0 and stay 0 for the rest of
    ``samples`` (None if they never do). 0.0 when they were already closed at the fault and
    stayed so. Also returns the time of the first all-closed sample after the fault.
    -> (t_settled_s | None, t_first_closed_s | None)"""
    before = [b for t, b in samples if t <= t_fault]
    after = [(t, b) for t, b in samples if t > t_fault]
    state = before[-1] if before else None
    first = 0.0 if state == 0 else None
    last_open = None
    for t, b in after:
        if b == 0 and first is None:
            first = t - t_fault
        if b != 0:
            last_open = t
    if after and after[-1][1] != 0:
        return None, first
    if not after and state != 0:
        return None, first
    if last_open is None:
        settled = 0.0 if state == 0 else next((t - t_fault for t, b in after if b == 0), None)
    else:
        settled = next((t - t_fault for t, b in after if t > last_open and b == 0), None)
    return settled, first


def peak_deviation(samples, t0: float, t1: float, ref: float) -> float:
    """max |value - ref| over t0 < t <= t1 (nan without samples)."""
    vals = [abs(v - ref) for t, v in samples if t0 < t <= t1]
    return max(vals) if vals else math.nan


def value_at(samples, t: float):
    """The last value received at or before t (None if none)."""
    v = None
    for ts, x in samples:
        if ts > t:
            break
        v = x
    return v


def percentile(values, q: float) -> float:
    if not values:
        return math.nan
    s = sorted(values)
    k = min(len(s) - 1, max(0, int(math.ceil(q / 100.0 * len(s))) - 1))
    return float(s[k])
