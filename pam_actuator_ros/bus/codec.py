"""Pure CAN codec: valve bits <-> output byte, transducer raw <-> absolute Pa, encoder counts <->
angle. No I/O, no clocks: the nodes and the emulated devices share these so both ends agree."""
from __future__ import annotations

import math
from dataclasses import dataclass

# valve bits (docs/reference.md, valves/command)
M1_INLET, M1_OUTLET, M2_INLET, M2_OUTLET = 0x01, 0x02, 0x04, 0x08
VALVE_MASK = 0x0F
ATMOSPHERIC_PA = 101325.0


def valve_bits(m1_inlet=False, m1_outlet=False, m2_inlet=False, m2_outlet=False) -> int:
    return (M1_INLET * bool(m1_inlet) | M1_OUTLET * bool(m1_outlet)
            | M2_INLET * bool(m2_inlet) | M2_OUTLET * bool(m2_outlet))


def decode_valves(byte: int) -> dict:
    return {"m1_inlet": bool(byte & M1_INLET), "m1_outlet": bool(byte & M1_OUTLET),
            "m2_inlet": bool(byte & M2_INLET), "m2_outlet": bool(byte & M2_OUTLET)}


def make_safe(bits: int) -> tuple[int, list[str]]:
    """Return (safe byte, reasons). A muscle with inlet and outlet both set gets both closed; bits
    above the four valve bits are cleared. ``reasons`` is empty when the command was already safe."""
    reasons = []
    if not isinstance(bits, int) or bits < 0 or bits > 0xFF:
        return 0, [f"not a byte: {bits!r}"]
    out = bits
    if out & ~VALVE_MASK:
        reasons.append(f"unused bits 0x{out & ~VALVE_MASK & 0xFF:02X} set")
        out &= VALVE_MASK
    for name, inlet, outlet in (("muscle 1", M1_INLET, M1_OUTLET), ("muscle 2", M2_INLET, M2_OUTLET)):
        if out & inlet and out & outlet:
            reasons.append(f"{name} inlet and outlet both open")
            out &= ~(inlet | outlet)
    return out, reasons


def is_safe(bits: int) -> bool:
    return make_safe(bits)[1] == []


@dataclass(frozen=True)
class PressureScale:
    """Linear transducer: raw 0..raw_full_scale <-> 0..full_scale_gauge_pa (gauge). Topics carry
    absolute Pa, so conversions add/subtract the atmospheric pressure."""

    full_scale_gauge_pa: float = 1.0e6
    raw_full_scale: int = 32767
    raw_min_valid: int = -328  # -1 % FS: a real transducer reads slightly below zero at ambient
    atmospheric_pa: float = ATMOSPHERIC_PA

    def raw_to_abs_pa(self, raw: int) -> float:
        return raw * self.full_scale_gauge_pa / self.raw_full_scale + self.atmospheric_pa

    def abs_pa_to_raw(self, p_abs_pa: float) -> int:
        """Saturates to the INT16 range the transducer can produce (never raises on bad input)."""
        if not math.isfinite(p_abs_pa):
            return 0
        raw = round((p_abs_pa - self.atmospheric_pa) * self.raw_full_scale / self.full_scale_gauge_pa)
        return max(-32768, min(32767, raw))

    def valid(self, raw: int) -> bool:
        return self.raw_min_valid <= raw <= self.raw_full_scale


@dataclass(frozen=True)
class EncoderScale:
    """Single-turn absolute encoder: counts 0..counts_per_rev-1. angle = sign*(counts-zero)*2pi/N,
    wrapped to [-pi, pi)."""

    counts_per_rev: int = 4096
    zero_offset_counts: int = 0
    direction: int = 1  # +1: counts increase with positive joint angle

    def counts_to_angle(self, counts: int) -> float:
        n = self.counts_per_rev
        d = (counts - self.zero_offset_counts) % n
        if d >= n // 2 + (n % 2):  # [-n/2, n/2)
            d -= n
        return self.direction * d * 2.0 * math.pi / n

    def angle_to_counts(self, angle_rad: float) -> int:
        if not math.isfinite(angle_rad):
            return self.zero_offset_counts % self.counts_per_rev
        d = round(self.direction * angle_rad * self.counts_per_rev / (2.0 * math.pi))
        return (self.zero_offset_counts + d) % self.counts_per_rev

    def delta_counts(self, prev: int, new: int) -> int:
        """Shortest signed count difference new - prev across the wrap (|delta| < N/2)."""
        n = self.counts_per_rev
        d = (new - prev) % n
        return d - n if d >= n // 2 + (n % 2) else d

    def valid(self, counts: int) -> bool:
        return 0 <= counts < self.counts_per_rev


class AngleUnwrapper:
    """Multi-turn angle from single-turn counts: accumulates shortest deltas between samples."""

    def __init__(self, scale: EncoderScale):
        self.scale = scale
        self._prev = None
        self._angle = 0.0

    def update(self, counts: int) -> float:
        if self._prev is None:
            self._angle = self.scale.counts_to_angle(counts)
        else:
            d = self.scale.delta_counts(self._prev, counts)
            self._angle += self.scale.direction * d * 2.0 * math.pi / self.scale.counts_per_rev
        self._prev = counts
        return self._angle

    def reset(self):
        self._prev = None


class FilteredDerivative:
    """Velocity from position samples: first-order low-pass (time constant tau) of the finite
    difference, written as v += (dx - v*dt)/(tau + dt) so that bunched samples (dt -> 0, as after
    bus jitter) move v by at most dx/tau instead of producing a spike."""

    def __init__(self, tau_s: float):
        self.tau_s = tau_s
        self.value = 0.0
        self._x = None
        self._t = None

    def update(self, x: float, t: float) -> float:
        if self._x is not None:
            dt = max(0.0, t - self._t)
            self.value += ((x - self._x) - self.value * dt) / (self.tau_s + dt)
        self._x, self._t = x, t
        return self.value

    def reset(self):
        self._x = self._t = None
        self.value = 0.0


# CiA 301 TIME object (COB-ID 0x100): TIME_OF_DAY, ms after midnight (28 bits) + days since
# 1984-01-01. The lockstep simulation sends its simulated time in it before each sensor sample,
# so the nodes on the bus know the exact time of a sample (sim time 0 = 1984-01-01 00:00).
TIME_COB_ID = 0x100
_MS_PER_DAY = 86_400_000


def encode_time_of_day(t_ns: int) -> bytes:
    """Simulated time [ns, ≥ 0] → the 6-byte TIME_OF_DAY payload (ms resolution, rounded)."""
    ms = int(round(t_ns / 1e6))
    days, ms = divmod(ms, _MS_PER_DAY)
    return (ms & 0x0FFFFFFF).to_bytes(4, "little") + int(days & 0xFFFF).to_bytes(2, "little")


def decode_time_of_day(data: bytes) -> int | None:
    """The 6-byte TIME_OF_DAY payload → simulated time [ns]; None for a frame of the wrong length."""
    if len(data) != 6:
        return None
    ms = int.from_bytes(data[:4], "little") & 0x0FFFFFFF
    days = int.from_bytes(data[4:6], "little")
    return (days * _MS_PER_DAY + ms) * 1_000_000
