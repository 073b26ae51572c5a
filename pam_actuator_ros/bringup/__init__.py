"""Starting and stopping the node graph as processes (used by `bringup`, `demo`, tests, benchmarks).

No rclpy here: this module only spawns the console scripts with `--ros-args` and tears them down
in the safe order (valves closed first).
"""
from .graph import NODE_ORDER, GraphError, NodeGraph

__all__ = ["NODE_ORDER", "NodeGraph", "GraphError"]
