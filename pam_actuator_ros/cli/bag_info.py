"""`pam-actuator bag-info DIR`: what a recording holds (the demo's out/demo/recording, any rosbag2
directory): duration, and per topic its type and message count — `ros2 bag info` without ROS, via
rosbags."""
from __future__ import annotations

from pathlib import Path

from .main import UsageError


def add_arguments(p):
    p.add_argument("bag", help="rosbag2 directory (with metadata.yaml), e.g. out/demo/recording")


def run(args) -> int:
    from rosbags.rosbag2 import Reader
    path = Path(args.bag)
    if not (path / "metadata.yaml").is_file():
        raise UsageError(f"{path}: not a rosbag2 directory (no metadata.yaml)")
    with Reader(path) as reader:
        duration = reader.duration * 1e-9
        print(f"bag: {path}")
        files = sorted(p.name for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
        print(f"duration: {duration:.3f} s, messages: {reader.message_count}, files: {', '.join(files)}")
        width = max((len(c.topic) for c in reader.connections), default=5)
        for c in sorted(reader.connections, key=lambda c: c.topic):
            print(f"  {c.topic:<{width}}  {c.msgcount:>8}  {c.msgtype}")
    return 0
