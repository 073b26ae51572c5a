"""Pure codec: valve bits, safety pattern, transducer and encoder scaling, unwrapping, velocity."""
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pam_actuator_ros.bus.codec import (
    AngleUnwrapper,
    EncoderScale,
    FilteredDerivative,
    PressureScale,
    decode_valves,
    is_safe,
    make_safe,
    valve_bits,
)

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)


def test_valve_bits_layout():
    assert valve_bits(m1_inlet=True) == 0x01 and valve_bits(m1_outlet=True) == 0x02
    assert valve_bits(m2_inlet=True) == 0x04 and valve_bits(m2_outlet=True) == 0x08
    assert decode_valves(0x05) == {"m1_inlet": True, "m1_outlet": False, "m2_inlet": True, "m2_outlet": False}


def test_make_safe_closes_only_the_conflicting_muscle():
    assert make_safe(0x03 | 0x04) == (0x04, ["muscle 1 inlet and outlet both open"])
    assert make_safe(0x0C | 0x02)[0] == 0x02
    assert make_safe(0x0F)[0] == 0
    assert make_safe(0x09) == (0x09, [])
    out, reasons = make_safe(0xF1)
    assert out == 0x01 and reasons


@given(st.integers(min_value=-1000, max_value=1000))
def test_make_safe_is_always_safe(bits):
    out, reasons = make_safe(bits)
    assert 0 <= out <= 0x0F and is_safe(out)
    assert not (out & 0x01 and out & 0x02) and not (out & 0x04 and out & 0x08)
    if 0 <= bits <= 0x0F and is_safe(bits):
        assert out == bits and reasons == []


def test_pressure_scale_default_transducer():
    s = PressureScale()
    assert s.raw_to_abs_pa(0) == 101325.0
    assert math.isclose(s.raw_to_abs_pa(32767), 1.0e6 + 101325.0)
    assert s.abs_pa_to_raw(101325.0 + 5.0e5) == 16384  # half scale, rounded
    assert s.abs_pa_to_raw(1e9) == 32767 and s.abs_pa_to_raw(-1e9) == -32768
    assert s.abs_pa_to_raw(float("nan")) == 0
    assert s.valid(0) and s.valid(32767) and s.valid(-100) and not s.valid(-2000)


@given(st.floats(min_value=101325.0, max_value=1.1e6))
def test_pressure_round_trip_within_one_lsb(p):
    s = PressureScale()
    assert abs(s.raw_to_abs_pa(s.abs_pa_to_raw(p)) - p) <= 0.5 * 1e6 / 32767 + 1e-6


def test_encoder_zero_offset_direction_and_wrap():
    e = EncoderScale(4096, zero_offset_counts=4000, direction=1)
    assert e.counts_to_angle(4000) == 0.0
    assert math.isclose(e.counts_to_angle(4000 + 1024 - 4096), math.pi / 2)  # across the wrap
    assert e.angle_to_counts(math.pi / 2) == (4000 + 1024) % 4096
    assert math.isclose(EncoderScale(4096, 0, -1).counts_to_angle(1024), -math.pi / 2)
    assert e.delta_counts(4090, 5) == 11 and e.delta_counts(5, 4090) == -11
    assert not e.valid(4096) and e.valid(0)


@given(st.floats(min_value=-3.1, max_value=3.1), st.integers(0, 4095), st.sampled_from([1, -1]))
def test_encoder_round_trip(angle, zero, direction):
    e = EncoderScale(4096, zero, direction)
    assert abs(e.counts_to_angle(e.angle_to_counts(angle)) - angle) <= math.pi / 4096 + 1e-12


def test_unwrapper_follows_multiple_turns():
    e = EncoderScale(4096)
    u = AngleUnwrapper(e)
    angles = [0.1 * k for k in range(200)]  # ~3.2 turns in small steps
    out = [u.update(e.angle_to_counts(a)) for a in angles]
    assert max(abs(o - a) for o, a in zip(out, angles)) < 2 * math.pi / 4096


def test_filtered_derivative_converges_and_tolerates_bunched_samples():
    d = FilteredDerivative(0.005)
    for k in range(500):
        v = d.update(2.0 * k * 0.002, k * 0.002)  # 2 rad/s
    assert abs(v - 2.0) < 1e-6
    # two samples arriving together (bus jitter) must not produce a spike
    v_after = d.update(2.0 * 499 * 0.002 + 0.004, 499 * 0.002)  # dt = 0, dx = 4 mrad
    assert math.isclose(v_after, 2.0 + 0.004 / 0.005)  # bounded by dx/tau, not dx/dt = inf


def test_a_stamp_is_the_bus_time_plus_one_offset_whatever_the_preemption():
    """Monotonic → another clock (wall, ROS): the offset from the tightest of three bracketing reads, the same for
    every sample until it is measured again; a thread preempted between two reads (here 5 ms in
    the first try) moves no stamp (beside CPU hogs it moved stamps by milliseconds, run MA)."""
    from pam_actuator_ros.bus.master import MonotonicToClock
    offset_ns = 1_700_000_000_000_000_000
    mono = {"t": 10.0}
    # the delay before each monotonic read: the call's own, then (before, after the ROS read) per try
    reads = iter([0.0, 0.0, 0.005, 0.0, 0.0001, 0.0, 0.0002])

    def monotonic():
        mono["t"] += next(reads, 0.0)
        return mono["t"]

    def ros_ns():  # read just after a monotonic read: 1 µs later
        return int(round((mono["t"] + 1e-6) * 1e9)) + offset_ns
    to_ros = MonotonicToClock(ros_ns, monotonic)
    first = to_ros(9.0)
    # the second try bracketed the ROS read within 0.1 ms: its midpoint is 1 µs − 50 µs off
    assert first - (9_000_000_000 + offset_ns) == pytest.approx(1_000 - 50_000, abs=2)
    stamps = [to_ros(9.0 + 0.002 * i) - first for i in range(100)]  # no new reads within REFRESH_S
    assert stamps == [2_000_000 * i for i in range(100)]
    mono["t"] += MonotonicToClock.REFRESH_S
    assert to_ros(9.0) - (9_000_000_000 + offset_ns) == pytest.approx(1_000, abs=2)  # measured again: no delay now
