"""Subscribe to whatever is published under some namespaces and write it to an MCAP rosbag2."""
from __future__ import annotations

import importlib
import threading
from pathlib import Path
from typing import Callable

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message


def message_class(type_name: str):
    """'sensor_msgs/msg/JointState' → the Python message class (rosidl_runtime_py is not here)."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class TopicRecorder:
    def __init__(self, node: Node, bag_path: Path | None, prefixes=("/pam",), extra_topics=("/diagnostics",),
                 scan_period=0.5):
        self.node = node
        self.prefixes = tuple(p.rstrip("/") + "/" for p in prefixes)
        self.extra = set(extra_topics)
        self.callbacks: dict[str, list[Callable]] = {}
        self.sinks: list[Callable] = []  # sink(topic, type_name, cdr_bytes, t_ns) for every message
        self.types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self._subs = {}
        self._lock = threading.Lock()
        self.writer = None
        self._conns = {}
        if bag_path is not None:
            from rosbags.rosbag2 import StoragePlugin, Writer
            from rosbags.typesys import Stores, get_typestore
            self._typestore = get_typestore(Stores.ROS2_JAZZY)
            self.writer = Writer(Path(bag_path), version=9, storage_plugin=StoragePlugin.MCAP)
            self.writer.open()
        self._scan()
        self._timer = node.create_timer(scan_period, self._scan)

    def on(self, topic: str, callback: Callable):
        """Call ``callback(msg, t_receive_ns)`` with the decoded message of ``topic``."""
        self.callbacks.setdefault(topic, []).append(callback)

    def add_sink(self, sink: Callable):
        """Call ``sink(topic, type_name, cdr_bytes, t_receive_ns)`` for every message of every topic."""
        self.sinks.append(sink)

    def _wanted(self, name: str) -> bool:
        return name in self.extra or name.startswith(self.prefixes)

    def _scan(self):
        for name, types in self.node.get_topic_names_and_types():
            if name in self._subs or not self._wanted(name) or not types:
                continue
            try:
                cls = message_class(types[0])
            except (ImportError, AttributeError, ValueError):
                continue
            if self.writer is not None:
                try:
                    self._conns[name] = self.writer.add_connection(name, types[0], typestore=self._typestore)
                except Exception:  # a type the typestore does not know: record nothing of it
                    self._conns[name] = None
            self.types[name] = types[0]
            qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
            self._subs[name] = self.node.create_subscription(
                cls, name, lambda data, n=name, c=cls: self._on_raw(n, c, data), qos, raw=True)

    def _on_raw(self, name, cls, data: bytes):
        t = self.node.get_clock().now().nanoseconds
        self.counts[name] = self.counts.get(name, 0) + 1
        conn = self._conns.get(name)
        if conn is not None:
            with self._lock:
                self.writer.write(conn, t, data)
        for sink in self.sinks:
            sink(name, self.types[name], data, t)
        cbs = self.callbacks.get(name)
        if cbs:
            msg = deserialize_message(data, cls)
            for cb in cbs:
                cb(msg, t)

    def close(self):
        self._timer.cancel()
        for s in self._subs.values():
            self.node.destroy_subscription(s)
        self._subs.clear()
        if self.writer is not None:
            with self._lock:
                self.writer.close()
            self.writer = None
