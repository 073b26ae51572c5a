"""The package's nodes, written once: name -> "module:Class", in start order (the plant first, the
controller last). Console scripts (setup.py), bringup, the launch files, the reference docs and
the tests derive from it. Imports nothing, so setup.py and launch files can read it cheaply."""

NODES = {
    "simulated_plant": "pam_actuator_ros.nodes.simulated_plant:SimulatedPlant",
    "valve_driver": "pam_actuator_ros.nodes.valve_driver:ValveDriver",
    "sensor_bridge": "pam_actuator_ros.nodes.sensor_bridge:SensorBridge",
    "stiffness_manager": "pam_actuator_ros.nodes.stiffness_manager:StiffnessManagerNode",
    "feedforward": "pam_actuator_ros.nodes.feedforward:FeedForwardNode",
    "position_controller": "pam_actuator_ros.nodes.position_controller:PositionControllerNode",
}
#: what runs on the rig: every node but the simulated plant
HARDWARE_NODES = tuple(n for n in NODES if n != "simulated_plant")
#: managed (lifecycle) nodes, in the order their transitions are driven: the NMT master first
MANAGED_NODES = ("valve_driver", "sensor_bridge")
#: the nodes the composed_rig process hosts, in its start order (the plant's devices on the bus first)
COMPOSED_RIG_NODES = ("simulated_plant", "valve_driver", "sensor_bridge")
#: the composed processes and the nodes each hosts: composed_arm is the whole simulated arm
COMPOSED = {"composed_rig": COMPOSED_RIG_NODES, "composed_arm": tuple(NODES)}


def hosts(node: str) -> tuple[str, ...]:
    """The processes that can run ``node``: its own executable and each composed process hosting it."""
    return (node,) + tuple(p for p, hosted in COMPOSED.items() if node in hosted)


#: executables besides the nodes: the composed processes and the user-facing CLI
EXTRA_SCRIPTS = {"composed_rig": "pam_actuator_ros.nodes.composed_rig:main",
                 "composed_arm": "pam_actuator_ros.nodes.composed_arm:main",
                 "pam-actuator": "pam_actuator_ros.cli.main:main"}


#: set in a spare's environment (bringup --respawn): the process waits for a line on stdin before
#: it builds its node (nodes._runtime.run)
SPARE_ENV = "PAM_SPARE"


def console_scripts() -> list[str]:
    """setup.py's entry points: one per node (its module's main) plus the extras."""
    return ([f"{n} = {path.split(':')[0]}:main" for n, path in NODES.items()]
            + [f"{n} = {target}" for n, target in EXTRA_SCRIPTS.items()])
