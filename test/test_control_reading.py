"""Pressure reading steps (control/reading.py): a sensor bias that arrives, a lost signal. Hand-made
series first (where the bound lies, and what is not a step), then the simulated plant's sensor
faults against the pressure loop with its set-points moving (locked arm, simulated time:
deterministic)."""
from __future__ import annotations

import math
import random

import pytest
from test_control_drift import locked_plant

from pam_actuator_ros.control.closed_loop import default_actuator
from pam_actuator_ros.control.params import REGULATOR_PARAMS, chamber_model
from pam_actuator_ros.control.pressure_loop import PressureLoop
from pam_actuator_ros.control.reading import ReadingSteps
from pam_actuator_ros.control.valves import M1_IN, M1_OUT, M2_IN, M2_OUT
from pam_actuator_ros.params import validate
from pam_actuator_ros.plant.core import PlantFaults

pytestmark = pytest.mark.core  # pure core: no ROS, no process (./scripts/test --fast)

ACT = default_actuator()
ATM = ACT.rig.atmospheric_pressure_pa
RP = validate(REGULATOR_PARAMS, {})
MODEL = chamber_model(RP, ACT.rig.rest_length_m, ATM)
STEP = RP["sensor.step"]
RETRY = RP["plausibility.retry"]
DT = 0.001
K = 0.1


def feed(check, series):
    """``series``: (t, p1, p2[, κ1]) rows; returns the sample indices where muscle 1's reading
    stepped (a step detected, or the reading back)."""
    hits = []
    for j, row in enumerate(series):
        t, p1, p2 = row[:3]
        k1 = row[3] if len(row) > 3 else K
        if check.update(t, (p1, p2), (k1, K))[0]:
            hits.append(j)
    return hits


def test_a_bias_step_at_a_hold_is_caught_at_its_sample_and_held_until_the_reading_is_back():
    rng, check = random.Random(1), ReadingSteps(MODEL, step=STEP, retry=RETRY)
    bias = [30e3 if 300 <= j < 700 else 0.0 for j in range(1000)]
    series = [(j * DT, 300e3 + bias[j] + rng.gauss(0, 1e3), 300e3 + rng.gauss(0, 1e3)) for j in range(1000)]
    hits, suspected = [], []
    for j, (t, p1, p2) in enumerate(series):
        if check.update(t, (p1, p2), (K, K))[0]:
            hits.append(j)
        suspected.append(check.suspected(0))
    assert hits == [300, 700]  # the step, and the reading back
    assert suspected[300:700] == [True] * 400 and not any(suspected[:300]) and not any(suspected[700:])
    assert not check.suspected(1) and check.detections == 1
    offset = float(check.last[1].split("off by ")[1].split(" kPa")[0])
    assert offset == pytest.approx(30.0, abs=4.0)  # one sample's difference: noise 1.4 kPa (1 sigma)


def test_a_bias_on_a_leaking_muscle_stays_suspected_until_it_steps_back():
    """Closed air leaking 150 kPa/s (a large leak), +30 kPa bias from sample 300 to 700: the falling
    pressure brings the biased reading down to the last trusted one 0.2 s after the step, with the
    bias still on; the suspicion holds until the bias steps back off."""
    rng, check = random.Random(2), ReadingSteps(MODEL, step=STEP, retry=RETRY)
    series = [(j * DT, 400e3 - 150e3 * j * DT + (30e3 if 300 <= j < 700 else 0.0) + rng.gauss(0, 1e3),
               300e3 + rng.gauss(0, 1e3)) for j in range(1000)]
    hits, suspected = [], []
    for t, p1, p2 in series:
        if check.update(t, (p1, p2), (K, K))[0]:
            hits.append(round(t / DT))
        suspected.append(check.suspected(0))
    assert hits == [300, 700] and suspected[300:700] == [True] * 400 and not any(suspected[700:])
    assert check.detections == 1


def test_the_bound_is_the_wide_open_rate_plus_the_step():
    """Filling from 100 kPa at the model's rate (about 3 kPa per 1-ms sample): no step; a 30 kPa
    bias arriving meanwhile is one; 15 kPa is not (inside the wide-open bound plus sensor.step).
    The bound does not ask whether a valve was open (a late or stuck one moves air too): 25 kPa at
    a closed hold is a step, 15 kPa is not; samples 5 ms apart allow 16 kPa more (at 300 kPa)."""
    def filling(bias):
        p, rows = 100e3, []
        for j in range(40):
            p += MODEL.rate(p, K, 1) * DT
            rows.append((j * DT, p + (bias if j >= 20 else 0.0), 300e3))
        return rows
    assert feed(ReadingSteps(MODEL, step=STEP, retry=RETRY), filling(0.0)) == []
    # (the first hit: this hand-made inlet stays open, so the air catches up with a low reading)
    assert feed(ReadingSteps(MODEL, step=STEP, retry=RETRY), filling(30e3))[:1] == [20]
    assert feed(ReadingSteps(MODEL, step=STEP, retry=RETRY), filling(-30e3))[:1] == [20]
    assert feed(ReadingSteps(MODEL, step=STEP, retry=RETRY), filling(15e3)) == []
    def hold(step, dt=DT):
        return [(j * dt, 300e3 + (step if j >= 30 else 0.0), 300e3) for j in range(40)]
    assert feed(ReadingSteps(MODEL, step=STEP, retry=RETRY), hold(25e3))[:1] == [30]
    assert feed(ReadingSteps(MODEL, step=STEP, retry=RETRY), hold(15e3)) == []
    assert feed(ReadingSteps(MODEL, step=STEP, retry=RETRY), hold(28e3, dt=0.005)) == []


def test_a_stall_with_a_valve_open_is_no_step_and_a_gap_is_not_judged():
    """The plant catching up after a 40 ms stall of its thread with the inlet open: 40 ms of fill
    in one sample is no step. Across a gap of more than
    GAP_S nothing is judged; and after RETRY seconds a suspicion is judged afresh."""
    p, rows, opened = 100e3, [], []
    for j in range(10):
        p += MODEL.rate(p, K, 1) * DT
        rows.append((j * DT, p, 300e3))
    p += MODEL.rate(p, K, 1) * 0.040  # the stall: one sample 40 ms later, about 120 kPa higher
    rows.append((0.049, p, 300e3))
    check = ReadingSteps(MODEL, step=STEP, retry=RETRY)
    for t, p1, p2 in rows:
        opened.append(check.update(t, (p1, p2), (K, K))[0])
    assert not any(opened) and check.detections == 0
    gap = [(0.0, 300e3, 300e3), (0.5, 400e3, 300e3)]
    assert feed(ReadingSteps(MODEL, step=STEP, retry=RETRY), gap) == []
    check = ReadingSteps(MODEL, step=STEP, retry=RETRY)
    off = [(j * 0.01, 300e3 + (50e3 if j >= 10 else 0.0), 300e3) for j in range(int(RETRY / 0.01) + 30)]
    hits = feed(check, off)
    assert hits == [10, 10 + int(round(RETRY / 0.01))], hits  # the step, then judged afresh at +RETRY
    assert not check.suspected(0)


def test_fast_motion_and_a_stuck_open_inlet_are_not_reading_steps():
    """Closed air compressed by a fast contraction (polytropic; every 10th sample only, as when
    frames are lost: 20-30 kPa between them), and an inlet stuck open at the fastest fill while
    commanded closed: both move the air, neither steps the reading."""
    n, p0, k0 = MODEL.polytropic_index, 300e3, 0.05
    moving = []
    for j in range(0, 500, 10):
        k = k0 + 0.1 * math.sin(2 * math.pi * 4.0 * j * DT)  # 4 Hz, ±10 % contraction
        moving.append((j * DT, (p0 + ATM) * (MODEL.volume(k0) / MODEL.volume(k)) ** n - ATM, p0, k))
    assert max(abs(b[1] - a[1]) for a, b in zip(moving, moving[1:])) > 1.3 * STEP  # it would be a step
    assert feed(ReadingSteps(MODEL, step=STEP, retry=RETRY), moving) == []
    p, stuck = 0.0, []
    for j in range(300):
        p += 1.25 * MODEL.rate(p, K, 1) * DT  # the plant's valve 25 % above the model
        stuck.append((j * DT, p, 300e3))
    assert feed(ReadingSteps(MODEL, step=STEP, retry=RETRY), stuck) == []


def test_samples_that_arrive_bunched_are_judged_by_when_they_were_taken():
    """A fill; a sample taken at 9 ms that reaches the driver only at 60 ms (its receive thread
    stalled), and the next one, taken at 49 ms after a 40-ms stall of the plant (40 ms of fill,
    about 120 kPa more), 0.1 ms after it. Judged by when they were taken, that is the valve's air;
    by arrival time it would be a step."""
    loop = PressureLoop(ACT, RP)
    loop.set_point(590e3, 300e3)
    k, p = ACT.contractions(0.0)[0], 100e3
    for j in range(9):
        assert loop.update(j * DT, p, 300e3, 0.0, 0.0) & 0x1  # filling
        p += MODEL.rate(p, k, 1) * DT
    loop.update(0.060, p, 300e3, 0.0, 0.1, taken=0.009)
    p += MODEL.rate(p, k, 1) * 0.040
    loop.update(0.0601, p, 300e3, 0.0, 0.0111, taken=0.049)
    assert loop.reading.detections == 0


def moving_hold(faults, at=1.0, until=None, seconds=3.0, seed=1):
    """The pressure loop on the locked plant with both set-points moving (200–400 kPa, opposite,
    0.5 Hz: the valves keep switching); ``faults`` from ``at`` to ``until`` s. Returns
    (per sample: t, bits, loop.faults), the loop."""
    plant = locked_plant(seed, 300e3, 300e3)
    loop, rows = PressureLoop(ACT, RP), []
    for i in range(int(seconds / DT)):
        t = plant.t
        if i == int(at / DT):
            plant.faults = PlantFaults(**faults)
        if until is not None and i == int(until / DT):
            plant.faults = PlantFaults()
        s = 100e3 * math.sin(math.pi * t)
        loop.set_point(300e3 + s, 300e3 - s)
        m = plant.measure()
        bits = loop.update(t, m.p1_abs - ATM, m.p2_abs - ATM, m.angle)
        plant.set_valves(bits)
        rows.append((t, bits, loop.faults))
        plant.advance(DT)
    return rows, loop


@pytest.mark.parametrize("faults", [{"pressure_bias_1_pa": 30e3}, {"pressure_bias_1_pa": -30e3},
                                    {"pressure_dropout_1": True}])
@pytest.mark.parametrize("seed", [1, 2])
def test_a_sensor_fault_is_an_error_at_once_closes_that_muscle_and_clears_when_the_reading_is_back(faults, seed):
    """Injected at 1.0 s while both muscles are regulated, cleared at 2.0 s: ERROR naming muscle 1
    within 2 ms; muscle 1's valves closed while muscle 2 is still driven; back at 2.0 s, muscle 1
    is driven again; no other check fires."""
    rows, loop = moving_hold(faults, at=1.0, until=2.0, seed=seed)
    during = [r for r in rows if 1.0 <= r[0] < 2.0]
    first = next(r for r in during if r[2])
    assert first[0] - 1.0 <= 0.002, first
    assert first[2][0][0] == "ERROR" and first[2][0][1].startswith("muscle 1: pressure reading off by")
    after = [r for r in during if r[0] >= first[0]]
    assert all(b & (M1_IN | M1_OUT) == 0 for _, b, _ in after)
    assert any(b & (M2_IN | M2_OUT) for _, b, _ in after), "muscle 2 is no longer regulated"
    assert all(f for _, _, f in after), "the fault was cleared while the reading was still off"
    back = [r for r in rows if r[0] >= 2.01]
    assert not any(f for _, _, f in back)
    assert any(b & (M1_IN | M1_OUT) for _, b, _ in back), "muscle 1 not driven again"
    assert loop.reading.detections == 1 and loop.drift.detections == 0 and loop.plausibility.trips == 0


def test_without_a_fault_the_moving_hold_sees_no_step():
    rows, loop = moving_hold({}, seconds=3.0, seed=3)
    assert loop.reading.detections == 0 and not any(f for _, _, f in rows)

