"""Every node of one simulated arm in one process (the lowest-CPU configuration).

composed_rig's three nodes (valve_driver, sensor_bridge, simulated_plant on an in-process
python-can `virtual` bus) plus stiffness_manager, feedforward and position_controller, all on one
EventsExecutor. A message between two nodes of one process is delivered inside Fast DDS (about
9 µs here, against 110 µs for its publisher and 190 µs for its subscriber across processes), and
the controller's five topics at 250 Hz were most of what the separate control processes cost.
The pressure loop still runs in the valve driver's CAN thread. Node names, parameters and topics
are exactly those of the separate executables.
"""
from ._runtime import run


def _nodes():
    from .composed_rig import _nodes as rig_nodes
    from .feedforward import FeedForwardNode
    from .position_controller import PositionControllerNode
    from .stiffness_manager import StiffnessManagerNode
    # the valve driver stays first: on exit it closes the valves before any other node ends
    return rig_nodes() + [StiffnessManagerNode(), FeedForwardNode(), PositionControllerNode()]


def main(args=None):
    raise SystemExit(run(_nodes, args))


if __name__ == "__main__":
    main()
