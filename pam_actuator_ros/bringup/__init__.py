"""Starting and stopping the node graph as processes (used by `bringup`, `demo`, tests, benchmarks).

graph.py has no rclpy: it spawns the console scripts with `--ros-args` and tears them down in the
safe order (valves closed first); lifecycle.py drives the managed nodes' transitions over ROS.
"""
from .graph import NODE_ORDER, GraphError, NodeGraph

__all__ = ["NODE_ORDER", "NodeGraph", "GraphError"]
