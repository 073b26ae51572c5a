"""The angle at a pressure sample's instant (control/angle.py): on an arm swung with its valves
closed the drift check sees no drift with it, but does with the previous sample's angle (as the
rig's PDO order gives); a stalled or broken encoder, or a one-count flicker, is not extrapolated.
Simulated plant, fixed times: deterministic."""
from __future__ import annotations

import math

import pytest

from pam_actuator_ros.control.angle import AngleAt
from pam_actuator_ros.control.closed_loop import default_actuator
from pam_actuator_ros.control.drift import ClosedValveDrift
from pam_actuator_ros.control.params import REGULATOR_PARAMS, chamber_model
from pam_actuator_ros.params import validate
from pam_actuator_ros.plant import Plant

ACT = default_actuator()
RP = validate(REGULATOR_PARAMS, {})
MODEL = chamber_model(RP, ACT.rig.rest_length_m, ACT.rig.atmospheric_pressure_pa)
PERIOD = 0.002  # the PDOs' event timer


def swing(seconds=4.0, torque_nm=3.0, freq_hz=3.0):
    """(t, p1, p2, phi) every PERIOD of an arm swung by an external torque, all valves closed."""
    plant = Plant(ACT, seed=1)
    plant.reset(0.0, 0.0, 300e3, 300e3)
    out = []
    for k in range(1, int(seconds / PERIOD)):
        plant.external_torque_nm = torque_nm * math.sin(2 * math.pi * freq_hz * k * PERIOD)
        plant.advance(PERIOD)
        s = plant.state
        out.append((s.t, s.p1, s.p2, s.phi))
    return out


def worst_stretch_slope(samples, angle_of) -> float:
    """The largest |slope| [Pa/s] of muscle 1's closed stretches (cut every 10 samples, as a
    limit cycle's pulses cut them), with the angle ``angle_of(k)`` the loop would use."""
    drift = ClosedValveDrift(MODEL, settle=RP["drift.settle"], window=1e9, chunk=RP["drift.chunk"], z=RP["drift.z"])
    for k in range(2, len(samples)):
        t, p1, p2, _ = samples[k]
        k1, k2 = ACT.contractions(angle_of(k))
        cut = int(k % 10 == 0)
        drift.update(t, (cut, cut), (p1, p2), (MODEL.volume(float(k1)), MODEL.volume(float(k2))))
    slopes = [abs(iv.centred()[1] / iv.centred()[0]) for iv in drift.m[0].intervals if iv.n >= 3]
    return max(slopes)


@pytest.mark.core
def test_the_angle_at_the_sample_removes_the_motion_a_late_angle_leaves():
    samples = swing()
    speed = max(abs(b[3] - a[3]) / PERIOD for a, b in zip(samples, samples[1:]))
    assert math.degrees(speed) > 150.0  # a fast swing, as a limit cycle in a loaded graph
    late = worst_stretch_slope(samples, lambda k: samples[k - 1][3])  # the previous cycle's angle
    track = AngleAt()
    at_sample = []
    for t, _, _, phi in samples:  # the encoder's PDO comes after the pressures' in each cycle
        at_sample.append(track.at(t))
        track.add(t, phi)
    aligned = worst_stretch_slope(samples, lambda k: at_sample[k])
    assert late > 8e3  # kPa/s of "drift" from the angle alone
    assert aligned < 0.15 * late and aligned < 2e3


@pytest.mark.core
def test_a_stalled_or_broken_encoder_is_not_extrapolated():
    track = AngleAt(max_gap=0.02)
    assert math.isnan(track.at(0.0))
    track.add(0.0, 0.10)
    assert track.at(0.002) == 0.10  # one sample: no speed yet
    track.add(0.002, 0.12)
    assert track.at(0.004) == pytest.approx(0.14)  # on the line
    assert track.at(0.001) == pytest.approx(0.11)  # between the two
    assert track.at(0.030) == 0.12  # the encoder stalled: its last angle
    track.add(0.050, 0.20)  # after a gap: the two samples are too far apart for a speed
    assert track.at(0.052) == 0.20
    track.add(0.052, math.nan)  # a broken reading forgets both
    assert math.isnan(track.at(0.054))


@pytest.mark.core
def test_a_one_count_flicker_is_not_extrapolated():
    """An arm at rest flickers by a count; a line through it would double the flicker."""
    count = 2 * math.pi / 4096
    track = AngleAt(min_step=count)
    track.add(0.000, 10 * count)
    track.add(0.002, 11 * count)
    assert track.at(0.004) == 11 * count  # one count: at rest, as far as the encoder can tell
    track.add(0.004, 13 * count)
    assert track.at(0.006) == pytest.approx(15 * count)  # two counts: moving, on the line


@pytest.mark.core
def test_samples_stamped_close_together_are_not_drawn_far_beyond_them():
    """Two encoder samples a microsecond apart (bunched on arrival) gave a line that put the arm
    18 rad away 4 ms on: the extrapolation goes no further past the newest sample than the two are
    apart."""
    count = 2 * math.pi / 4096
    track = AngleAt(min_step=count)
    track.add(1.0, 0.17)
    track.add(1.0 + 1e-6, 0.17 + 3 * count)
    assert 0.17 + 3 * count <= track.at(1.004) <= 0.17 + 6 * count + 1e-12
    track.add(1.002, 0.17 + 6 * count)  # regular samples again: on the line, one period ahead
    assert track.at(1.004) == pytest.approx(0.17 + 9 * count)


@pytest.mark.core
@pytest.mark.parametrize("phi", [18.6, -18.6, 1e9, math.inf, math.nan])
def test_an_angle_the_arm_cannot_have_is_no_failure_of_the_pressure_loop(phi):
    """An angle beyond the end stops made the checks' braid volume negative and their polytropic
    ratio complex: every later sample raised for the drift window (a valve driver's loop stopped
    deciding for 2 s). The loop takes it at the end stop; its checks stay real numbers."""
    from pam_actuator_ros.control.pressure_loop import PressureLoop
    loop = PressureLoop(ACT, RP)
    loop.set_point(300e3, 300e3)
    t = 0.0
    for k in range(1000):
        t += PERIOD
        bits = loop.update(t, 300e3, 300e3, phi if k == 600 else 0.17, 0.001)
        assert bits in range(16)
    rates = loop.drift.rates()
    assert all(r is None or isinstance(r, float) for r in rates), rates
    assert all(level in ("WARN", "ERROR") for level, _ in loop.faults)
