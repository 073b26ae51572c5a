"""Leak and stuck-valve detection in the valve driver's pressure loop (control/drift.py): the
closed-valve rate on hand-made series, then each fault of the simulated plant at a hold (locked
arm, simulated time: deterministic), and no false alarm over the scenarios and plants the loop
was not tuned on (headless closed loop)."""
from __future__ import annotations

import math
import random
from dataclasses import replace

import pytest
import yaml

from pam_actuator_ros.control.closed_loop import default_actuator, graph_tuning, simulate
from pam_actuator_ros.control.drift import ClosedValveDrift
from pam_actuator_ros.control.params import REGULATOR_PARAMS, chamber_model
from pam_actuator_ros.control.pressure_loop import PressureLoop
from pam_actuator_ros.control.valves import M1_IN, M1_OUT
from pam_actuator_ros.params import validate
from pam_actuator_ros.paths import config_file
from pam_actuator_ros.plant import Plant, PlantParams, load_plant_params
from pam_actuator_ros.plant.core import PlantFaults

ACT = default_actuator()
ATM = ACT.rig.atmospheric_pressure_pa
RP = validate(REGULATOR_PARAMS, {})
MODEL = chamber_model(RP, ACT.rig.rest_length_m, ATM)
DT = 0.002


def drift(**kw):
    return ClosedValveDrift(MODEL, **{"settle": 0.01, "window": 1.0, "chunk": 0.25, "z": 5.0, **kw})


@pytest.mark.core
def test_closed_valve_rate_is_the_decay_between_refills_not_the_sawtooth_mean():
    """A muscle leaking 6 kPa/s that an inlet pulse tops up by 3 kPa every 0.5 s: the mean of the
    pressure does not move, the rate between the pulses is -6 kPa/s (each interval its own
    intercept); the pulses' samples and the settle time after them do not count."""
    d, rng, p = drift(), random.Random(1), 300e3
    for i in range(1000):
        t = i * DT
        pulse = i % 250 < 3
        p += 3e3 / 3 if pulse else -6e3 * DT
        d.update(t, (1 if pulse else 0, 0), (p + rng.gauss(0, 1e3), 300e3 + rng.gauss(0, 1e3)),
                 (MODEL.volume(0.1), MODEL.volume(0.1)))
    assert d.rate(0) == pytest.approx(-6e3, abs=0.6e3)
    assert d.rate(1) is None  # noise only: not 5 standard errors clear of zero
    # muscle 2, always closed: 0.25-s chunks of 125 samples; those ending within the last 1 s are
    # chunks 3…7 (chunk k ends at sample 125k + 124, which must be ≥ 499)
    assert d.evidence(1) == (5, 625)


@pytest.mark.core
def test_motion_with_the_valves_closed_is_no_drift():
    """Closed air compressed by the muscle's contraction (polytropic, the model's own volume map)
    rises by tens of kPa: corrected for, there is no rate."""
    d, rng = drift(), random.Random(2)
    n, p0, k0 = MODEL.polytropic_index, 300e3, 0.05
    for i in range(750):
        t = i * DT
        k = k0 + 0.05 * math.sin(2 * math.pi * 0.5 * t)
        p = (p0 + ATM) * (MODEL.volume(k0) / MODEL.volume(k)) ** n - ATM
        d.update(t, (0, 0), (p + rng.gauss(0, 1e3), p0), (MODEL.volume(k), MODEL.volume(k0)))
    assert d.rate(0) is None


def locked_plant(seed: int, p1: float, p2: float, params: PlantParams | None = None) -> Plant:
    """The plant (default: the default one) with its end stops at 0 (the arm cannot move: the
    pressures are the valves' and the faults' alone), at gauge ``p1``, ``p2``."""
    plant = Plant(ACT, params or PlantParams(), seed=seed)
    plant.phi_limit = 0.0
    plant._k = plant._constants()
    plant.reset(0.0, 0.0, p1, p2)
    return plant


def hold(faults, seconds=3.0, at=1.0, set_point=300e3, seed=1, supply=None, start=None):
    """The pressure loop holding both muscles at ``set_point`` on the locked plant (its supply
    ``supply`` gauge Pa, default the model's), from ``start`` (default: at the set-point); ``faults``
    from ``at`` s. Returns (first fault (t since injection, level, message) or None, loop, bits after)."""
    params = PlantParams()
    if supply is not None:
        params = replace(params, pneumatics=replace(params.pneumatics, supply_pressure_pa=supply))
    plant = locked_plant(seed, start or set_point, start or set_point, params)
    loop = PressureLoop(ACT, RP)
    loop.set_point(set_point, set_point)
    first, bits_after = None, []
    for i in range(int(seconds / DT)):
        t = plant.t
        if i == int(at / DT):
            plant.faults = PlantFaults(**faults)
        m = plant.measure()
        bits = loop.update(t, m.p1_abs - ATM, m.p2_abs - ATM, m.angle)
        plant.set_valves(bits)
        if first is None and loop.faults:
            first = (t - at, *loop.faults[0])
        elif first is not None:
            bits_after.append(bits)
        plant.advance(DT)
    return first, loop, bits_after


@pytest.mark.core
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_small_leak_is_reported_within_2_s_and_the_loop_holds_on(seed):
    """About 5 kPa/s at 300 kPa (fault.leak_1 1.5e-11): WARN naming muscle 1 within 2 s; the
    muscle is still regulated (its inlet keeps topping it up)."""
    first, loop, after = hold({"leak_1_m3_s_pa": 1.5e-11}, seed=seed)
    assert first is not None and first[0] <= 2.0, first
    assert first[1] == "WARN" and "muscle 1: leaking" in first[2]
    assert any(b & M1_IN for b in after), "the leaking muscle was no longer regulated"
    # the rate itself, from the few closed seconds of a 3-s run (noise ±0.6 kPa/s): -3.5…-5.5 kPa/s
    assert loop.drift.rates()[0] == pytest.approx(-4.9e3, abs=2e3)


@pytest.mark.core
@pytest.mark.parametrize("faults, level, text, closed", [
    ({"leak_1_m3_s_pa": 5e-10}, "ERROR", "muscle 1: loses", 0xF),  # ~160 kPa/s: all valves closed
    # a stuck inlet: the plausibility check ("outlet open, pressure not falling") may come first
    # now that the air balance needs its loss in two stretches apart (0.31 s after, was 0.02 s)
    ({"valve_stuck_open": M1_IN}, "ERROR", ("muscle 1: gains", "muscle 1: outlet open"), M1_IN | M1_OUT),
    ({"valve_stuck_open": M1_OUT}, "ERROR", "muscle 1: loses", 0xF),
])
def test_a_large_leak_or_a_stuck_open_valve_is_an_error_and_closes_the_valves(faults, level, text, closed):
    first, loop, after = hold(faults)
    assert first is not None and first[0] <= 0.5, first
    texts = text if isinstance(text, tuple) else (text,)
    assert (first[1], any(x in first[2] for x in texts)) == (level, True), first
    # closed until the retry (2 s) re-arms the check
    assert after and all(b & closed == 0 for b in after[:int(1.5 / DT)]), sorted(set(after))


@pytest.mark.core
def test_a_supply_below_the_configured_one_is_no_lost_air():
    """Supply 550 kPa (plant_id_low's) where the model says 600, both muscles filled from 400 to a
    command of 580: the inlets stay open at 550 kPa and the model predicts 0.9 MPa/s that never
    comes. It reported "muscle 1: loses 869 kPa/s of air (… supply lost): all valves closed"."""
    first, _, _ = hold({}, seconds=5.0, set_point=580e3, supply=550e3, start=400e3)
    assert first is None, first


@pytest.mark.core
@pytest.mark.parametrize("faults", [{"valve_stuck_open": M1_OUT}, {"leak_1_m3_s_pa": 5e-10}])
def test_faults_at_a_hold_close_to_the_supply_are_still_errors(faults):
    """Held at 570 kPa, inside the band where the air balance judges no fill: a stuck-open outlet
    or a large leak is still an ERROR within 2 s (the pressure falls out of the band, or the
    closed-valve rate or the plausibility check sees it first), muscle 1's valves closed."""
    first, _, after = hold(faults, seconds=5.0, set_point=570e3)
    assert first is not None and first[0] <= 2.0, first
    assert first[1] == "ERROR" and "muscle 1" in first[2], first
    assert after and all(b & (M1_IN | M1_OUT) == 0 for b in after[:int(1.5 / DT)]), sorted(set(after))


@pytest.mark.core
def test_a_stuck_closed_inlet_is_caught_when_the_loop_asks_for_air():
    plant = locked_plant(4, 200e3, 200e3)
    plant.faults = PlantFaults(valve_stuck_closed=M1_IN)
    loop = PressureLoop(ACT, RP)
    loop.set_point(300e3, 200e3)
    faults = []
    for _ in range(int(1.0 / DT)):
        m = plant.measure()
        plant.set_valves(loop.update(plant.t, m.p1_abs - ATM, m.p2_abs - ATM, m.angle))
        faults = faults or loop.faults
        plant.advance(DT)
    assert faults and faults[0][0] == "ERROR" and "muscle 1: inlet open, pressure not rising" in faults[0][1]


def stalled(seed, faults=None, seconds=4.0, gap=0.05, hold=0.012, dt=0.001, swing=30e3):
    """The loop regulating moving set-points (±``swing``, 0.7 Hz) while its sample stream stalls
    for ``gap`` every 25-75 ms, often back to back (a receive thread starved most of the time),
    and the driver's watchdog closes the valves ``hold`` (max_open_time) into each stall, telling
    the loop as the node does. ``faults`` from 1 s. Returns the loop and its first detection
    (t, what) or None."""
    rng = random.Random(seed)
    plant = locked_plant(seed, 300e3, 300e3)
    loop = PressureLoop(ACT, RP)
    stall_at, first = 0.05, None
    while plant.t < seconds:
        if faults and plant.t >= 1.0 and plant.faults == PlantFaults():
            plant.faults = PlantFaults(**faults)
        dp = swing * math.sin(2 * math.pi * 0.7 * plant.t)
        loop.set_point(300e3 + dp, 300e3 - dp)
        if plant.t >= stall_at:
            plant.advance(hold)
            plant.set_valves(0)
            loop.wrote(plant.t, 0)
            plant.advance(gap - hold)
            stall_at += gap * (0.5 + rng.random())  # from the last stall's start: often back to back
        else:
            plant.advance(dt)
        m = plant.measure()
        plant.set_valves(loop.update(plant.t, m.p1_abs - ATM, m.p2_abs - ATM, m.angle))
        first = first or loop.drift.last
    return loop, first


@pytest.mark.core
@pytest.mark.parametrize("seed", range(8))
def test_valves_the_watchdog_closed_during_stalled_samples_are_no_leak_nor_stuck_valve(seed):
    """A starved driver: the air balance judges the valves as written, with their times. Before, it
    credited each stretch between two samples with the valve state of the stretch before (one
    sample late) and never heard of the watchdog's closing: 7 of these 8 seeds reported 'muscle N:
    gains / loses … kPa/s'. With the lag mended but the watchdog's writes ignored: 4 of 8."""
    loop, _ = stalled(seed)
    assert loop.drift.detections == 0, loop.drift.last
    assert loop.plausibility.trips == 0


@pytest.mark.core
def test_a_stuck_open_inlet_is_still_caught_through_the_stalls():
    _, first = stalled(3, faults={"valve_stuck_open": M1_IN})
    assert first is not None and "muscle 1: gains" in first[1], first
    assert first[0] <= 1.5, first  # within 0.5 s of the fault


PLANTS = (None, "plants/plant_fast_valves.yaml", "plants/plant_slow_valves.yaml", "plants/plant_id_mixed.yaml",
          "plants/plant_id_low.yaml")


def fault_free_alarms(scenario: str, plant: str | None):
    """One fault-free headless run (the graph's tuning, the `loaded` delays, a seed per plant):
    what the drift, plausibility, reading and torque checks reported, or None."""
    cp, rp, max_open = graph_tuning(config_file("sim.yaml"))
    sc = yaml.safe_load(config_file(f"scenarios/{scenario}.yaml").read_text())
    pp = load_plant_params(config_file(plant)) if plant else PlantParams()
    r = simulate(sc["events"], sc["duration"], controller_params=cp, regulator_params=rp, plant_params=pp,
                 seed=len(str(plant)), delay="loaded", max_open_time=max_open)
    loop, torque = r["pressure_loop"], r["controller"].torque_check
    if loop.drift.detections or loop.plausibility.trips or loop.reading.detections or torque.trips:
        return plant, loop.drift.last, loop.plausibility.trips, loop.reading.last, torque.trips, torque.residual
    return None


@pytest.mark.simtime
@pytest.mark.parametrize("scenario", ["default", "small_steps", "large_steps", "sines", "mixed_steps", "soft_sines"])
def test_no_false_alarm_over_the_scenarios_and_plants(scenario):
    """Fault-free runs of the headless closed loop (the graph's tuning) on every shipped scenario,
    against the default plant and four it was not tuned on, with the `loaded` delays (jitter and
    spikes, a seed per plant): neither the drift, the plausibility nor the reading check ever fires (30
    runs in all; the same without delays was checked when the thresholds were set). plant_id_low's
    supply (550 kPa for the model's 600) made large_steps, mixed_steps and soft_sines report
    "loses … kPa/s of air" until the air balance stopped judging fills close to the supply. Simulated
    time: it runs beside the real-time tests (./scripts/test's second lane), so on one core."""
    alarms = [a for a in map(fault_free_alarms, [scenario] * len(PLANTS), PLANTS) if a]
    assert not alarms


def sine_hold(seed, plant=None, leak=None, seconds=3.0, at=1.0):
    """The graph fault tests' moving target, headless: 0.05 rad plus a 2° 0.5 Hz sine as targets
    every 20 ms (test_reliability_faults.Hold), the graph's tuning, the `loaded` delays; muscle 1
    leaking ``leak`` [m³/(s·Pa)] from ``at`` s. Returns the simulate() result."""
    cp, rp, max_open = graph_tuning(config_file("sim.yaml"))
    events = [{"t": i * 0.02, "angle_deg": math.degrees(0.05) + 2.0 * math.sin(math.pi * i * 0.02)}
              for i in range(int(seconds / 0.02))]
    if leak:
        events[int(round(at / 0.02))]["faults"] = {"leak_1_m3_s_pa": leak}
    pp = load_plant_params(config_file(plant)) if plant else PlantParams()
    return simulate(events, seconds, controller_params=cp, regulator_params=rp, plant_params=pp, seed=seed,
                    delay="loaded", max_open_time=max_open)


@pytest.mark.core
@pytest.mark.parametrize("plant", [None, "plants/plant_slow_valves.yaml", "plants/plant_id_mixed.yaml"])
@pytest.mark.parametrize("leak", [1.5e-11, 3e-11])  # about 5 and 10-16 kPa/s
def test_a_small_leak_on_a_moving_target_is_reported_within_2_s(leak, plant):
    """The valves switch all the time on a moving target, so the closed intervals are short: the
    leak is still reported (WARN, muscle 1) within 2 s, the muscle still regulated in the sine
    period after it (its inlet opens in the half where muscle 1 fills), reported once, and the same
    run without the leak reports nothing. (The real-time graph's version of this case,
    test_plant_fault[leak_1_small], depends on the host: see there.)"""
    seed = 3 + int(leak * 1e12) + len(str(plant))
    clean = sine_hold(seed, plant, seconds=5.0)["pressure_loop"].drift
    assert clean.detections == 0, clean.last
    r = sine_hold(seed, plant, leak, seconds=5.0)
    d = r["pressure_loop"].drift
    assert d.first and 1.0 <= d.first[0] <= 3.0 and "muscle 1: leak" in d.first[1], d.first
    assert d.detections == 1  # one leak, one WARN: it stands while the evidence comes and goes (was 12)
    after = (r["t"] > d.first[0]) & (r["t"] <= d.first[0] + 2.0)
    assert any(v & M1_IN for v in r["valves"][after]), "the leaking muscle was no longer regulated"


@pytest.mark.core
@pytest.mark.parametrize("faults", [{"valve_stuck_open": M1_OUT}, {"valve_stuck_open": M1_IN}])
def test_a_command_timeout_does_not_clear_a_fault_that_closed_valves(faults):
    """A stuck valve is the hardware's state, not the loop's: the loop's reset at a command timeout
    keeps the ERROR and its valves closed until the retry (seen in a fresh-clone run on a loaded
    host: the graph drove muscle 1's inlet again 0.1-0.6 s after 'muscle 1: loses … all valves
    closed'); the operator's re-arm (configure) clears it."""
    first, loop, _ = hold(faults, seconds=1.5)
    assert first is not None and first[1] == "ERROR", first
    shut = M1_IN | M1_OUT if faults["valve_stuck_open"] == M1_IN else 0xF
    loop.reset()  # the command timeout
    loop.set_point(400e3, 200e3)  # commands again: asks for air in muscle 1
    t = 2.0
    bits = [loop.update(t + i * DT, 250e3, 300e3, 0.0) for i in range(100)]
    assert all(b & shut == 0 for b in bits), sorted(set(bits))
    assert loop.faults and loop.faults[0][0] == "ERROR"
    loop.reset(rearm=True)
    loop.set_point(400e3, 200e3)
    assert loop.update(t + 0.3, 250e3, 300e3, 0.0) & M1_IN  # re-armed: driven again


@pytest.mark.core
@pytest.mark.parametrize("faults, text", [({"valve_stuck_open": M1_IN}, "muscle 1"),
                                          ({"leak_1_m3_s_pa": 1.5e-11}, "muscle 1: leaking")])
def test_faults_are_detected_through_command_timeouts_every_200_ms(faults, text):
    """On a loaded host the controller's commands came late (> 100 ms) again and again, and the
    driver's reset at each timeout restarted the checks: in a fresh-clone run neither a stuck-open
    inlet nor a small leak was reported within 8 s. The checks' window now survives the reset (the
    valves as written say what they did meanwhile). With timeouts every 200 ms a stuck inlet is
    caught here; restarting the window at each reset, it was not. The small leak is caught either
    way here, so what hid it in the graph is not shown by this test."""
    plant = locked_plant(5, 300e3, 300e3)
    loop = PressureLoop(ACT, RP)
    loop.set_point(300e3, 300e3)
    first = None
    for i in range(int(3.0 / DT)):
        if i == int(0.5 / DT):
            plant.faults = PlantFaults(**faults)
        if i % int(0.2 / DT) == 0 and i:  # a command timeout, then commands again
            loop.reset()
            loop.wrote(plant.t, 0)
            loop.set_point(300e3, 300e3)
        m = plant.measure()
        plant.set_valves(loop.update(plant.t, m.p1_abs - ATM, m.p2_abs - ATM, m.angle))
        first = first or (loop.faults[0] if loop.faults else None)
        plant.advance(DT)
    assert first is not None and text in first[1], first


def test_the_driver_reads_the_loop_for_its_diagnostics_under_the_lock():
    """The CAN thread updates the pressure loop while the executor builds the diagnostics: the drift
    check's intervals read mid-update raised 'deque mutated during iteration' and ended the valve
    driver's process (a fresh-clone run). The diagnostics read the loop under the driver's lock."""
    import threading
    import types

    from pam_actuator_ros.nodes.valve_driver import ValveDriver
    _, loop, _ = hold({}, seconds=0.5)
    lock = threading.Lock()
    rates = loop.drift.rates

    def locked_rates():
        assert lock.locked(), "the drift check read without the driver's lock"
        return rates()
    loop.drift.rates = locked_rates
    fake = types.SimpleNamespace(loop=loop, _lock=lock, pressure_mode=True)
    vals, faults = ValveDriver._loop_values(fake)
    assert "closed_valve_rate_m1_kpa_s" in vals and faults == []


def unanswered_writes(stuck: bool, open_s=0.04, seconds=4.0):
    """The drift check at a hold, pressures steady (noise 1 kPa): muscle 1's inlet is written open
    for ``open_s`` every 0.5 s from 1.5 s, or (not ``stuck``) once at 1.5 s, and its pressure never
    moves. Once: a write the plant took late or not at all (a starved CAN bridge or plant process:
    in the real-time graph beside two CPU hogs, an inlet written open for 26 ms whose pressure did
    not move, then "muscle 1: loses … kPa/s"). Every 0.5 s: air that goes elsewhere all along.
    Returns the check's first detection (t, what) or None."""
    rng = random.Random(1)
    check = PressureLoop(ACT, RP).drift
    k = float(ACT.contractions(0.0)[0])
    opens = [1.5 + 0.5 * j for j in range(int((seconds - 1.5) / 0.5) + 1)] if stuck else [1.5]
    t, state = 0.0, 0
    while t < seconds:
        want = 1 if any(t0 <= t < t0 + open_s for t0 in opens) else 0
        if want != state:
            check.wrote(t, (want, 0))
            state = want
        check.update(t, (state, 0), (300e3 + rng.gauss(0, 1e3), 300e3 + rng.gauss(0, 1e3)), (k, k))
        if check.last is not None:
            return check.last
        t += DT
    return None


@pytest.mark.core
def test_one_write_the_plant_did_not_answer_is_no_leak_but_air_lost_all_along_is():
    """The air balance credits a write from when it was written. One unanswered 40-ms inlet write
    is about 80 kPa of air the balance cannot find, in one stretch of its window: before an ERROR
    also needed the loss in two stretches 0.1 s apart (AirBalance.recent), this raised "muscle 1:
    loses … kPa/s … all valves closed" (the real-time graph beside two CPU hogs: 9 and 15 such
    ERRORs in two 20-s demos, processes configuration)."""
    assert unanswered_writes(stuck=False) is None
    first = unanswered_writes(stuck=True)
    assert first is not None and "muscle 1: loses" in first[1], first
