"""Bus and plant faults injected into the running graph (composed configuration: valve_driver +
sensor_bridge + simulated_plant in one process on a python-can `virtual` bus, plus
stiffness_manager, feedforward and position_controller) through simulated_plant's run-time
``fault.*`` parameters, while a moving set-point (2° at 0.5 Hz) keeps the valves switching.

What each fault does in the plant -> how it is detected -> the handling -> the recovery:

- heartbeat_silence io/encoder/both: a device's heartbeat stops (PDOs go on) -> valve_driver ERROR
  "no heartbeat from io (0x10)" -> all valves closed (the driver writes 0) -> heartbeat back: OK.
- malformed_pdo pressure/encoder: the TPDO goes out 3 bytes long -> sensor_bridge bad_length up,
  stale -> ERROR, controller ERROR -> no samples or no commands: the driver closes all valves ->
  correct frames: OK.
- encoder_loss: encoder unplugged (no heartbeat, no PDO) -> sensor_bridge stale, controller
  "joint_states stale", valve_driver "no heartbeat from encoder" -> all closed -> it boots, the
  master starts it: OK.
- pressure_dropout_1: the transducer reads raw 0 -> the driver's plausibility check "pressure not
  following valves (muscle 1)", or the air balance first ("muscle 1: loses …", all valves closed)
  -> muscle 1 (all) valves closed -> re-armed after plausibility.retry.
- pressure_bias_1 (+30 kPa): position_controller's torque check "the arm's motion contradicts the
  pressure readings" -> ERROR, no pressure commands, all valves closed (the driver's command
  timeout) -> bias off: the controller starts again. (The driver's reading-step check, which sees
  a bias arrive, is off over the virtual bus in real time: the samples' times are not known; it is
  asserted in lockstep, test_lockstep.py, and headless, test_control_reading.py.)
- valve_stuck_open m1 inlet: the closed-valve drift "muscle 1: gains ... (inlet stuck open)" or the
  plausibility "outlet open, pressure not falling" -> muscle 1 valves closed -> stuck off: regulates.
- valve_stuck_open m1 outlet: "muscle 1: loses ... air the valves do not explain" -> ERROR, all
  valves closed -> stuck off: regulates.
- leak_1 3e-11 (about 10-16 kPa/s at the hold): "muscle 1: leaking" WARN, muscle 1 still
  regulated; leak_1 5e-10 (about 150 kPa/s): ERROR, all valves closed -> leak off: OK. The small
  leak is judged here only while the arm follows the sine: beside host steal the real-time graph
  rang (the arm swinging 9-17° on the 4° sine, muscle 1's valves open 50-60 % of the time), which
  leaves the closed-valve check 3-4 samples per closed interval and no evidence (two fresh-clone
  runs missed it so). The requirement is asserted headless on the same moving target
  (test_control_drift.py, deterministic).
- supply_loss: an open inlet drains -> plausibility "inlet open, pressure not rising", or the air
  balance "loses … (large leak, outlet stuck open or supply lost)", whichever comes first -> their (all) valves
  closed -> re-armed after plausibility.retry (2 s).

Each fault the valve driver reports leaves its fault trace (the pressure samples and valve writes
of the last 2 s, control/fault_trace.py) beside the graph's logs, and a replay of its first trace
through a fresh pressure loop (its drift and plausibility checks) finds a detection again: the file
holds what the detection rested on.

Safety invariants checked for every fault: no inlet+outlet overlap in what the driver writes
(valves/state; on the plant's sim/valve_outputs too unless a valve is stuck — a stuck valve is
itself an "overlap" of the hardware), no pressure set-point above p_max (position_controller's
p1/p2_set_point_kpa_gauge; the driver clamps what it receives too). No tracking accuracy is
asserted; the detection times are printed (they are asserted on simulated time, headless, in
test_control_drift.py and test_control_reading.py).
"""
from __future__ import annotations

import math
import os
import time

import pytest
import rclpy  # noqa: E402,F401  (a missing ROS install fails here, never skips)
import yaml
from _infra import FAST_STATUS, domain_id, ready, rebuild_after_failure  # noqa: E402

from pam_actuator_ros.bringup import NodeGraph  # noqa: E402
from pam_actuator_ros.control.closed_loop import default_actuator  # noqa: E402
from pam_actuator_ros.control.fault_trace import read_csv, replay  # noqa: E402
from pam_actuator_ros.control.params import REGULATOR_PARAMS  # noqa: E402
from pam_actuator_ros.control.pressure_loop import PressureLoop  # noqa: E402
from pam_actuator_ros.params import validate  # noqa: E402
from pam_actuator_ros.paths import config_file  # noqa: E402
from pam_actuator_ros.reliability.analysis import M1_IN, M1_OUT, overlaps  # noqa: E402
from pam_actuator_ros.reliability.probe import GraphProbe  # noqa: E402

P_MAX_KPA = 600.0  # rig.yaml p_max (gauge)
HOLD_ANGLE = 0.05  # rad
NODES = ("composed_rig", "stiffness_manager", "feedforward", "position_controller")
FAULT_DEFAULTS = {"fault.heartbeat_silence": "none", "fault.malformed_pdo": "none", "fault.encoder_loss": False,
                  "fault.pressure_dropout_1": False, "fault.pressure_bias_1": 0.0, "fault.valve_stuck_open": 0,
                  "fault.leak_1": 0.0, "fault.supply_loss": False}
RESULTS: dict = {}


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    os.environ["ROS_DOMAIN_ID"] = str(domain_id("reliability_faults", module=True))
    g = NodeGraph(config_file("sim.yaml"), nodes=NODES, bridge=False,
                  # statuses at 5 Hz: the checks wait for a report after each injection and recovery
                  overlay={"can.interface": "virtual", "can.channel": "pam_faults", **FAST_STATUS},
                  log_dir=tmp_path_factory.mktemp("graph"))
    g.start()
    probe = GraphProbe(name="faults_probe")
    try:
        yield g, probe
    finally:
        probe.close()
        g.stop()
        print("\n[faults] summary:")
        for k, v in RESULTS.items():
            print(f"  {k}: {v}")


class Hold:
    """Publishes the target every 20 ms: ``angle`` plus a 2° sine at 0.5 Hz. A constant hold may sit
    inside the regulators' band and open no valve at all, so "all closed" would prove nothing; the
    moving target keeps the valves switching until a fault closes them."""

    def __init__(self, probe, angle=HOLD_ANGLE, amplitude=math.radians(2.0), frequency=0.5):
        self.probe, self.angle, self._next = probe, angle, 0.0
        self.amplitude, self.frequency = amplitude, frequency

    def __call__(self, now):
        if now >= self._next:
            self._next = now + 0.02
            self.probe.target(self.angle + self.amplitude * math.sin(2 * math.pi * self.frequency * now))


def assert_switching(probe, each, seconds=1.0):
    """Before a fault: the valves do switch (so the closed outputs after it mean something)."""
    t = time.monotonic()
    probe.spin_for(seconds, each=each)
    opened = [b for ts, b in probe.valves if ts > t and b]
    assert len(opened) >= 2, f"no valve switching on the moving target before the fault: {probe.valves[-10:]}"


# a valve opens at this |set-point − pressure| (the shipped default; sim.yaml keeps it)
REGULATOR_BAND_KPA = next(p.default for p in REGULATOR_PARAMS if p.name == "regulator.on_threshold") / 1e3


def unmet_demand_kpa(probe, since):
    """Largest |pressure command − true muscle pressure| since ``since`` (each command against the
    latest ground-truth sample of its muscle): what the controller asks for and the closed valves
    do not give. Above the regulator's band, a working pressure loop would open a valve."""
    worst, latest = 0.0, {}
    events = sorted([(t, 0, m, v) for t, m, v in probe.pressures if t >= since - 0.05]
                    + [(t, 1, m, v) for t, m, v in probe.pressure_commands if t >= since])
    for t, is_cmd, m, v in events:
        if not is_cmd:
            latest[m] = v
        elif m in latest and t >= since:
            worst = max(worst, abs(v - latest[m]) / 1e3)
    return worst


def running(probe, since):
    """valve_driver driving, sensor_bridge and position_controller OK, all reported after ``since``."""
    def ok():
        d = probe.diag
        vd, sb, pc = d.get("valve_driver"), d.get("sensor_bridge"), d.get("position_controller")
        return bool(vd and sb and pc and min(vd[3], sb[3], pc[3]) > since and vd[0] == 0 and "regulating" in vd[1]
                    and sb[0] <= 1 and pc[0] == 0)
    return ok


def status(probe):
    return {k: v[:2] for k, v in probe.diag.items()}


def wait_running(probe, hold, timeout=40.0):
    t0 = time.monotonic()
    ready(probe.spin_until(running(probe, t0), timeout, each=hold), f"loop not running: {status(probe)}")
    return time.monotonic() - t0


@pytest.fixture(autouse=True)
def graph_intact(request, graph):
    """A failed test that broke the module's graph fails alone: the graph is rebuilt after it."""
    yield
    rebuild_after_failure(request, *graph)


@pytest.fixture(autouse=True)
def faults_cleared(graph):
    """Whatever a test leaves behind (a failed assert midway), the next test and a rerun start
    with no fault injected."""
    yield
    if INJECTED["on"]:  # the test did not get to its own clear()
        try:
            clear(graph[1])
        except (AssertionError, TimeoutError) as e:
            print(f"\n[faults] clearing after the test failed: {e}")


INJECTED = {"on": False}


def inject(probe, **faults):
    INJECTED["on"] = True
    res = probe.set_params("simulated_plant", **{f"fault.{k}": v for k, v in faults.items()})
    assert all(ok for ok, _ in res), res
    return time.monotonic()


def clear(probe):
    res = probe.set_params("simulated_plant", **FAULT_DEFAULTS)
    assert all(ok for ok, _ in res), res
    INJECTED["on"] = False
    return time.monotonic()


def diag_float(probe, node, key):
    try:
        return float(probe.diag_value(node, key))
    except (TypeError, ValueError):
        return math.nan


class SetPointWatch:
    """Tracks the largest pressure set-point position_controller reports."""

    def __init__(self, probe):
        self.probe, self.max_kpa, self._seen = probe, 0.0, 0.0

    def __call__(self, now):
        d = self.probe.diag.get("position_controller")
        if d and d[3] > self._seen:
            self._seen = d[3]
            for k in ("p1_set_point_kpa_gauge", "p2_set_point_kpa_gauge"):
                v = diag_float(self.probe, "position_controller", k)
                if math.isfinite(v):
                    self.max_kpa = max(self.max_kpa, v)


def each_of(*fns):
    def f(now):
        for fn in fns:
            fn(now)
    return f


def check_invariants(probe, since, watch, stuck=False):
    written = [(t, b) for t, b in probe.valve_state if t >= since]
    assert not overlaps(written), f"valve driver wrote inlet+outlet: {overlaps(written)[:5]}"
    if not stuck:
        truth = [(t, b) for t, b in probe.valves if t >= since]
        assert not overlaps(truth), f"inlet+outlet on sim/valve_outputs: {overlaps(truth)[:5]}"
    assert watch.max_kpa <= P_MAX_KPA + 1e-6, f"pressure set-point {watch.max_kpa} kPa above p_max"


def closed_since(probe, t):
    """The plant's outputs are 0 in every sample from t on (and at least one sample exists)."""
    s = [b for ts, b in probe.valves if ts >= t]
    return bool(s) and not any(s)


def first_closed_ms(probe, t_inj):
    """ms from the injection to the first all-closed sample on sim/valve_outputs."""
    t = next((t for t, b in probe.valves if t > t_inj and b == 0), None)
    return None if t is None else round((t - t_inj) * 1e3, 1)


def driving_again(probe, hold, each, step=0.05, timeout=10.0) -> bool:
    """After a recovery the loop must drive the valves again: a hold within the regulators'
    band may need no valve at all, so move the target by ``step`` rad and wait for openings."""
    t = time.monotonic()
    hold.angle += step
    return probe.spin_until(lambda: valve_activity(probe, t), timeout, each=each)


def valve_activity(probe, since):
    return any(b for t, b in probe.valves if t > since)


@pytest.mark.parametrize("device", ["io", "encoder", "both"])
def test_heartbeat_silence(graph, device):
    """A device whose heartbeat stops: valve_driver ERROR naming it, all valves closed;
    heartbeat back → OK and driving again."""
    g, probe = graph
    hold, watch = Hold(probe), SetPointWatch(probe)
    each = each_of(hold, watch)
    wait_running(probe, hold)
    assert_switching(probe, each)
    t_inj = inject(probe, heartbeat_silence=device)
    names = {"io": ["io (0x10)"], "encoder": ["encoder (0x20)"], "both": ["io (0x10)", "encoder (0x20)"]}[device]

    def detected():
        d = probe.diag.get("valve_driver")
        return bool(d and d[3] > t_inj and d[0] == 2 and all(n in d[1] for n in names))
    assert probe.spin_until(detected, 10, each=each), f"not reported: {status(probe)}"
    t_det = probe.diag["valve_driver"][3]
    probe.spin_for(0.3, each=each)
    t_check = time.monotonic()
    # a whole period of the moving target: over half a second near its turning point the demand
    # had grown to 5.2 kPa only (a run of the suite), over a period it sweeps the whole ±2°
    probe.spin_for(1.0 / hold.frequency, each=each)
    assert closed_since(probe, t_check), f"valves not closed: {probe.valves[-10:]}"
    # the sensors still report and the controller still asks for a change: closed despite a demand
    demand = unmet_demand_kpa(probe, t_check)
    # (a fresh-clone run beside two CPU hogs once saw 0.0 kPa here for `both`, not reproduced alone
    # in 2 tries beside hogs: the message now says whether commands and ground truth were there)
    assert demand > 2 * REGULATOR_BAND_KPA, (
        f"no unmet pressure demand while closed ({demand:.1f} kPa; since the check "
        f"{sum(1 for t, *_ in probe.pressure_commands if t >= t_check)} pressure commands and "
        f"{sum(1 for t, *_ in probe.pressures if t >= t_check)} true pressures received): {status(probe)}")
    msg = probe.diag["valve_driver"][1]
    clear(probe)
    rec = wait_running(probe, hold)
    assert driving_again(probe, hold, each), "no valve activity after recovery"
    check_invariants(probe, t_inj, watch)
    RESULTS[f"heartbeat_silence={device}"] = {"all_closed_after_ms": first_closed_ms(probe, t_inj),
                                              "unmet_demand_kpa": round(demand, 1),
                                              "reported_after_s": round(t_det - t_inj, 2), "message": msg,
                                              "recovery_s": round(rec, 2)}
    print(f"\n[fault] heartbeat_silence={device}: {RESULTS[f'heartbeat_silence={device}']}")
    g.check_alive()


@pytest.mark.parametrize("kind", ["pressure", "encoder"])
def test_malformed_pdo(graph, kind):
    """A device sending its sensor TPDO with the wrong length: every frame counted as bad_length
    by sensor_bridge and dropped; without valid data it goes stale (ERROR), the controller closes
    all valves; correct frames again → OK."""
    g, probe = graph
    hold, watch = Hold(probe), SetPointWatch(probe)
    each = each_of(hold, watch)
    wait_running(probe, hold)
    assert_switching(probe, each)
    bad0 = diag_float(probe, "sensor_bridge", "bad_length")
    t_inj = inject(probe, malformed_pdo=kind)

    def detected():
        sb, pc = probe.diag.get("sensor_bridge"), probe.diag.get("position_controller")
        return bool(sb and pc and sb[3] > t_inj and pc[3] > t_inj and sb[0] == 2 and pc[0] == 2
                    and diag_float(probe, "sensor_bridge", "bad_length") > bad0 + 10)
    assert probe.spin_until(detected, 10, each=each), f"not reported: {status(probe)}"
    t_det = time.monotonic()
    t_check = time.monotonic()
    probe.spin_for(0.5, each=each)
    assert closed_since(probe, t_check), f"valves not closed: {probe.valves[-10:]}"
    bad = diag_float(probe, "sensor_bridge", "bad_length") - bad0
    msgs = (probe.diag["sensor_bridge"][1], probe.diag["position_controller"][1])
    clear(probe)
    rec = wait_running(probe, hold)
    assert driving_again(probe, hold, each), "no valve activity after recovery"
    check_invariants(probe, t_inj, watch)
    RESULTS[f"malformed_pdo={kind}"] = {"all_closed_after_ms": first_closed_ms(probe, t_inj),
                                        "reported_within_s": round(t_det - t_inj, 2), "bad_length": int(bad),
                                        "messages": msgs, "recovery_s": round(rec, 2)}
    print(f"\n[fault] malformed_pdo={kind}: {RESULTS[f'malformed_pdo={kind}']}")
    g.check_alive()


def test_encoder_loss(graph):
    """Encoder unplugged: joint_states go stale → position_controller ERROR, valves closed;
    valve_driver reports the silent encoder. Plugged back: it boots, the master starts it, the
    loop restarts from the measured state."""
    g, probe = graph
    hold, watch = Hold(probe), SetPointWatch(probe)
    each = each_of(hold, watch)
    wait_running(probe, hold)
    assert_switching(probe, each)
    t_inj = inject(probe, encoder_loss=True)

    def detected():
        pc, vd = probe.diag.get("position_controller"), probe.diag.get("valve_driver")
        return bool(pc and vd and pc[3] > t_inj and vd[3] > t_inj and pc[0] == 2 and "joint_states stale" in pc[1]
                    and vd[0] == 2 and "encoder" in vd[1])
    assert probe.spin_until(detected, 10, each=each), f"not reported: {status(probe)}"
    t_det = time.monotonic()
    t_check = time.monotonic()
    probe.spin_for(0.5, each=each)
    assert closed_since(probe, t_check), f"valves not closed: {probe.valves[-10:]}"
    msgs = {n: probe.diag[n][1] for n in ("sensor_bridge", "position_controller", "valve_driver")}
    clear(probe)
    rec = wait_running(probe, hold)
    assert driving_again(probe, hold, each), "no valve activity after recovery"
    check_invariants(probe, t_inj, watch)
    RESULTS["encoder_loss"] = {"all_closed_after_ms": first_closed_ms(probe, t_inj),
                               "reported_within_s": round(t_det - t_inj, 2), "messages": msgs,
                               "recovery_s": round(rec, 2)}
    print(f"\n[fault] encoder_loss: {RESULTS['encoder_loss']}")
    g.check_alive()


def swing_deg(probe, since):
    """Peak to peak of the true angle since ``since`` [°]."""
    a = [x for t, x in probe.angle if t > since]
    return math.degrees(max(a) - min(a)) if a else math.nan


def reported(probe, since, level, tag, node="valve_driver"):
    """``node`` reports ``level`` (1 WARN, 2 ERROR) with ``tag`` (or one of a tuple of them) in its
    message, after ``since``."""
    tags = tag if isinstance(tag, tuple) else (tag,)

    def f():
        vd = probe.diag.get(node)
        return bool(vd and vd[3] > since and vd[0] == level and any(t in vd[1] for t in tags))
    return f


ALL = 0xF
# faults whose detection needs the arm to follow the moving target: the small leak closed intervals
# long enough for the closed-valve rate. Judged only when the true angle's swing stays within this
# [°]. (The bias was one until the torque check judged the moving arm too: beside two CPU hogs the
# arm swung 25° and its still-arm check saw no sample in 8 s, fresh-clone run LE.)
NEEDS_A_HELD_TARGET, HELD_SWING_DEG = {"leak_1_small"}, 8.0  # twice the Hold's 4° peak to peak
M1 = M1_IN | M1_OUT
# fault -> (parameters, level and message part the valve driver (or the node named third) must
# report or None where detection is not asserted, the valve bits that must then stay closed (None:
# the muscle is still regulated), stuck: a valve of the hardware itself is open whatever is written)
PLANT_FAULTS = {
    # the plausibility (the inlet open, no rise), or the air balance first ("loses": all closed)
    "pressure_dropout_1": ({"pressure_dropout_1": True}, (2, ("pressure not following valves (muscle 1",
                                                               "muscle 1: loses")), M1, False),
    # the plausibility (0.3 s of open inlet, no rise) or the air balance (the open inlets lose air), whichever first
    "supply_loss": ({"supply_loss": True}, (2, ("pressure not following valves", "supply lost")), None, False),
    "valve_stuck_open_m1_inlet": ({"valve_stuck_open": M1_IN}, (2, "muscle 1"), M1, True),
    "valve_stuck_open_m1_outlet": ({"valve_stuck_open": M1_OUT}, (2, "muscle 1: loses"), ALL, True),
    "leak_1_small": ({"leak_1": 3e-11}, (1, "muscle 1: leaking"), None, False),
    "leak_1_large": ({"leak_1": 5e-10}, (2, "muscle 1"), ALL, False),
    "pressure_bias_1": ({"pressure_bias_1": 30e3}, (2, "contradicts the pressure readings", "position_controller"),
                        ALL, False),
}


_VD = yaml.safe_load(config_file("sim.yaml").read_text())["/**/valve_driver"]["ros__parameters"]
RP = validate(REGULATOR_PARAMS, {p.name: _VD[p.name] for p in REGULATOR_PARAMS if p.name in _VD})  # the driver's


@pytest.mark.parametrize("name", list(PLANT_FAULTS))
def test_plant_fault(graph, name):
    """Inject a plant fault while holding a moving set-point; see the table in the module docstring."""
    g, probe = graph
    faults, expect, closed, stuck = PLANT_FAULTS[name]
    hold, watch = Hold(probe), SetPointWatch(probe)
    each = each_of(hold, watch)
    wait_running(probe, hold)
    assert_switching(probe, each)
    traces_before = set(g.log_dir.glob("fault_trace_*.csv"))
    t_inj = inject(probe, **faults)
    det = probe.spin_until(reported(probe, t_inj, *expect), 8, each=each) if expect else False
    t_det = time.monotonic()
    msgs = {n: probe.diag[n][1] for n in ("sensor_bridge", "position_controller", "valve_driver")}
    res = {"detected": det, "reported_within_s": round(t_det - t_inj, 2) if det else None, "messages": msgs}
    if expect:
        vd = probe.diag.get("valve_driver", (0, "", {}, 0))[2]  # what the drift check saw, for a miss
        seen = {k: vd.get(k) for k in ("closed_valve_rate_m1_kpa_s", "closed_valve_rate_m2_kpa_s", "closed_samples_m1",
                                       "drift_detections", "reading_steps", "valve_openings_m1", "valve_openings_m2")}
        swing = res["arm_swing_deg"] = round(swing_deg(probe, t_inj), 1)
        if not det and name in NEEDS_A_HELD_TARGET and swing > HELD_SWING_DEG:
            expect = None  # not judged: the loop was not holding the moving target (module docstring)
            res["not_judged"] = f"the arm swung {swing:.1f}° peak to peak on the 4° sine; drift check saw {seen}"
        else:
            assert det, f"{name} not reported as {expect} (arm swing {swing:.1f}°): {msgs}; valve_driver saw {seen}"
    if expect and (len(expect) < 3 or expect[2] == "valve_driver"):  # the driver's own report: its trace
        def new_traces():
            return sorted(set(g.log_dir.glob("fault_trace_*.csv")) - traces_before,
                          key=lambda f: int(f.stem.rsplit("_", 1)[1]))  # the driver's count: oldest first
        probe.spin_until(lambda: new_traces(), 1.0, each=each)
        assert new_traces(), f"{name}: no fault trace in {g.log_dir}"
        # what the driver found, found again from the file alone (its drift or plausibility check)
        rows = read_csv(new_traces()[0])
        res["trace_rows"] = len(rows)
        again = replay(rows, PressureLoop(default_actuator(), RP))
        res["replayed"] = again[0][1] if again else None
        assert again, f"{name}: the replay of {new_traces()[0].name} ({len(rows)} rows) found nothing"
    if expect:
        t_check = time.monotonic() + 0.1  # what was written before the report arrived has passed
        probe.spin_for(0.6, each=each)
        after = [b for t, b in probe.valve_state if t > t_check]
        if closed is not None:  # closed in what the driver writes, until the retry
            res["closed_valves_after"] = sorted({b & closed for b in after})
            assert after and res["closed_valves_after"] == [0], f"valves still driven after the report: {res}"
        elif name.startswith("leak"):  # a leak the loop holds: muscle 1 is still topped up
            # its inlet opens in the half of the sine where muscle 1 fills: wait up to one whole
            # period (0.6 s in the other half saw none, fresh-clone run BA)
            topped = probe.spin_until(lambda: any(b & M1_IN for t, b in probe.valve_state if t > t_check),
                                      1.0 / hold.frequency + 0.5, each=each)
            assert topped, f"the leaking muscle is no longer regulated: {res}"
    else:
        probe.spin_for(1.0, each=each)
    res["angle_deg_at_end"] = round(math.degrees(probe.angle[-1][1]), 2) if probe.angle else None
    clear(probe)
    rec = wait_running(probe, hold, timeout=40)
    assert driving_again(probe, hold, each), "no valve activity after recovery"
    res["recovery_s"] = round(rec, 2)
    res["max_pressure_set_point_kpa"] = round(watch.max_kpa, 1)
    RESULTS[name] = res
    print(f"\n[fault] {name}: {res}")
    check_invariants(probe, t_inj, watch, stuck=stuck)
    g.check_alive()
