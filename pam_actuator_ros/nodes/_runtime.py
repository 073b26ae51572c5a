"""Shared rclpy plumbing for the package's nodes (the only place that knows executor quirks)."""
from __future__ import annotations

import difflib
import gc
import importlib
import math
import os
import re
import select
import sys
import time
import traceback
from pathlib import Path
from typing import Callable, Sequence

import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import LifecycleNodeMixin, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node

from ..params import Param, ParamError
from .registry import SPARE_ENV
from .signals import catch_signals, close_ros, signalled


def network_defaults():
    """Call before rclpy.init in every process of the package: DDS must not multicast on the LAN
    unless the user asked for it (README: two hosts), participants announce themselves often enough
    for a restarted node to be found at once (config/fastdds_discovery.xml, unless the user names a
    profile), and a pip install's ament index is its venv."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if not {"FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"} & set(os.environ):
        from ..paths import config_file  # faster participant announcements (the file says why)
        try:
            os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(config_file("fastdds_discovery.xml"))
        except FileNotFoundError:  # no config directory: the node itself will say so
            pass
    if "AMENT_PREFIX_PATH" not in os.environ:
        os.environ["AMENT_PREFIX_PATH"] = sys.prefix


#: the command line the process's rclpy was initialised with (init_ros): rclpy keeps the node's
#: parameter overrides in a private attribute, so the names given are read from here instead
_ROS_ARGV: list[str] = []


def init_ros(args=None, **kwargs):
    """rclpy.init with the network defaults, remembering the command line for override_names."""
    global _ROS_ARGV
    network_defaults()
    _ROS_ARGV = list(args if args is not None else sys.argv)
    rclpy.init(args=_ROS_ARGV, **kwargs)


def _section_matches(key: str, fqn: str) -> bool:
    """rcl's match of a params-file section with a node's full name: ``/**`` any namespaces
    (none too), ``*`` one name; a key without a leading slash is absolute."""
    parts = [p for p in str(key).split("/") if p]
    rx = "".join("(/[^/]+)*" if p == "**" else "/[^/]+" if p == "*" else "/" + re.escape(p) for p in parts)
    return re.fullmatch(rx or "/", fqn) is not None


def _flatten(d: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in d.items():
        name = f"{prefix}{k}"
        out += _flatten(v, name + ".") if isinstance(v, dict) else [name]
    return out


def override_names(argv, fqn: str) -> list[str]:
    """The parameter names the command line gives this node (full name ``fqn``): the sections of
    each ``--params-file`` that match it, and ``-p [node:]name:=value`` inside ``--ros-args``."""
    names, in_ros, it = [], False, iter(argv)
    node = fqn.rsplit("/", 1)[-1]
    for a in it:
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a == "--params-file":
            doc = yaml.safe_load(Path(next(it, "")).read_text()) or {}
            for key, body in doc.items():
                if _section_matches(key, fqn) and isinstance(body, dict):
                    names += _flatten(body.get("ros__parameters") or {})
        elif in_ros and a in ("-p", "--param"):
            name = next(it, "").split(":=", 1)[0]
            target, _, rest = name.rpartition(":")
            if not target or target == node:
                names.append(rest)
    return names


DEFAULT_NAMESPACE = "/pam"
#: lockstep (simulated_plant): std_msgs/Header, frame_id the participant, stamp the simulated time
#: up to which it has acted (a time past any run ends its part)
LOCKSTEP_ACK_TOPIC = "sim/lockstep_ack"
#: the valve driver's frame_id there: stamp = the sample both pressure commands it took answer
COMMANDS_TAKEN = "valve_driver/pressure_commands"
OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)

MODEL_PARAMS = (
    Param("muscle_file", str, "muscle_mas20.yaml", "", None,
          "muscle coefficient file (written by `pam-actuator calibrate`); name in config/ or a path"),
    Param("rig_file", str, "rig.yaml", "", None, "rig geometry, limits and load file; name in config/ or a path"),
)

#: every node's rows: the model files, and how often it reports (diagnostic_updater's parameter)
COMMON_PARAMS = MODEL_PARAMS + (
    Param("diagnostic_updater.period", float, 1.0, "s", (0.01, 60.0), "period of this node's /diagnostics status"),
)

ROS_OWN_PARAMS = frozenset({"use_sim_time", "start_type_description_service"})
END_OF_TIME_NS = (2 ** 31 - 1) * 1_000_000_000  # an acknowledgement past any run (builtin_interfaces sec is int32)


def stamp_ns(stamp) -> int:
    """A builtin_interfaces/Time (a header stamp, a Clock's clock) in integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def set_stamp(stamp, ns: int) -> None:
    """Write integer nanoseconds into a builtin_interfaces/Time in place."""
    stamp.sec, stamp.nanosec = divmod(int(ns), 1_000_000_000)


def parameter_names(node: str | None = None) -> set[str]:
    """The parameter names one node declares (its class's table), or with None every name some
    node of the package declares."""
    from .registry import NODES
    names = {p.name for p in COMMON_PARAMS}
    for name, path in NODES.items():
        if node is None or name == node:
            mod, cls = path.split(":")
            names.update(p.name for p in getattr(importlib.import_module(mod), cls).PARAMS)
    return names



def foreign_keys(names, known) -> list[str]:
    """The parameter names in ``names`` (in their order) that neither ``known`` nor ROS itself
    declares: rclpy would ignore a value given for them without a word."""
    return [n for n in names if n not in known and n not in ROS_OWN_PARAMS and not str(n).startswith("qos_overrides.")]


def did_you_mean(name, candidates) -> str:
    """"; did you mean 'x'?" for the closest of ``candidates`` (in their order), or ""."""
    hint = difflib.get_close_matches(str(name), list(candidates), n=1)
    return f"; did you mean '{hint[0]}'?" if hint else ""


def describe(prm: Param, runtime: bool) -> ParameterDescriptor:
    """The table row as rclpy describes a parameter (`ros2 param describe`): description with unit,
    range (FloatingPointRange / IntegerRange), choices (additional_constraints), read_only unless
    the node lets it change at run time. dynamic_typing: a YAML `1` for a float stays accepted (the
    table coerces it)."""
    d = ParameterDescriptor(description=f"{prm.description} [{prm.unit}]" if prm.unit else prm.description,
                            dynamic_typing=True, read_only=not runtime)
    if prm.range is not None and prm.type in (int, float):
        lo, hi = prm.range
        if prm.type is float:
            d.floating_point_range = [FloatingPointRange(from_value=float("-inf") if lo is None else float(lo),
                                                         to_value=float("inf") if hi is None else float(hi))]
        else:
            d.integer_range = [IntegerRange(from_value=-2 ** 63 if lo is None else int(lo),
                                            to_value=2 ** 63 - 1 if hi is None else int(hi))]
    if prm.choices:
        d.additional_constraints = "one of: " + ", ".join(map(str, prm.allowed()))
    return d


FIRST_REPORT_WAIT_S = 10.0


#: every PamNode of this process not yet destroyed, its construction finished or not (run()
#: destroys them all before the context); a destroyed node leaves it, so a test process that
#: builds many keeps none of them alive
_BUILT: list = []


class PamNode(Node):
    """A node whose parameters come from a declarative table and that reports diagnostics.

    Subclasses set ``PARAMS`` (a sequence of Param), read ``self.p[name]`` and override
    ``diagnostics()`` → (level, message, {key: value}). ``RUNTIME_PARAMS`` names the parameters
    that may change while running; ``on_param_change(name, value)`` is then called.
    """

    PARAMS: Sequence[Param] = ()
    RUNTIME_PARAMS: frozenset = frozenset()
    #: a set-point node that answers no sensor sample: under use_sim_time it acknowledges its
    #: simulated time at 100 Hz on LOCKSTEP_ACK_TOPIC, so a lockstep plant waits for it when it lags
    ACKS_SIM_TIME = False
    #: a node that reads the sensor PDOs keeps its SensorReceiver here (see control_time)
    rx = None

    def __init__(self, name: str, **kwargs):
        kwargs.setdefault("namespace", DEFAULT_NAMESPACE)  # `-r __ns:=...` still wins
        super().__init__(name, **kwargs)
        _BUILT.append(self)
        self._table = {p.name: p for p in self.PARAMS}
        self.p = {}
        for prm in self.PARAMS:
            try:
                desc = describe(prm, prm.name in self.RUNTIME_PARAMS)
                raw = self.declare_parameter(prm.name, prm.default, desc).value
            except InvalidParameterValueException as e:  # out of the descriptor's range: one line naming the key
                raise ParamError(prm.name, f"{e.args[0] if e.args else e} (allowed: {prm.range} {prm.unit})".rstrip())
            self.p[prm.name] = prm.check(raw)  # raises ParamError naming the key
        self._refuse_unknown_overrides()
        # use_sim_time (rclpy's own parameter): the control path runs on the lockstep plant's /clock
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self.counters: dict[str, int] = {}  # events worth reporting (published as is)
        self.rejections: dict[str, int] = {}  # rejected inputs (published as rejected.<key>)
        self._last_warn: dict[str, float] = {}
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._diag_timer = self.create_timer(self.p.get("diagnostic_updater.period", 1.0), self._publish_diagnostics)
        # the first status as soon as someone listens, not one period later: a restarted node is seen
        # back at once (a status published before discovery matched a subscriber would be lost)
        self._started_at = time.monotonic()
        self._first_report = self.create_timer(0.05, self._report_started)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        if self.sim_time and self.ACKS_SIM_TIME:
            # on every /clock message, not on a timer: the EventsExecutor's timers do not follow a
            # simulated clock (ros2/rclcpp#2457); the messages that came before it are handled by then
            from rosgraph_msgs.msg import Clock
            from std_msgs.msg import Header
            self._ack = Header(frame_id=self.get_name())
            self._ack_pub = self.create_publisher(Header, LOCKSTEP_ACK_TOPIC, 10)
            self.create_subscription(Clock, "/clock", self._acknowledge, 10)

    def _acknowledge(self, clock=None, end: bool = False):
        if end:
            set_stamp(self._ack.stamp, END_OF_TIME_NS)
        else:
            self._ack.stamp = clock.clock
        self._ack_pub.publish(self._ack)

    # --- parameters ----------------------------------------------------------------------
    def _on_set_parameters(self, params):
        """Validation only (rclpy applies nothing of a refused set): every parameter of the set is
        checked against the table and the node's own rule; _after_set_parameters applies them."""
        for prm in params:
            if prm.name not in self._table:
                continue
            if prm.name not in self.RUNTIME_PARAMS:  # (read_only in the descriptor says so too)
                return SetParametersResult(successful=False, reason=f"{prm.name} cannot change at run time")
            try:
                value = self._table[prm.name].check(prm.value)
            except ParamError as e:
                return SetParametersResult(successful=False, reason=str(e))
            refused = self.refuse_param_change(prm.name, value)
            if refused:
                return SetParametersResult(successful=False, reason=refused)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params):
        """Application, once the whole set was accepted: no half-applied sets."""
        for prm in params:
            if prm.name in self._table:
                value = self._table[prm.name].check(prm.value)
                self.p[prm.name] = value
                self.on_param_change(prm.name, value)

    def refuse_param_change(self, name, value) -> str | None:
        """A node's own rule against a run-time change that passed the table: the reason, or None."""
        return None

    def on_param_change(self, name, value):
        pass

    def _refuse_unknown_overrides(self):
        """rclpy ignores a value given for a parameter no one declares, so a misspelled key in a
        parameters file would silently leave the default in force. Keys that another node of
        the package declares pass: `/**` sections are shared by every node."""
        unknown = foreign_keys(override_names(_ROS_ARGV, self.get_fully_qualified_name()), self._table)
        # the bus rows a `/**` section shares first: every node's table, which imports every node
        # module (python-can, the plant), took 0.2 s of a node's 0.3 s start on an idle host
        from ..bus.params import CAN_PARAMS, SENSOR_SCALE_PARAMS
        shared = {p.name for p in CAN_PARAMS + SENSOR_SCALE_PARAMS}
        unknown = [n for n in unknown if n not in shared]
        if not unknown:
            return
        known = parameter_names()
        for name in sorted(unknown):
            if name not in known:
                raise ParamError(name, "no node of pam_actuator_ros has this parameter"
                                 + did_you_mean(name, list(self._table) + sorted(known)))

    def ros_time_s(self) -> float:
        """This node's ROS clock [s]: the clock message stamps are on (simulated under use_sim_time)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def control_time(self) -> float:
        """Seconds on the control path's clock: ROS time under use_sim_time (the lockstep plant's
        /clock), else time.monotonic(). Heartbeats and log throttling stay on the wall clock.

        In lockstep a node on the bus also counts its latest CANopen TIME frame: its /clock can lag
        the bus under load, and a command timed by a lagging clock would look stale to a sample's time."""
        if not self.sim_time:
            return time.monotonic()
        t = self.ros_time_s()
        rx = self.rx
        return max(t, rx.time_s) if rx is not None and rx.time_s is not None else t

    # --- rejections and diagnostics -------------------------------------------------------
    def count(self, key: str, n: int = 1):
        """Count an event (clamped set-point, bus loss, ...) reported in /diagnostics."""
        self.counters[key] = self.counters.get(key, 0) + n

    def reject(self, key: str, message: str, period: float = 2.0):
        """Count a rejected input and warn at most once per ``period`` seconds per key."""
        self.rejections[key] = self.rejections.get(key, 0) + 1
        now = time.monotonic()
        if now - self._last_warn.get(key, -1e9) >= period:
            self._last_warn[key] = now
            self.get_logger().warning(f"{message} (rejected so far: {self.rejections[key]})")

    def diagnostics(self):
        return OK, "running", {}

    def _report_started(self):
        """The first status once /diagnostics has a subscriber (discovery takes 0.05-3 s here), or
        after FIRST_REPORT_WAIT_S with none."""
        if self._diag_pub.get_subscription_count() == 0 and time.monotonic() - self._started_at < FIRST_REPORT_WAIT_S:
            return
        self._first_report.cancel()
        self._publish_diagnostics()

    def _publish_diagnostics(self):
        try:
            level, message, values = self.diagnostics()
        except Exception as e:  # a bug in a report must not end the node (a valve driver once did so)
            level, message, values = ERROR, f"diagnostics failed: {type(e).__name__}: {e}", {}
            self.count("diagnostics_errors")
            self.get_logger().error(f"{message}\n" + "".join(traceback.format_exception(e)), once=True)
        st = DiagnosticStatus(level=level, name=f"{self.get_namespace().rstrip('/')}/{self.get_name()}",
                              message=message, hardware_id="pam_actuator")
        merged = {**self.counters, **{f"rejected.{k}": v for k, v in self.rejections.items()}, **values}
        st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in merged.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)

    def destroy_node(self):
        if self in _BUILT:
            _BUILT.remove(self)
        return super().destroy_node()

    def on_exit(self):
        """Called once before the node is destroyed (SIGINT/SIGTERM or normal exit), whatever its
        state: leave the hardware safe."""


#: a managed node's row: `ros2 run` users expect a node that runs; bringup and launch files set it
#: false and drive the transitions themselves
AUTOSTART_PARAM = Param("autostart", bool, True, "", None,
                        "configure and activate right after start (false: wait in 'unconfigured' for the lifecycle "
                        "transitions: bringup, a launch file, `ros2 lifecycle set`)")


class ManagedPamNode(LifecycleNodeMixin, PamNode):
    """A PamNode with the managed-node state machine (rclpy.lifecycle; `~/change_state`,
    `~/get_state`), as ros2_canopen's drivers and ros2_control's hardware components have.

    Subclasses implement ``configure()`` (open the bus), ``activate()`` (drive / publish),
    ``deactivate()`` (all safe, nothing published) and ``cleanup()`` (close the bus); ``on_exit()``
    leaves the hardware safe from any state. A ParamError or a missing file in a transition fails
    it with one log line (the node stays where it was); any other exception is an error: the node
    goes safe (``on_exit``) and back to 'unconfigured' (ErrorProcessing)."""

    def __init__(self, name: str, **kwargs):
        PamNode.__init__(self, name, **kwargs)
        LifecycleNodeMixin.__init__(self, enable_communication_interface=True)
        self.configured = False
        self.active = False
        self.transition_error: str | None = None  # why the last transition failed

    def _transition(self, what: str, step, flag: str, value: bool, said: str) -> TransitionCallbackReturn:
        """Run one transition's step with ``flag`` (configured/active) already at its new value (the
        step's own tick() acts on it); a failed step that was to enable something disables it again,
        one that was to disable keeps it disabled (the safe side)."""
        self.transition_error = None
        setattr(self, flag, value)
        try:
            step()
        except Exception as e:
            user = isinstance(e, (ParamError, FileNotFoundError))
            self.transition_error = str(e) if user else f"{type(e).__name__}: {e}"
            self.get_logger().error(f"{what} failed: {self.transition_error}")
            if value:
                setattr(self, flag, False)
            return TransitionCallbackReturn.FAILURE if user else TransitionCallbackReturn.ERROR
        self.get_logger().info(said)
        # the new state in /diagnostics at once, the period from here (diagnostic_updater's
        # force_update): a respawned valve driver was seen 'active' up to a period after it was
        self._diag_timer.reset()
        self._publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("configure", self.configure, "configured", True, "configured (inactive)")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("activate", self.activate, "active", True, "active")

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("deactivate", self.deactivate, "active", False, "inactive")

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("cleanup", self.cleanup, "configured", False, "cleaned up (unconfigured)")

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = self.configured = False
        self.on_exit()
        self.get_logger().info("finalized")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = self.configured = False
        self.on_exit()
        self.get_logger().error(f"error processing after '{state.label}': safe, unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def configure(self):
        pass

    def activate(self):
        pass

    def deactivate(self):
        pass

    def cleanup(self):
        pass

    def lifecycle_label(self) -> str:
        return "active" if self.active else "inactive" if self.configured else "unconfigured"


def finalize(node: ManagedPamNode) -> None:
    """The shutdown transition on exit (SIGINT/SIGTERM): safe, and announced on ~/transition_event,
    so a subscriber (the controller) tells a normal stop from lost data."""
    try:
        node.trigger_shutdown()
    except Exception:  # already finalized: nothing to announce
        pass


def autostart(node) -> str | None:
    """``autostart``: a managed node configures and activates itself (plain `ros2 run`); returns
    why that failed, or None (also for a node that is not managed or waits for its manager)."""
    if not isinstance(node, ManagedPamNode) or not node.p.get("autostart", True):
        return None
    for what, trigger in (("configure", node.trigger_configure), ("activate", node.trigger_activate)):
        if trigger() != TransitionCallbackReturn.SUCCESS:
            return f"{node.get_name()}: {what} failed: {node.transition_error or 'see its log'}"
    return None


class RateMeter:
    """Events per second between two reads (for the loop/publish rates in diagnostics)."""

    def __init__(self):
        self.count = 0
        self._mark = (time.monotonic(), 0)

    def tick(self):
        self.count += 1

    def rate(self) -> float:
        now = time.monotonic()
        t0, n0 = self._mark
        self._mark = (now, self.count)
        return (self.count - n0) / (now - t0) if now > t0 else 0.0


class LatestValues:
    """The last ``n`` floats, in an array filled at start: the memory is all there before the
    first value (a deque of Python floats grows as it fills, which a soak reads as growth)."""

    def __init__(self, n: int):
        import numpy as np
        self._a = np.full(n, np.nan)  # written now, so its pages count in RSS from the start
        self._i = self._n = 0

    def append(self, x: float):
        self._a[self._i] = x
        self._i = (self._i + 1) % len(self._a)
        self._n = min(self._n + 1, len(self._a))

    def __len__(self) -> int:
        return self._n

    def values(self):
        """A copy of the values held (oldest first order not kept: for percentiles)."""
        return self._a[:self._n].copy()

    def p50_p99_ms(self, name: str) -> dict:
        """``{name}_p50_ms`` and ``{name}_p99_ms`` of values held in seconds (NaN while there are none)."""
        import numpy as np
        if not self._n:
            return {f"{name}_p50_ms": math.nan, f"{name}_p99_ms": math.nan}
        p50, p99 = np.percentile(self.values(), (50, 99)) * 1e3
        return {f"{name}_p50_ms": float(p50), f"{name}_p99_ms": float(p99)}


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def load_actuator(node: PamNode):
    """The static model from the node's muscle_file/rig_file parameters."""
    from ..model import Muscle, RotaryActuator, load_load, load_muscle, load_rig
    from ..paths import config_file
    rig_path = config_file(node.p["rig_file"])
    return RotaryActuator(Muscle(load_muscle(config_file(node.p["muscle_file"]))), load_rig(rig_path),
                          load_load(rig_path))


def run(factory: Callable[[], Node | list], args=None) -> int:
    """Start rclpy, build the node (or a list of nodes: composition in one process), spin until
    SIGINT/SIGTERM; returns the process exit code.

    EventsExecutor is spun with a timeout: in this rclpy wheel an untimed spin burns a core and
    ignores signals. A bad parameter or a missing file ends the process with one line naming it
    (exit 2); any other exception while building the node is a bug and keeps its traceback.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    try:
        init_ros(args, **catch_signals())
    except _rclpy.RCLError as e:  # e.g. an unparsable --params-file: one line, no traceback
        print(f"[ERROR] {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    nodes, executor, spare = [], None, None
    try:
        if os.environ.pop(SPARE_ENV, None):
            spare = rclpy.create_node(re.sub(r"\W", "_", Path(sys.argv[0]).name) + "_spare",
                                      enable_rosout=False, start_parameter_services=False)
            if not _wait_for_go():
                return 0
        try:
            made = factory()
            nodes = list(made) if isinstance(made, (list, tuple)) else [made]
        except (ParamError, FileNotFoundError) as e:  # the user's to fix: one line (a bug keeps its traceback)
            print(f"[ERROR] {e}", file=sys.stderr)
            return 2
        if spare is not None:  # the node's own participant is the spare's, discovered long ago
            spare.destroy_node()
            spare = None
        for node in nodes:
            failed = autostart(node)
            if failed:
                print(f"[ERROR] {failed}", file=sys.stderr)
                return 2
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        # fewer and shorter GC pauses in the 500 Hz loop: what start-up made lives for good
        gc.collect()
        gc.freeze()
        gc.set_threshold(20000, 50, 50)
        try:
            while rclpy.ok() and not signalled():
                executor.spin_once(timeout_sec=0.05)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
    finally:
        try:
            for node in nodes:  # in order: the valve driver, listed first, closes the valves first
                if getattr(node, "_ack_pub", None) is not None:  # a lockstep plant no longer waits for it
                    node._acknowledge(end=True)
                if isinstance(node, ManagedPamNode):
                    finalize(node)
                node.on_exit()
        finally:
            # a node whose construction failed (a bad parameter) is destroyed here too, before the
            # context: left to the garbage collector it came after rclpy.shutdown, where rclpy can
            # hang (close_ros); suspected where a node started with a bad file did not exit in 20 s
            close_ros(executor, nodes + [n for n in _BUILT if n not in nodes] + ([spare] if spare is not None else []))
    return 0


def _wait_for_go() -> bool:
    """A spare process (bringup --respawn) has made its imports and joined the DDS domain (a
    participant is made with its first node: the placeholder) when it gets here; it builds its node
    once a line comes on stdin. A respawn then skips the interpreter's start, the imports and the
    participant's discovery (docs/reliability.md). False when told to stop instead (EOF, SIGINT)."""
    while not signalled():
        if select.select([sys.stdin], [], [], 0.1)[0]:
            return bool(sys.stdin.readline())
    return False
