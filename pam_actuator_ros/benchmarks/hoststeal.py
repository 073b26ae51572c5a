"""CPU time stolen by the hypervisor (Linux /proc/stat), to put timing figures in context.

On a shared VM the steal share varies from 0 to 40 % within minutes; a latency or loop-rate
figure means little without it.
"""
from __future__ import annotations


def _cpu_times():
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()[1:]
    except OSError:
        return None
    return [int(x) for x in fields]


class StealMeter:
    """Share of CPU time stolen between start() and percent() [%], or None where unknown."""

    def __init__(self):
        self._t0 = _cpu_times()

    def percent(self):
        t1 = _cpu_times()
        if self._t0 is None or t1 is None or len(t1) < 8:
            return None
        d = [b - a for a, b in zip(self._t0, t1)]
        total = sum(d[:8])
        return 100.0 * d[7] / total if total > 0 else None
