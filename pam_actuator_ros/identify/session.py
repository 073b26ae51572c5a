"""The rig session of `identify`: the excitation driven through the valve driver's direct mode.

The valve driver runs in this process (its node, its parameters, every safety rule of direct
mode: no inlet+outlet, command timeout, max_open_time, the I/O module's heartbeat consumer), so
each valve byte is timed here and recorded as it goes on the bus (the master's write listener),
and the sensor PDOs are read straight off the same bus with their bus timestamps. With ``sim``
the simulated plant joins it on an in-process virtual bus, as in composed_rig.

Stops with every valve closed on: a pressure above the limit, the arm beyond the angle limit, a
device or bus fault, Ctrl-C. Those raise ``SessionAborted``; no partial trace is returned.
"""
from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from .excitation import Excitation
from .fits import Trace

KEEP_ALIVE_S = 0.004  # the byte is re-sent this often while the excitation runs (max_open_time, timeout)


class SessionAborted(RuntimeError):
    """The excitation was stopped (fault, limit, Ctrl-C): all valves closed, nothing written."""


def _overlay(sim: bool, plant_file: str | None) -> Path:
    doc = {"/**/valve_driver": {"ros__parameters": {"mode": "direct"}}}
    if sim:
        doc["/**"] = {"ros__parameters": {"can.interface": "virtual", "can.channel": f"pam_identify_{os.getpid()}"}}
        if plant_file:  # node-specific, as the params file's own plant_file is
            doc["/**/simulated_plant"] = {"ros__parameters": {"plant_file": str(plant_file)}}
    f = Path(tempfile.mkstemp(prefix="pam-identify-", suffix=".yaml")[1])
    f.write_text(yaml.safe_dump(doc))
    return f


def record(params_file: Path, excitation: Excitation, *, sim: bool, plant_file: str | None = None,
           angle_margin: float = 0.05, ready_timeout: float = 15.0, progress=print, max_s: float = 120.0,
           params_files=()) -> tuple[Trace, dict]:
    """Run ``excitation`` on the rig (or the simulated plant) and return (Trace, context), where
    context holds the valve driver's parameters (the regulator values the fits start from)."""
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import UInt8

    from ..bus.master import SensorReceiver
    from ..nodes.valve_driver import ValveDriver

    overlay = _overlay(sim, plant_file)
    args = ["pam_identify", "--ros-args", "-r", "__ns:=/pam", "--params-file", str(params_file)]
    for f in params_files:
        args += ["--params-file", str(f)]
    args += ["--params-file", str(overlay)]
    from ..nodes._runtime import autostart, init_ros
    from ..nodes.signals import catch_signals, close_ros, spin_once
    init_ros(args, **catch_signals())
    nodes, rx, ex, plant = [], None, None, None
    stop = threading.Event()
    failure: list[str] = []
    try:
        if sim:
            from ..nodes.simulated_plant import SimulatedPlant
            plant = SimulatedPlant()  # its devices must be on the bus before the master looks
            nodes.append(plant)
        driver = ValveDriver()
        nodes.insert(0, driver)
        failed = autostart(driver)  # configure and activate, as `ros2 run valve_driver` does
        if failed:
            raise SessionAborted(failed)
        ex = EventsExecutor()
        for n in nodes:
            ex.add_node(n)
        deadline = time.monotonic() + ready_timeout
        while driver.master is None or driver.fault:
            spin_once(ex, 0.01)
            if time.monotonic() > deadline:
                raise SessionAborted(f"the devices did not come up within {ready_timeout:.0f} s "
                                     f"({driver.fault or 'bus not open'}): check the bus and the node-IDs")
        p = driver.p
        atm = driver.atm
        p_lim = min(p["pressure_limit"], driver.act.p_max + 20e3)
        a_lim = driver.act.rig.max_angle_rad + angle_margin
        samples: list = []
        latest = {"p": None}
        writes: list = []
        driver.master.write_listeners.append(lambda bits: writes.append((time.time(), bits)))

        # a sample per encoder PDO, with the pressures of the same period (the I/O module sends
        # its TPDO first): angle and pressures of one instant
        def on_pressures(p1, p2, _t):
            latest["p"] = (p1 - atm, p2 - atm)

        def on_counts(counts, _t):
            if latest["p"] is not None:
                samples.append((rx.last_frame_time or time.time(), *latest["p"], driver.escale.counts_to_angle(counts)))
        rx = SensorReceiver(None, on_pressures, on_counts, p["can.io_node_id"], p["can.encoder_node_id"],
                            driver.pscale, driver.escale, network=driver.master.network)

        def drive():
            bits, sent_at = None, 0.0
            try:
                while not stop.is_set() and not excitation.done:
                    time.sleep(0.001)
                    if not samples:
                        continue
                    _, p1, p2, phi = samples[-1]
                    if max(p1, p2) > p_lim or abs(phi) > a_lim:
                        failure.append(f"limit: {max(p1, p2) / 1e3:.0f} kPa (limit {p_lim / 1e3:.0f}), "
                                       f"{np.degrees(phi):.1f}° (limit ±{np.degrees(a_lim):.1f}°)")
                        break
                    if driver.fault:
                        failure.append(f"valve driver: {driver.fault}")
                        break
                    now = time.time()
                    new = excitation.update(now, p1, p2, phi)
                    if new != bits or now - sent_at >= KEEP_ALIVE_S:
                        driver.on_command(UInt8(data=new))
                        bits, sent_at = new, time.time()
            except Exception as e:  # never leave a valve open behind an exception
                failure.append(f"{type(e).__name__}: {e}")
            finally:
                driver.on_command(UInt8(data=0))
        worker = threading.Thread(target=drive, name="identify-excitation", daemon=True)
        progress("excitation started (all safety rules of the valve driver's direct mode on)")
        t0 = time.monotonic()
        worker.start()
        last_name = None
        try:
            while worker.is_alive():
                spin_once(ex, 0.01)
                if time.monotonic() - t0 > max_s:
                    failure.append(f"excitation did not finish within {max_s:.0f} s")
                    break
                name = excitation.steps[min(excitation.i, len(excitation.steps) - 1)][0]
                if name != last_name and not name.startswith(("settle_", "rest_", "level_")):
                    progress(f"  experiment {name} ({time.monotonic() - t0:.1f} s)")
                    last_name = name
        except KeyboardInterrupt:
            failure.append("interrupted (Ctrl-C)")
        finally:
            stop.set()
            worker.join(2.0)
        if failure:
            raise SessionAborted(failure[0] + ": all valves closed, nothing written")
        rig_time = time.monotonic() - t0
        t, p1, p2, phi = (np.array(c) for c in zip(*samples))
        trace = Trace(t, np.column_stack([p1, p2]), phi, sorted(writes), dict(excitation.marks))
        ctx = {"regulator": dict(driver.p), "rig_time_s": rig_time, "actuator": driver.act}
        rig = plant.rig if plant is not None else None
        if rig is not None:  # how faithfully the simulated valves switched (a busy host: late)
            ctx["sim_writes_late"] = rig.counters["rpdo_late"]
            ctx["sim_writes"] = rig.rpdo_count
        return trace, ctx
    finally:
        stop.set()
        if rx is not None:
            try:
                rx.close()
            except Exception:
                pass
        try:
            for n in nodes:  # the valve driver first: "all closed" goes out before the plant stops
                n.on_exit()
        finally:
            close_ros(ex, nodes)
        overlay.unlink(missing_ok=True)
