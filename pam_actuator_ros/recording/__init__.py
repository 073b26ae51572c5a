"""Recording topics to a rosbag2 (MCAP storage) with the `rosbags` library.

``TopicRecorder`` subscribes (serialized, no decoding cost) to every topic under the given
namespaces plus /diagnostics as they appear, writes them to the bag and hands selected topics,
decoded, to callbacks (the demo's ground-truth traces).
"""
from .recorder import TopicRecorder

__all__ = ["TopicRecorder"]
