"""Every node of one simulated arm in one process (the lowest-CPU configuration).

composed_rig's three nodes (valve_driver, sensor_bridge, simulated_plant on an in-process
python-can `virtual` bus) plus stiffness_manager, feedforward and position_controller, all on one
EventsExecutor. A message between two nodes of one process is delivered inside Fast DDS (about
9 µs here, against 110 µs for its publisher and 190 µs for its subscriber across processes), and
the controller's five topics at 250 Hz were most of what the separate control processes cost.
The pressure loop still runs in the valve driver's CAN thread. Node names, parameters and topics
are exactly those of the separate executables.
"""
import sys

from ._runtime import run

#: the interpreter's thread switch interval here (default 5 ms): the executor, which runs all six
#: nodes' callbacks, and the CAN threads (pressure loop, emulated devices) share one GIL, near full
#: on large steps. At 1 ms the controller's commands reached the valve driver sooner: outer-loop
#: p99 7.8 against 24.7 ms (median of 12 demo pairs, lower in 10); the step and sine goals met about
#: as often (docs/performance.md). composed_rig keeps the default: there it showed no gain.
SWITCH_INTERVAL_S = 0.001


def _nodes():
    from .composed_rig import _nodes as rig_nodes
    from .feedforward import FeedForwardNode
    from .position_controller import PositionControllerNode
    from .stiffness_manager import StiffnessManagerNode
    # the valve driver stays first: on exit it closes the valves before any other node ends
    return rig_nodes() + [StiffnessManagerNode(), FeedForwardNode(), PositionControllerNode()]


def main(args=None):
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    raise SystemExit(run(_nodes, args))


if __name__ == "__main__":
    main()
