"""valve_driver and sensor_bridge are managed nodes: each transition, requested through the
standard `~/change_state` service, does what it promises to the valves, the devices and the
topics. In-process (one executor, the composed rig's virtual bus) against the emulated devices."""
from __future__ import annotations

import time

import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.experimental import EventsExecutor
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import UInt8

from pam_actuator_ros.nodes._runtime import autostart
from pam_actuator_ros.nodes.signals import close_ros
from pam_actuator_ros.paths import config_file

ATM = 101325.0
MANAGED = ("valve_driver", "sensor_bridge")


class Rig:
    """The composed rig's three nodes with autostart off, a probe node and one executor."""

    def __init__(self, tmp_path, **params):
        from pam_actuator_ros.nodes.sensor_bridge import SensorBridge
        from pam_actuator_ros.nodes.simulated_plant import SimulatedPlant
        from pam_actuator_ros.nodes.valve_driver import ValveDriver
        overlay = tmp_path / "lifecycle.yaml"
        overlay.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
            "can.interface": "virtual", "can.channel": f"pam_lifecycle_{id(self)}", "autostart": False, **params}}}))
        rclpy.init(args=["test_lifecycle", "--ros-args", "-r", "__ns:=/pam", "--params-file",
                         str(config_file("sim.yaml")), "--params-file", str(overlay)])
        self.plant = SimulatedPlant()
        self.driver, self.bridge = ValveDriver(), SensorBridge()
        self.probe = rclpy.create_node("lifecycle_probe", namespace="/pam")
        self.ex = EventsExecutor()
        for n in (self.driver, self.bridge, self.plant, self.probe):
            self.ex.add_node(n)
        self.states, self.joint_states = [], []
        self.probe.create_subscription(UInt8, "valves/state", lambda m: self.states.append((time.monotonic(), m.data)),
                                       100)
        self.probe.create_subscription(JointState, "joint_states", lambda m: self.joint_states.append(time.monotonic()),
                                       100)
        self.lifecycle = []  # (node, its lifecycle value) of each /diagnostics status of a managed node
        self.probe.create_subscription(DiagnosticArray, "/diagnostics", self._diagnostics, 100)
        self.commands = [self.probe.create_publisher(FluidPressure, f"muscle_{i}/pressure_command", 10)
                         for i in (1, 2)]
        self.change = {n: self.probe.create_client(ChangeState, f"{n}/change_state") for n in MANAGED}
        self.get = {n: self.probe.create_client(GetState, f"{n}/get_state") for n in MANAGED}

    def _diagnostics(self, msg):
        for st in msg.status:
            node = st.name.rsplit("/", 1)[-1]
            if node in MANAGED:
                self.lifecycle.append((node, {kv.key: kv.value for kv in st.values}.get("lifecycle")))

    def spin(self, seconds, until=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)
            if until is not None and until():
                return True
        return until() if until is not None else True

    def call(self, client, request):
        assert client.wait_for_service(timeout_sec=0) or self.spin(5, client.service_is_ready), client.srv_name
        future = client.call_async(request)
        assert self.spin(5, future.done), f"{client.srv_name} did not answer"
        return future.result()

    def transition(self, node, transition_id) -> bool:
        return self.call(self.change[node], ChangeState.Request(transition=Transition(id=transition_id))).success

    def state(self, node) -> str:
        return self.call(self.get[node], GetState.Request()).current_state.label

    def command(self, p_gauge):
        for pub in self.commands:
            pub.publish(FluidPressure(fluid_pressure=p_gauge + ATM))

    def close(self):
        for n in (self.driver, self.bridge, self.plant):
            n.on_exit()
        close_ros(self.ex, [self.driver, self.bridge, self.plant, self.probe])


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def test_each_transition_does_what_it_promises(rig):
    devices = lambda: set(rig.plant.rig.states.values())  # noqa: E731
    # unconfigured: no bus opened, the devices never started, nothing published
    rig.spin(0.5)
    assert {rig.state(n) for n in MANAGED} == {"unconfigured"}
    assert rig.driver.master is None and rig.bridge.rx is None
    assert devices() == {"PRE-OPERATIONAL"} and not rig.joint_states and not rig.states

    # configure: the bus is open, the master's heartbeat runs; the devices stay PRE-OPERATIONAL,
    # a pressure command is ignored and counted, nothing is published
    assert all(rig.transition(n, Transition.TRANSITION_CONFIGURE) for n in MANAGED)
    assert {rig.state(n) for n in MANAGED} == {"inactive"}
    assert rig.driver.master is not None and rig.bridge.rx is not None
    rig.spin(0.6, lambda: False)  # a few commands, several NMT-start retry periods
    rig.command(200e3)
    rig.spin(0.3)
    assert devices() == {"PRE-OPERATIONAL"}
    assert rig.driver.counters.get("ignored_while_inactive", 0) >= 1
    assert rig.plant.rig.outputs == 0 and not rig.joint_states and not rig.states

    # activate: the devices go OPERATIONAL, joint_states flows, the pressure commands open valves
    assert all(rig.transition(n, Transition.TRANSITION_ACTIVATE) for n in MANAGED)
    assert rig.spin(3, lambda: devices() == {"OPERATIONAL"}), rig.plant.rig.states
    assert rig.spin(3, lambda: len(rig.joint_states) > 10)

    def opened():
        rig.command(200e3)
        return any(bits for _, bits in rig.states)
    assert rig.spin(3, opened), "the active driver never opened a valve for a 200 kPa command"

    # deactivate while regulating: all closed at once, devices PRE-OPERATIONAL, nothing published
    rig.command(200e3)
    assert rig.transition("valve_driver", Transition.TRANSITION_DEACTIVATE)
    assert rig.transition("sensor_bridge", Transition.TRANSITION_DEACTIVATE)
    t_off = time.monotonic()
    assert rig.spin(1, lambda: rig.plant.rig.outputs == 0)
    assert rig.spin(2, lambda: devices() == {"PRE-OPERATIONAL"}), rig.plant.rig.states
    assert rig.states[-1][1] == 0, "the last valves/state is not 'all closed'"
    rig.spin(0.1)
    grace = time.monotonic()  # what was in flight has arrived by now
    n_states, n_js = len(rig.states), len(rig.joint_states)
    for _ in range(20):
        rig.command(200e3)
        rig.spin(0.05)
    assert rig.plant.rig.outputs == 0 and devices() == {"PRE-OPERATIONAL"}
    assert len(rig.states) == n_states and len(rig.joint_states) == n_js, "an inactive node published"
    assert grace - t_off < 1.0

    # cleanup: the bus is closed; configure and activate again bring the rig back
    assert all(rig.transition(n, Transition.TRANSITION_CLEANUP) for n in MANAGED)
    assert {rig.state(n) for n in MANAGED} == {"unconfigured"}
    assert rig.driver.master is None and rig.bridge.rx is None
    for n in MANAGED:
        assert rig.transition(n, Transition.TRANSITION_CONFIGURE) and rig.transition(n, Transition.TRANSITION_ACTIVATE)
    assert rig.spin(3, lambda: devices() == {"OPERATIONAL"}), rig.plant.rig.states


def test_each_transition_is_reported_at_once_not_a_period_later(tmp_path):
    """With a 60-s diagnostics period: the first status on discovery, then one after every
    transition. Before, a respawned valve driver was seen 'active' up to a period after it was."""
    rig = Rig(tmp_path, **{"diagnostic_updater.period": 60.0})
    try:
        assert rig.spin(5, lambda: {n for n, _ in rig.lifecycle} == set(MANAGED)), rig.lifecycle
        for tid, label in ((Transition.TRANSITION_CONFIGURE, "inactive"), (Transition.TRANSITION_ACTIVATE, "active"),
                           (Transition.TRANSITION_DEACTIVATE, "inactive")):
            for n in MANAGED:
                assert rig.transition(n, tid)
                assert rig.spin(2, lambda: rig.lifecycle[-1] == (n, label)), (label, rig.lifecycle[-3:])
    finally:
        rig.close()


def test_a_failed_configure_leaves_the_node_unconfigured_and_autostart_says_why(rig):
    rig.driver.p.update({"can.io_eds": "no_such_module.eds", "autostart": True})
    failed = autostart(rig.driver)
    assert failed and "configure failed" in failed and "no_such_module.eds" in failed
    assert rig.state("valve_driver") == "unconfigured" and rig.driver.master is None
    rig.spin(0.3)
    assert rig.plant.rig.outputs == 0 and set(rig.plant.rig.states.values()) == {"PRE-OPERATIONAL"}


def test_an_exception_in_a_transition_closes_everything_and_returns_to_unconfigured(rig):
    assert rig.transition("valve_driver", Transition.TRANSITION_CONFIGURE)
    assert rig.driver.master is not None

    def broken():
        raise ZeroDivisionError("a bug in activate")
    rig.driver.activate = broken
    assert not rig.transition("valve_driver", Transition.TRANSITION_ACTIVATE)
    assert rig.state("valve_driver") == "unconfigured"  # ErrorProcessing -> unconfigured
    assert rig.driver.master is None and not rig.driver.active and not rig.driver.configured
    assert "ZeroDivisionError" in rig.driver.transition_error
    rig.spin(0.3)
    assert rig.plant.rig.outputs == 0 and set(rig.plant.rig.states.values()) == {"PRE-OPERATIONAL"}
    del rig.driver.activate  # the class's again: configured and activated anew, it drives the devices
    assert rig.transition("valve_driver", Transition.TRANSITION_CONFIGURE)
    assert rig.transition("valve_driver", Transition.TRANSITION_ACTIVATE)
    assert rig.spin(3, lambda: set(rig.plant.rig.states.values()) == {"OPERATIONAL"}), rig.plant.rig.states
