"""The launch files' node actions, written once (needs launch and launch_ros: a full ROS 2 install).

Like `bringup`: the managed nodes (valve_driver, sensor_bridge) start as launch_ros LifecycleNodes
with autostart off; the launch configures each of them when its process starts and activates it
when it reaches 'inactive' from 'configuring'. ``respawn``/``respawn_delay`` are launch_ros' own options.
``composed`` (rig|arm, like `bringup --composed`): one process hosts some of the nodes on an in-process
bus; its managed nodes autostart there (a LifecycleNode action drives one node per process)."""
from __future__ import annotations

from ..nodes.registry import MANAGED_NODES


def _on(flag):
    """A launch argument's 'true' (1, true, yes, any case) as a substitution launch_ros evaluates."""
    from launch.substitutions import PythonExpression
    return PythonExpression(["'", flag, "'.lower() in ('1', 'true', 'yes')"])


def node_actions(names, parameters, namespace, respawn, respawn_delay) -> list:
    """One action per node of ``names`` (registry order), plus the lifecycle events of the managed ones."""
    from launch.actions import EmitEvent, RegisterEventHandler
    from launch.event_handlers import OnProcessStart
    from launch.events import matches_action
    from launch_ros.actions import LifecycleNode, Node
    from launch_ros.event_handlers import OnStateTransition
    from launch_ros.events.lifecycle import ChangeState
    from lifecycle_msgs.msg import Transition

    common = dict(package="pam_actuator_ros", namespace=namespace, output="screen", respawn=_on(respawn),
                  respawn_delay=respawn_delay)
    out = []
    for n in names:
        if n not in MANAGED_NODES:
            out.append(Node(executable=n, name=n, parameters=list(parameters), **common))
            continue
        node = LifecycleNode(executable=n, name=n, parameters=[*parameters, {"autostart": False}], **common)

        def change(transition_id, node=node):
            return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                               transition_id=transition_id))
        out += [node,
                # configure once the process is up, also after a respawn (it starts unconfigured again);
                # the request waits for the node's change_state service
                RegisterEventHandler(OnProcessStart(target_action=node,
                                                    on_start=[change(Transition.TRANSITION_CONFIGURE)])),
                RegisterEventHandler(OnStateTransition(target_lifecycle_node=node, start_state="configuring",
                                                       goal_state="inactive",
                                                       entities=[change(Transition.TRANSITION_ACTIVATE)]))]
    return out


def composed_actions(composed, parameters, namespace, respawn, respawn_delay) -> list:
    """The simulated graph's actions for ``composed`` ('' or 'none': every node its own process; 'rig'
    or 'arm': that composed process, unnamed so each of its nodes keeps its own name, plus the nodes
    it does not host). Called at launch time with the argument's value (an OpaqueFunction)."""
    from launch_ros.actions import Node

    from ..cli.bringup import COMPOSED_PROCESS, composed_nodes, composed_overlay
    from ..nodes.registry import NODES
    composed = (composed or "none").strip().lower()
    if composed == "none":
        return node_actions(NODES, parameters, namespace, respawn, respawn_delay)
    if composed not in COMPOSED_PROCESS:
        raise ValueError(f"composed:={composed}: expected none, {' or '.join(COMPOSED_PROCESS)}")
    process = COMPOSED_PROCESS[composed]
    rest = [n for n in composed_nodes(tuple(NODES), process) if n != process]
    host = Node(package="pam_actuator_ros", executable=process, namespace=namespace, output="screen",
                parameters=[*parameters, composed_overlay("pam_virtual")],
                respawn=_on(respawn), respawn_delay=respawn_delay)
    return [host] + node_actions(rest, parameters, namespace, respawn, respawn_delay)
