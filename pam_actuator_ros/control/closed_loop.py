"""Headless closed loop: stiffness manager → feed-forward → controller → simulated plant, in
pure Python, faster than real time. For tuning, tests and quick metrics.

``simulate(events, duration)`` takes the demo scenario's event list (angle_deg, stiffness,
method, payload_kg, sine{amplitude_deg, frequency_hz, offset_deg, duration}) and returns the
time series; ``segment_metrics(result)`` evaluates each event's segment like the demo does
(ground truth angle, stiffness from true pressures and angle via the model).

The loop is split as in the node graph: the valve driver's pressure loop (``PressureLoop``) acts
on each pressure sample after the *inner* delay (the PDO's CAN hop to the driver) and its valve
outputs reach the valves after the *write* delay (the RPDO's hop back; none unless the model has
one); the
position controller (``Controller``) acts on each sample after the *outer* sensor-path delay
(sensor_bridge → ROS → position_controller), and its pressure set-points reach the driver after the
outer command-path delay. ``delay=`` (default None: no delay anywhere) picks a ``DelayModel``; all
paths are FIFO, so a spike also holds up what queues behind it, as a busy DDS/CAN path does.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np

from ..params import validate
from ..scenario.scenario import EVENT_KEYS
from .controller import Controller
from .feedforward import FeedForward
from .params import CONTROLLER_PARAMS, FEEDFORWARD_PARAMS, REGULATOR_PARAMS, STIFFNESS_PARAMS
from .stiffness import StiffnessManager


@dataclass(frozen=True)
class PathDelay:
    """One transport path: fixed part + lognormal jitter (median, sigma) + rare spikes (scheduler
    preemption on a loaded machine: probability per message, uniform in [spike_min, spike_max])."""

    fixed_s: float = 0.0
    jitter_median_s: float = 0.0
    jitter_sigma: float = 0.6
    spike_prob: float = 0.0
    spike_min_s: float = 0.010
    spike_max_s: float = 0.020

    def sample(self, rng: random.Random) -> float:
        d = self.fixed_s
        if self.jitter_median_s > 0.0:
            d += self.jitter_median_s * math.exp(self.jitter_sigma * rng.gauss(0.0, 1.0))
        if self.spike_prob > 0.0 and rng.random() < self.spike_prob:
            d += rng.uniform(self.spike_min_s, self.spike_max_s)
        return d


@dataclass(frozen=True)
class DelayModel:
    """Outer loop: sensor path (plant sample → position controller) and command path (controller →
    valve driver); inner loop: ``inner`` (pressure PDO → driver) and ``write`` (the driver's valve
    outputs → I/O module; None: at once). The driver measures the first (the sample's age), not
    the second: a write that dwells lengthens a pulse. ``seed`` makes the delays reproducible
    (independent of the plant's noise)."""

    sensor: PathDelay = field(default_factory=PathDelay)
    command: PathDelay = field(default_factory=PathDelay)
    inner: PathDelay = field(default_factory=PathDelay)
    seed: int = 0
    write: PathDelay | None = None

    def total_stats(self, n: int = 20000) -> dict:
        """Median/p99/max [s] of the outer loop's sensor+command delay (Monte Carlo, for reports)."""
        rng = random.Random(self.seed + 12345)
        d = np.array([self.sensor.sample(rng) + self.command.sample(rng) for _ in range(n)])
        return {"median_s": float(np.median(d)), "p99_s": float(np.percentile(d, 99)), "max_s": float(d.max())}


def _paths(fixed, median, prob=0.0, lo=0.010, hi=0.020, inner=None):
    p = PathDelay(fixed, median, 0.6, prob, lo, hi)
    return {"sensor": p, "command": p, "inner": inner or PathDelay(0.0003, 0.0002)}


_BRIDGE_HOP = PathDelay(0.0003, 0.0003, 0.6, 0.02, 0.003, 0.015)

#: named delay scenarios (outer totals are sensor + command; see DelayModel.total_stats). The
#: inner CAN hop: ~0.5 ms, with rare stalls of the driver's receive thread on a loaded host
DELAY_SCENARIOS = {
    "none": {},
    # the measured node graph on the loaded 2-core machine: total median ≈ 3 ms, p99 ≈ 10-15 ms
    "graph": _paths(0.0005, 0.001, 0.008, 0.004, 0.015),
    # the tuning target: total median ≈ 5 ms, p99 ≈ 15 ms
    "target": _paths(0.0012, 0.0012, 0.012, 0.005, 0.015),
    # graceful degradation: target + 20-30 ms spikes on 1.5 % of the messages
    "spikes": _paths(0.0012, 0.0012, 0.015, 0.020, 0.030),
    # the demo's graph on the shared 2-core VM with host CPU steal (sensor→valve p99 15-40 ms):
    # 10-40 ms spikes on 3 % of the messages of each path, and 2-10 ms stalls of the CAN hop
    "loaded": _paths(0.0008, 0.0015, 0.03, 0.010, 0.040, PathDelay(0.0003, 0.0003, 0.6, 0.005, 0.002, 0.010)),
    # the processes graph's websocket CAN bridge, both ways (the driver's inner latency there: p50
    # 0.4 ms, p99 7 ms): 3-15 ms dwells on 2 % of the frames, the valve writes' too
    "bridge": {**_paths(0.0005, 0.001, 0.008, 0.004, 0.015, _BRIDGE_HOP), "write": _BRIDGE_HOP},
}


def delay_model(spec, seed: int = 0) -> DelayModel | None:
    """None / a DelayModel / a DELAY_SCENARIOS name → DelayModel (None or "none" → None)."""
    if spec is None or spec == "none":
        return None
    if isinstance(spec, DelayModel):
        return spec
    return DelayModel(seed=seed, **DELAY_SCENARIOS[spec])


def default_actuator():
    from ..model import Muscle, RotaryActuator, load_load, load_muscle, load_rig
    from ..paths import config_file
    rig = config_file("rig.yaml")
    return RotaryActuator(Muscle(load_muscle(config_file("muscle_mas20.yaml"))), load_rig(rig), load_load(rig))


def _target_at(t, events):
    """(angle [rad], in_sine) commanded at t by the event list (sine overrides while it lasts)."""
    angle = 0.0
    for ev in events:
        if ev["t"] > t + 1e-12:
            break
        if "angle_deg" in ev:
            angle = math.radians(ev["angle_deg"])
        if "sine" in ev:
            s = ev["sine"]
            tau = t - ev["t"]
            if tau <= s.get("duration", math.inf):
                return math.radians(s.get("offset_deg", 0.0) + s["amplitude_deg"] * math.sin(
                    2 * math.pi * s["frequency_hz"] * tau)), True
            angle = math.radians(s.get("offset_deg", 0.0))
    return angle, False


def simulate(events, duration: float, controller_params=None, stiffness_params=None, ff_params=None,
             plant_params=None, seed: int = 0, rate_hz: float = 500.0, target_rate_hz: float = 100.0,
             actuator=None, initial=None, delay=None, regulator_params=None, max_open_time: float = 0.0,
             command_timeout: float = 0.1):
    """Run the scenario; returns a dict of numpy arrays (t, phi, target, ref, p1, p2, sp1, sp2,
    valves, command, k_cmd, k_expected, feasible) plus 'controller'/'pressure_loop'/'plant' objects.

    ``initial``: (phi, p1, p2) gauge Pa to start the plant from (default: at rest at the first
    target with the feed-forward pressures, as after a bumpless start).
    ``delay``: None (no delay), a DelayModel or a DELAY_SCENARIOS name (seeded with ``seed``).
    ``regulator_params``: the valve driver's REGULATOR_PARAMS. Samples are taken every
    1/rate_hz; delays are rounded to the plant's physics step. The graph's stall guards apply:
    the controller's ``max_sample_age`` (an older sample is not acted on) and the driver's
    ``max_open_time`` (no fresh pressure sample for that long: all valves closed) and its
    ``command_timeout`` (no pressure command for that long: all closed, the loop reset; 0: never),
    which is what closes the valves while the controller's torque check holds it off (rows
    ``held``). An event may carry ``faults`` (PlantFaults fields) for the plant from then on."""
    import heapq

    from ..plant import Plant
    from ..plant.core import PlantFaults
    from .pressure_loop import PressureLoop
    act = actuator or default_actuator()
    cp = validate(CONTROLLER_PARAMS, controller_params or {})
    rp = validate(REGULATOR_PARAMS, regulator_params or {})
    sp = validate(STIFFNESS_PARAMS, stiffness_params or {})
    fp = validate(FEEDFORWARD_PARAMS, ff_params or {})
    events = sorted(events, key=lambda e: e["t"])
    for ev in events:  # a misspelt key would be ignored, and the run judge a scenario nobody wrote
        unknown = set(ev) - EVENT_KEYS - {"faults"}
        if unknown:
            raise ValueError(f"event at t={ev['t']}: unknown key(s) {sorted(unknown)}; known: "
                             f"{sorted(EVENT_KEYS | {'faults'})}")
    sm = StiffnessManager(act, sp)
    ff = FeedForward(act, fp)
    ctl = Controller(act, cp)
    loop = PressureLoop(act, rp)
    plant = Plant(act, plant_params, seed=seed)
    ev0 = events[0] if events else {}
    if "method" in ev0:
        sm.set_method(ev0["method"])
    phi0, _ = _target_at(0.0, events)
    cmd = sm.command(ev0.get("stiffness"), phi0)
    f = ff.compute(cmd, phi0)
    if initial is None:
        initial = (phi0, f.p1, f.p2)
    plant.reset(phi=initial[0], p1=initial[1], p2=initial[2])
    period = 1.0 / rate_hz
    n = int(round(duration * rate_hz))
    tgt_every = max(1, int(round(rate_hz / target_rate_hz)))
    keys = ("t", "phi", "target", "ref", "p1", "p2", "sp1", "sp2", "valves", "command", "k_cmd",
            "k_expected", "feasible", "payload", "held", "disturbance")
    out = {k: np.empty(n) for k in keys}
    ev_i = 0
    last_target = None
    atm = act.rig.atmospheric_pressure_pa
    dm = delay_model(delay, seed)
    rng = random.Random(dm.seed) if dm else None
    h = plant.h
    sps = max(1, int(round(period / h)))  # physics steps per sample
    step0 = int(round(plant.t / h))
    max_age_steps = cp["max_sample_age"] / h if cp["max_sample_age"] > 0 else math.inf
    hold_steps = max_open_time / h if max_open_time > 0 else math.inf
    decimation = cp["decimation"]
    queue: list = []  # (step, order, kind, payload); FIFO per path through `last`
    last = {"inner": -1, "write": -1, "sensor": -1, "command": -1}
    write_hop = dm is not None and dm.write is not None
    order = [0]
    state = {"inner_at": step0, "n": 0, "command_at": step0}
    timeout_steps = command_timeout / h if command_timeout > 0 else math.inf

    def send(path, step, kind, payload):
        d = 0 if dm is None else int(round(getattr(dm, path).sample(rng) / h))
        at = max(step + d, last[path])
        last[path] = at
        order[0] += 1
        heapq.heappush(queue, (at, order[0], kind, payload))

    def run_to(step):
        k = step - int(round(plant.t / h))
        if k > 0:
            plant.advance(k * h)

    def handle(step, kind, payload):
        t = step * h
        if kind == "pressure":  # the driver: regulate on the sample (its age known), write the valves
            state["inner_at"] = step
            taken, m = payload
            bits = loop.update(t, m.p1_abs - atm, m.p2_abs - atm, m.angle, (step - taken) * h)
            if write_hop:
                send("write", step, "valves", bits)
            else:
                plant.set_valves(bits)
        elif kind == "valves":  # the RPDO reaches the I/O module
            plant.set_valves(payload)
        elif kind == "joint":  # position_controller on arrival; time = the sample's stamp
            taken, m = payload
            state["n"] += 1
            if step - taken > max_age_steps or (state["n"] - 1) % decimation:
                return
            sp = ctl.update(taken * h, m.angle, m.p1_abs - atm, m.p2_abs - atm, now=t)
            if sp is not None:  # None: held off by the torque check, no command
                send("command", step, "set_point", sp)
        else:  # pressure command arrives at the driver
            state["command_at"] = step
            loop.set_point(*payload)

    if loop.set_points is None:
        loop.set_point(initial[1], initial[2])
    for i in range(n):
        s_step = step0 + i * sps
        while queue and queue[0][0] < s_step:
            at, _, kind, payload = heapq.heappop(queue)
            run_to(at)
            handle(at, kind, payload)
        run_to(s_step)
        if loop.written and s_step - state["inner_at"] > hold_steps:
            loop.wrote(s_step * h, 0)  # the driver's max_open_time: a stalled stream of pressure samples
            plant.set_valves(0)
        if loop.set_points is not None and s_step - state["command_at"] > timeout_steps:
            loop.reset()  # the driver's command timeout: all closed until a command comes again
            loop.wrote(s_step * h, 0)
            plant.set_valves(0)
        t = plant.t
        changed = False
        while ev_i < len(events) and events[ev_i]["t"] <= t + 1e-9:
            ev = events[ev_i]
            if "method" in ev:
                sm.set_method(ev["method"])
            if "stiffness" in ev:
                sm.stiffness = float(ev["stiffness"])
            if "faults" in ev:  # the plant's faults from now on (PlantFaults fields; {} clears them)
                plant.faults = PlantFaults(**ev["faults"])
            if "payload_kg" in ev:  # on the arm, and told to the control nodes (as the demo does)
                plant.payload_kg = float(ev["payload_kg"])
                for core in (sm, ff):
                    core.p["payload_kg"] = float(ev["payload_kg"])
                ctl.set_param("payload_kg", float(ev["payload_kg"]))
            ev_i += 1
            changed = True
        target, in_sine = _target_at(t, events)
        if changed or (i % tgt_every == 0 and target != last_target):
            cmd = sm.command(angle=target)
            f = ff.compute(cmd, target)
            ctl.set_point(t, target, f.p1, f.p2, f.passive_muscle)
            last_target = target
        m = plant.measure()
        send("inner", s_step, "pressure", (s_step, m))
        send("sensor", s_step, "joint", (s_step, m))
        while queue and queue[0][0] <= s_step:  # zero-delay paths act at once
            at, _, kind, payload = heapq.heappop(queue)
            handle(at, kind, payload)
        s = plant.state
        sp1, sp2 = loop.set_points or (math.nan, math.nan)  # None: all closed (the command timeout)
        row = (t, s.phi, target, ctl.ref, s.p1, s.p2, sp1, sp2, s.valves, plant.command, cmd.k_requested,
               f.stiffness, not cmd.clamped, plant.payload_kg, ctl.held_off, ctl.disturbance)
        for k, v in zip(keys, row):
            out[k][i] = v
    run_to(step0 + n * sps)
    out["valves"] = out["valves"].astype(np.int64)
    out["command"] = out["command"].astype(np.int64)
    out["events"] = events
    out["duration"] = duration
    out["controller"] = ctl
    out["pressure_loop"] = loop
    out["plant"] = plant
    out["actuator"] = act
    return out


def valve_openings_per_s(bits: np.ndarray, dt: float) -> list[float]:
    """Rising edges per second of each of the 4 valve bits."""
    b = np.asarray(bits, np.int64)
    dur = len(b) * dt
    return [float(np.count_nonzero((b[1:] >> k & 1) & ~(b[:-1] >> k & 1)) / dur) for k in range(4)]


def segment_metrics(res, window: float = 0.5, band_deg: float = 0.5) -> list[dict]:
    """Per-event metrics on the ground truth, the definitions of the demo's JSON."""
    t, phi, tgt = res["t"], np.degrees(res["phi"]), np.degrees(res["target"])
    act = res["actuator"]
    events, duration = res["events"], res["duration"]
    out = []
    prev_angle = None
    for j, ev in enumerate(events):
        t0 = ev["t"]
        t1 = events[j + 1]["t"] if j + 1 < len(events) else duration
        sel = (t >= t0) & (t < t1)
        last = sel & (t >= t1 - window)
        if not sel.any():
            continue
        a, b = np.flatnonzero(sel)[[0, -1]]
        seg = {"t_start": t0}
        if "sine" in ev:
            seg["kind"] = "sine"
            s_end = t0 + ev["sine"].get("duration", t1 - t0)
            ss = sel & (t < s_end)
            seg["rms_error_deg"] = float(np.sqrt(np.mean((phi[ss] - tgt[ss]) ** 2)))
        elif "angle_deg" in ev and ev["angle_deg"] != prev_angle:
            seg["kind"] = "step"
            goal = ev["angle_deg"]
            start = prev_angle if prev_angle is not None else phi[a]
            err = np.abs(phi[sel] - goal)
            outside = np.flatnonzero(err > band_deg)
            if len(outside) == 0:
                seg["settling_s"] = 0.0
            elif outside[-1] == len(err) - 1:
                seg["settling_s"] = None
            else:
                seg["settling_s"] = float(t[sel][outside[-1] + 1] - t0)
            span = goal - start
            seg["overshoot_pct"] = (float(max(0.0, np.max((phi[sel] - goal) * np.sign(span))) / abs(span) * 100)
                                    if abs(span) > 1e-9 else 0.0)
            e_last = np.abs(phi[last] - goal)
            seg["ss_error_deg"] = float(np.mean(e_last))
            seg["ss_error_max_deg"] = float(np.max(e_last))
            seg["limit_cycle_pp_deg"] = float(np.ptp(phi[last]))
        elif "payload_kg" in ev and not ("stiffness" in ev or "method" in ev):
            seg["kind"] = "payload"
        else:
            seg["kind"] = "stiffness"
            seg["angle_drift_deg"] = float(np.max(np.abs(phi[sel] - tgt[sel])))
        if "angle_deg" in ev:
            prev_angle = ev["angle_deg"]
        k_meas = act.stiffness(res["p1"][last], res["p2"][last], res["phi"][last])
        k_cmd = res["k_cmd"][last]
        seg["feasible"] = bool(np.all(res["feasible"][last] > 0.5))
        seg["stiffness_error_pct"] = float(np.mean(np.abs(k_meas - k_cmd) / k_cmd) * 100)
        seg["valve_openings_per_s"] = valve_openings_per_s(res["valves"][a:b + 1], t[1] - t[0])
        out.append(seg)
    return out


START_EVENT = {"t": 0.0, "angle_deg": 0.0, "stiffness": 20.0, "method": "stiffness"}


def step_and_sine(controller_params=None, delay=None, rate_hz: float = 500.0, seed: int = 0,
                  hold_s: float = 1.5, sine: bool = True, max_open_time: float = 0.0,
                  regulator_params=None) -> dict:
    """The step and sine the control goals are stated for, in one call (for tuning tables and tests).

    0→30° step at 0.3 s held ``hold_s`` (metrics as the demo; ``hold_openings_per_s`` = max over
    the 4 valves of openings/s in the last second of the hold), then, if ``sine``, the ±20° 0.5 Hz
    sine for 2 s with and without feed-forward (same gains)."""
    kw = dict(seed=seed, rate_hz=rate_hz, delay=delay, max_open_time=max_open_time, regulator_params=regulator_params)
    res = simulate([START_EVENT, {"t": 0.3, "angle_deg": 30.0}], 0.3 + hold_s, controller_params, **kw)
    m = segment_metrics(res)[1]
    dt = 1.0 / rate_hz
    tail = res["t"] >= res["t"][-1] - 1.0
    out = {k: m[k] for k in ("settling_s", "overshoot_pct", "ss_error_deg", "ss_error_max_deg",
                             "limit_cycle_pp_deg")}
    out["hold_openings_per_s"] = max(valve_openings_per_s(res["valves"][tail], dt))
    out["max_abs_error_last_1s_deg"] = float(np.max(np.abs(np.degrees(res["phi"][tail]) - 30.0)))
    if sine:
        ev = [START_EVENT, {"t": 0.2, "sine": {"amplitude_deg": 20.0, "frequency_hz": 0.5, "duration": 2.0}}]
        cp = dict(controller_params or {})
        out["sine_rms_deg"] = segment_metrics(simulate(ev, 2.2, cp, **kw))[1]["rms_error_deg"]
        out["sine_rms_fb_deg"] = segment_metrics(simulate(ev, 2.2, {**cp, "feedforward.enabled": False},
                                                          **kw))[1]["rms_error_deg"]
    return out


def graph_tuning(params_file) -> tuple[dict, dict, float]:
    """(controller parameters, regulator parameters, valve driver max_open_time) that a graph
    params file sets, as arguments for ``simulate``/``step_and_sine``: the headless loop then runs
    the graph's configuration (its outer-loop rate included)."""
    import yaml
    doc = yaml.safe_load(open(params_file)) or {}
    section = lambda name: (doc.get(f"/**/{name}") or {}).get("ros__parameters") or {}  # noqa: E731
    pick = lambda sec, table: {k: v for k, v in sec.items() if k in {p.name for p in table}}  # noqa: E731
    cp = pick(section("position_controller"), CONTROLLER_PARAMS)
    # the outer loop sees every n-th sample: sensor_bridge's decimation times the controller's
    cp["decimation"] = int(section("sensor_bridge").get("decimation", 1)) * int(cp.get("decimation", 1))
    rp = pick(section("valve_driver"), REGULATOR_PARAMS)
    return cp, rp, float(section("valve_driver").get("max_open_time", 0.0))
