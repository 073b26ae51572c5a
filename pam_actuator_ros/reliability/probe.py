"""An in-process rclpy node that watches a running graph: ground truth (sim/valve_outputs,
sim/joint_states), the valve driver's valves/state, the controller's pressure commands,
/diagnostics per node; publishes set-points
and sets other nodes' parameters. Its own rclpy context, EventsExecutor spun with timeouts."""
from __future__ import annotations

import time

import rclpy
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile


class GraphProbe:
    """``clock``: a lockstep plant's clock topic; the probe's node then runs on that simulated
    time (``node.get_clock()``), the lists keep their arrival times on the wall clock."""

    def __init__(self, namespace: str = "/pam", name: str = "reliability_probe", clock: str | None = None):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import FluidPressure, JointState
        from std_msgs.msg import Float64, UInt8
        self.ns = namespace.rstrip("/")
        self.ctx = Context()
        from ..nodes._runtime import network_defaults
        network_defaults()
        rclpy.init(context=self.ctx)
        sim = {}
        if clock is not None:
            from rclpy.parameter import Parameter
            sim = {"parameter_overrides": [Parameter("use_sim_time", value=True)],
                   "cli_args": ["--ros-args", "-r", f"/clock:={clock}"]}
        self.node = rclpy.create_node(name, namespace=namespace, context=self.ctx, **sim)
        self.ex = EventsExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.valves: list[tuple[float, int]] = []  # sim/valve_outputs (ground truth)
        self.valve_state: list[tuple[float, int]] = []  # valves/state (as written to the bus)
        self.angle: list[tuple[float, float]] = []  # sim/joint_states position
        self.pressure_commands: list[tuple[float, int, float]] = []  # (t, muscle 1|2, absolute Pa)
        self.pressures: list[tuple[float, int, float]] = []  # sim/muscle_N/pressure (ground truth), same form
        self.diag: dict[str, tuple[int, str, dict, float]] = {}  # node -> (level, message, values, t)
        self.diag_history: list[tuple[float, str, int, str]] = []
        self.diag_stamp: dict[str, float] = {}  # node -> header stamp of its last status (wall clock, s)
        q = QoSProfile(depth=1000)
        n = self.node
        n.create_subscription(UInt8, "sim/valve_outputs", lambda m: self.valves.append((time.monotonic(), m.data)), q)
        n.create_subscription(UInt8, "valves/state", lambda m: self.valve_state.append((time.monotonic(), m.data)), q)
        n.create_subscription(JointState, "sim/joint_states", self._on_js, q)
        n.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        for i in (1, 2):
            n.create_subscription(FluidPressure, f"muscle_{i}/pressure_command",
                                  lambda m, i=i: self.pressure_commands.append((time.monotonic(), i,
                                                                                m.fluid_pressure)), q)
            n.create_subscription(FluidPressure, f"sim/muscle_{i}/pressure",
                                  lambda m, i=i: self.pressures.append((time.monotonic(), i, m.fluid_pressure)), q)
        self.pub_angle = n.create_publisher(Float64, "target_angle", 10)
        self._Float64 = Float64
        self._clients = {}

    def _on_js(self, m):
        if m.position:
            self.angle.append((time.monotonic(), float(m.position[0])))

    def _on_diag(self, m):
        now = time.monotonic()
        stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        for st in m.status:
            name = st.name.rsplit("/", 1)[-1] if st.name.startswith(self.ns + "/") else st.name
            vals = {kv.key: kv.value for kv in st.values}
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            self.diag[name] = (level, st.message, vals, now)
            self.diag_stamp[name] = stamp
            self.diag_history.append((now, name, level, st.message))
        if len(self.diag_history) > 20000:
            del self.diag_history[:10000]

    # --- spinning ------------------------------------------------------------------------
    def spin_for(self, seconds: float, each=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)
            if each is not None:
                each(time.monotonic())

    def spin_until(self, cond, timeout: float = 15.0, each=None) -> bool:
        end = time.monotonic() + timeout
        while not cond() and time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)
            if each is not None:
                each(time.monotonic())
        return bool(cond())

    # --- inputs --------------------------------------------------------------------------
    def target(self, angle_rad: float):
        self.pub_angle.publish(self._Float64(data=float(angle_rad)))

    def paced(self, angle, period: float = 0.02):
        """An ``each`` for spin_for/spin_until that publishes the target ``angle`` (rad, or a
        function of the time) every ``period`` s of wall time, as a user's node would: published
        on every spin (thousands a second) it kept feedforward and stiffness_manager at 30 % of a
        core each."""
        due = [0.0]

        def each(now):
            if now >= due[0]:
                due[0] = now + period
                self.target(angle(now) if callable(angle) else angle)
        return each

    def set_params(self, node: str, timeout: float = 5.0, **values) -> list[tuple[bool, str]]:
        """Set parameters of ``node`` (name within the namespace) and wait for the answer."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        cli = self._clients.get(node)
        if cli is None:
            cli = self._clients[node] = self.node.create_client(SetParameters, f"{self.ns}/{node}/set_parameters")
        self.spin_until(cli.service_is_ready, timeout)
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        fut = cli.call_async(req)
        self.spin_until(fut.done, timeout)
        if not fut.done():
            raise TimeoutError(f"set_parameters of {node} did not answer within {timeout} s")
        return [(r.successful, r.reason) for r in fut.result().results]

    # --- queries -------------------------------------------------------------------------
    def level(self, node: str):
        d = self.diag.get(node)
        return None if d is None else d[0]

    def diag_value(self, node: str, key: str, default=None):
        d = self.diag.get(node)
        return default if d is None else d[2].get(key, default)

    def fresh_diag(self, node: str, since: float, timeout: float = 5.0):
        """Wait for a diagnostics status of ``node`` *published* after ``since`` (monotonic);
        returns it or None. Judged by the message's header stamp, not by when this probe got to
        it: a probe busy publishing works through a backlog of old statuses, and one received
        late still holds the counters of the moment it was sent."""
        since_wall = time.time() - (time.monotonic() - since)
        self.spin_until(lambda: self.diag_stamp.get(node, 0.0) > since_wall, timeout)
        return self.diag[node] if self.diag_stamp.get(node, 0.0) > since_wall else None

    def close(self):
        from ..nodes.signals import close_ros
        close_ros(self.ex, [self.node], self.ctx)
