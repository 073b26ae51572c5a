"""Parameter tables of the three control nodes (one source for node declaration, core and docs/reference.md).

The core classes take a dict validated against these tables (``params.validate``), so the tuned
defaults live here and nowhere else. SI units; pressures are gauge Pa.
"""
from __future__ import annotations

from ..params import Param

#: one row for every node that reads it (the control nodes and the simulated plant), since one
#: `/**:` section sets them all
PAYLOAD_PARAM = Param("payload_kg", float, -1.0, "kg", (-1.0, 20.0),
                      "payload at the arm end (carried by the simulated plant, assumed by the inverse map); "
                      "-1 = the rig file's load.payload_kg")

# Shared by stiffness_manager and feedforward (same names, so `/**:` in a params file sets both).
LOAD_PARAMS = (
    PAYLOAD_PARAM,
    Param("load_torque", float, 0.0, "N·m", (-50.0, 50.0),
          "constant external torque on the shaft assumed by the inverse map (besides gravity)"),
    Param("max_angle", float, -1.0, "rad", (-1.0, 1.3),
          "largest |target angle| accepted; -1 = the rig file's rig.max_angle_rad"),
    Param("joint_name", str, "pam_joint", "", None, "joint name expected in joint_command/joint_states"),
)

STIFFNESS_PARAMS = LOAD_PARAMS + (
    Param("method", str, "stiffness", "", None,
          "stiffness method (run-time changeable): antagonistic | passive_spring | stiff | stiffness",
          ("antagonistic", "passive_spring", "stiff", "stiffness")),
    Param("default_stiffness", float, 20.0, "N·m/rad", (0.0, 1000.0),
          "stiffness used until target_stiffness arrives"),
    Param("max_stiffness", float, 200.0, "N·m/rad", (0.0, 1e4), "target_stiffness above this is rejected"),
    Param("passive_pressure", float, 580e3, "Pa", (0.0, 1e6),
          "passive_spring: gauge pressure of the passive muscle (paper: p_max; a margin below the "
          "supply keeps it reachable); clamped to p_max"),
    Param("setup_pressure", float, 220e3, "Pa", (0.0, 1e6),
          "stiff: equal low set-up gauge pressure (paper: 200 kPa, the lowest with both muscles taut)"),
    Param("role_hysteresis", float, 0.0175, "rad", (0.0, 0.5),
          "passive_spring/stiff: |target angle| beyond which the passive/active roles swap"),
    Param("publish_rate", float, 20.0, "Hz", (0.1, 1000.0),
          "re-publication rate of stiffness/command (it is also published on every change; none before the "
          "first target)"),
)

FEEDFORWARD_PARAMS = LOAD_PARAMS + (
    Param("publish_rate", float, 20.0, "Hz", (0.1, 1000.0),
          "re-publication rate of feedforward/set_point (it is also published on an input that changes it)"),
)

CONTROLLER_PARAMS = (
    LOAD_PARAMS[0],  # payload_kg: the same row as the inverse map's (one `/**` value sets both)
    Param("joint_name", str, "pam_joint", "", None, "joint name expected in joint_states"),
    Param("feedforward.enabled", bool, True, "", None,
          "use the feed-forward pressure difference; false = feedback alone around the mean "
          "pressure (same gains) for comparison. Run-time changeable"),
    Param("feedforward.lead", float, 0.02, "s", (0.0, 0.2),
          "the feed-forward pressures lead by this much along the set-point's own rate of change, "
          "so the slow pressure loop (valve delay, fill time, transport) does not lag a moving target"),
    Param("feedforward.inertia", float, 1.0, "", (0.0, 2.0),
          "share of the arm's inertial torque J·θ̈ along a shaped step (the minimum-jerk profile's own "
          "acceleration, J the observer's inertia) fed forward as Δp: without it the arm lagged the "
          "shaped reference by ≈ 2.7° on a 30° step and overshot 2.7-3.4 % catching up (headless); 0 = off"),
    Param("watchdog_timeout", float, 0.05, "s", (0.002, 5.0),
          "joint_states or a pressure older than this: all valves closed, diagnostics ERROR"),
    Param("max_sample_age", float, 0.0, "s", (0.0, 1.0),
          "a joint_states sample whose header stamp is older than this on arrival is not acted on: valves "
          "held closed for that sample (0: off). Same-host clocks only"),
    # set-point shaping
    Param("shaping.time", float, 0.32, "s", (0.0, 5.0),
          "minimum-jerk duration of an angle jump (0 = no shaping)"),
    Param("shaping.jump_angle", float, 0.035, "rad", (0.0, 1.0),
          "a target that departs more than this from the trend of the streamed set-points is a jump "
          "and is shaped; a streamed trajectory passes through unshaped, late set-points included"),
    Param("shaping.step_angle", float, 0.003, "rad", (0.0, 1.0),
          "from a hold (target unchanged for 50 ms), a change larger than this is a step and is shaped "
          "(0: shaping.jump_angle)"),
    Param("shaping.pressure_time", float, 0.5, "s", (0.0, 10.0),
          "blend time of a pressure-only set-point change (stiffness or method switch)"),
    Param("shaping.jump_pressure", float, 5e3, "Pa", (0.0, 1e6),
          "a pressure set-point change larger than this at an unchanged angle is blended over "
          "shaping.pressure_time"),
    # PID on the angle -> antagonistic pressure difference dp (+dp muscle 1, -dp muscle 2)
    Param("pid.kp", float, 1.0e5, "Pa/rad", (0.0, 1e9),
          "proportional gain (2e5 was best with zero transport delay; 1e5 keeps the arm's ≈5.7 Hz "
          "mode from ringing with the node graph's 3-15 ms sensor→valve delay)"),
    Param("pid.ki", float, 4.0e5, "Pa/(rad·s)", (0.0, 1e10),
          "integral gain (lowered from 1e6: less phase lag at the mechanical mode under delay)"),
    Param("pid.kd", float, 5.0e3, "Pa·s/rad", (0.0, 1e8),
          "damping gain on the velocity error (shaped reference − the observer's velocity): damps the arm's "
          "≈ 6 Hz mode now that the pressure loop sits next to the valves"),
    Param("pid.derivative_filter", float, 0.008, "s", (0.0, 1.0), "time constant of the velocity filter"),
    Param("pid.integral_limit", float, 150e3, "Pa", (0.0, 1e6), "|integral term| limit (anti-windup)"),
    Param("pid.output_limit", float, 300e3, "Pa", (0.0, 1e6), "|dp| limit"),
    Param("pid.integral_band", float, 0.05, "rad", (0.0, 1.0),
          "integrate only while |error| < this (conditional integration, anti-windup)"),
    Param("pid.integrate_while_shaping", bool, False, "", None,
          "integrate during a shaped step too; false: the integral learns only the static error, at "
          "holds and on streamed targets (the tracking error of a step wound it up into overshoot)"),
    Param("pid.deadband", float, 0.0, "rad", (0.0, 0.1),
          "angle errors within ± this count as zero (stops hunting for the last fraction of a pulse)"),
    Param("pid.settled_band", float, 0.0026, "rad", (0.0, 0.1),
          "once the error is within ± this (0.15°) the integral holds, until the error leaves twice this: "
          "winding on against friction ends in a hop of one valve pulse past the target (0: off)"),
    # observer of angle, velocity and disturbance torque
    Param("observer.enabled", bool, True, "", None,
          "damp with the observer's velocity (model torque of the measured pressures) instead of the "
          "filtered derivative of the encoder angle"),
    Param("observer.bandwidth", float, 25.0, "Hz", (0.1, 500.0), "observer bandwidth (triple pole)"),
    Param("observer.damping", float, 0.1, "N·m·s/rad", (0.0, 10.0), "viscous damping assumed by the observer"),
    Param("observer.compensation", float, 0.0, "", (0.0, 1.0),
          "share of the observed disturbance torque compensated directly (0: left to the integral)"),
    # the torque residual: pressure readings the arm's motion contradicts (control/torque_check.py)
    Param("torque_check.threshold", float, 0.5, "N·m", (0.0, 50.0),
          "mean observed disturbance torque beyond which the pressure readings (or an unannounced load) are "
          "no longer friction and model error: no pressure commands until it is gone (0: off)"),
    Param("torque_check.window", float, 1.5, "s", (0.05, 10.0),
          "seconds of samples the residual is averaged over, still or moving: beyond the threshold trips, "
          "within half of it clears"),
    Param("torque_check.settle", float, 0.3, "s", (0.0, 10.0),
          "seconds after a (re)start or a payload change that are not judged"),
    Param("prediction.horizon", float, 0.002, "s", (0.0, 0.1),
          "the observer predicts each sample's state to its arrival plus this much (the way on to the "
          "valves); with observer.enabled"),
    Param("decimation", int, 1, "", (1, 50),
          "act on every n-th joint_states sample (pressure commands at the sensor rate / n)"),
)

#: the valve driver's pressure loop (control/valves.py) and the physics it predicts with: the
#: driver's own estimates (defaults = the default plant; on a rig from `pam-actuator identify`)
REGULATOR_PARAMS = (
    Param("mode", str, "pressure", "", None,
          "pressure: regulate muscle_N/pressure_command on each pressure PDO; direct: write valves/command "
          "as given (valve checks, identification, tests), chosen at start only: any valves/command publisher could "
          "drive the valves. A run-time switch to pressure is allowed and closes every valve first",
          ("pressure", "direct")),
    Param("pressure_limit", float, 640e3, "Pa", (0.0, 1.5e6),
          "measured gauge pressure above this vents that muscle (pressure mode)"),
    Param("regulator.on_threshold", float, 3e3, "Pa", (0.0, 1e5), "a valve opens at this |set-point − pressure|"),
    Param("regulator.min_pulse", float, 0.002, "s", (0.0, 0.1), "shortest opening (>= the valve can make)"),
    Param("regulator.average", int, 4, "", (1, 50),
          "a closed muscle opens on the mean of up to this many samples (sensor noise)"),
    Param("regulator.learning", float, 0.3, "", (0.0, 1.0),
          "gain of the flow correction learnt from each short pulse (measured / predicted rise; 0: off)"),
    Param("regulator.sample_age", float, 0.0005, "s", (0.0, 0.05),
          "typical age of a pressure sample when it reaches the driver (PDO transmission), predicted over"),
    Param("valve.inlet_conductance", float, 0.4e-8, "m³/(s·Pa)", (1e-11, 1e-5),
          "ISO 6358 sonic conductance C of an inlet"),
    Param("valve.outlet_conductance", float, 0.4e-8, "m³/(s·Pa)", (1e-11, 1e-5),
          "ISO 6358 sonic conductance C of an outlet"),
    Param("valve.critical_pressure_ratio", float, 0.3, "", (0.0, 0.99), "ISO 6358 critical pressure ratio b"),
    Param("valve.switching_delay", float, 0.003, "s", (0.0, 0.1), "valve switching delay (pure delay)"),
    Param("pneumatics.supply_pressure", float, 600e3, "Pa", (0.0, 1.5e6), "supply gauge pressure"),
    Param("pneumatics.polytropic_index", float, 1.2, "", (1.0, 1.4), "polytropic index of the air in a muscle"),
    Param("pneumatics.temperature", float, 293.15, "K", (200.0, 400.0), "supply air temperature"),
    Param("pneumatics.rest_volume_per_length", float, 3.2e-4, "m²", (1e-6, 1e-2),
          "muscle chamber volume at rest per metre of rest length"),
    Param("pneumatics.braid_angle_rest", float, 30.0, "deg", (5.0, 54.0), "braid angle at rest (volume map)"),
    Param("pneumatics.dead_volume", float, 10e-6, "m³", (0.0, 1e-3), "tubing and fittings per muscle"),
    # pressure plausibility (control/plausibility.py)
    Param("plausibility.timeout", float, 0.3, "s", (0.0, 10.0),
          "a muscle whose inlet (outlet) was commanded open this long in total without its measured pressure "
          "rising (falling) by plausibility.min_change: diagnostics ERROR 'pressure not following valves', its "
          "valves closed (catches a transducer reading atmospheric, a lost supply, a stuck valve; 0: off)"),
    Param("plausibility.min_change", float, 5e3, "Pa", (0.0, 1e6),
          "pressure rise (fall) that counts as following the open inlet (outlet)"),
    Param("plausibility.margin", float, 50e3, "Pa", (0.0, 1e6),
          "fill not checked within this of p_max (the supply: filling slows to nothing), exhaust not "
          "checked within this of atmospheric"),
    Param("plausibility.retry", float, 2.0, "s", (0.0, 600.0),
          "a muscle taken out by the check is driven again after this long, and re-checked (0: until the "
          "controller restarts)"),
    # pressure reading steps: a sensor bias arriving, a lost signal (control/reading.py)
    Param("sensor.step", float, 15e3, "Pa", (1e3, 1e6),
          "a pressure reading that steps by this much more than the valves (wide open) and the arm's motion "
          "explain is a sensor fault: diagnostics ERROR, that muscle's valves closed until the reading steps back"),
    # closed-valve drift: leaks and stuck-open inlets (control/drift.py)
    Param("drift.window", float, 1.0, "s", (0.1, 60.0),
          "the pressure's rate with a muscle's valves closed is pooled over the closed intervals of this long"),
    Param("drift.chunk", float, 0.25, "s", (0.01, 60.0),
          "a long closed interval counts in pieces of this long (the time before a leak began soon leaves the window)"),
    Param("drift.settle", float, 0.01, "s", (0.0, 1.0),
          "skipped after a valve of the muscle was open (valve delay; on a rig also the air's cooling after a fill)"),
    Param("drift.z", float, 5.0, "", (1.0, 100.0),
          "a rate counts only this many standard errors clear of zero (the error from the residuals: sensor noise)"),
    Param("drift.leak_warn", float, 3e3, "Pa/s", (0.0, 1e7),
          "a decay this fast with the valves closed is a leak: diagnostics WARN (the loop holds it)"),
    Param("drift.leak_error", float, 50e3, "Pa/s", (0.0, 1e7),
          "a decay this fast (large leak, outlet stuck open): diagnostics ERROR, all valves closed"),
    Param("drift.rise_error", float, 10e3, "Pa/s", (0.0, 1e7),
          "a rise this fast with the valves closed (inlet stuck open): diagnostics ERROR, its valves closed"),
)


def chamber_model(p: dict, rest_length_m: float, atmospheric_pa: float):
    """The regulator's ChamberModel from REGULATOR_PARAMS values."""
    from ..pneumatics import ChamberModel
    return ChamberModel(p["valve.inlet_conductance"], p["valve.outlet_conductance"], p["valve.critical_pressure_ratio"],
                        p["pneumatics.supply_pressure"], atmospheric_pa, p["pneumatics.polytropic_index"],
                        p["pneumatics.temperature"], p["pneumatics.rest_volume_per_length"] * rest_length_m,
                        p["pneumatics.braid_angle_rest"], p["pneumatics.dead_volume"])


