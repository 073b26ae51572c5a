"""Live view for Foxglove: the bridge serves the graph's topics on 127.0.0.1 over the Foxglove
WebSocket protocol, with ros2msg schemas and CDR data a client can subscribe to.

A minimal WebSocket client (RFC 6455 by hand, no extra dependency) plays Foxglove Studio:
handshake with subprotocol foxglove.sdk.v1, read serverInfo + advertise, subscribe to a
channel and receive its messageData frames; the payload is decoded back with rclpy.
"""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from test_bus_emulated import wait_for


class FoxgloveClient:
    def __init__(self, port: int, timeout=10.0):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                           "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self.buf += self.sock.recv(4096)
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        assert head.startswith(b"HTTP/1.1 101"), head
        self.channels: dict[str, dict] = {}
        self.server_info = None
        self.frames: dict[int, int] = {}  # frames read, by opcode (for failure messages)
        self.statuses: list[str] = []  # the server's status messages, in order
        self.subscribed: dict[int, int] = {}  # channel id -> subscription id

    def _need(self, n):
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self.buf += chunk

    def frame(self) -> tuple[int, bytes]:
        """The next whole frame. Nothing is consumed until all of it is in: a socket timeout in the
        middle of a frame (raised to pump) must not drop its header and misread every later frame."""
        self._need(2)
        b0, b1 = self.buf[0], self.buf[1]
        n, head = b1 & 0x7F, 2
        if n == 126:
            self._need(4)
            n, head = struct.unpack_from(">H", self.buf, 2)[0], 4
        elif n == 127:
            self._need(10)
            n, head = struct.unpack_from(">Q", self.buf, 2)[0], 10
        self._need(head + n)
        data, self.buf = self.buf[head:head + n], self.buf[head + n:]
        self.frames[b0 & 0x0F] = self.frames.get(b0 & 0x0F, 0) + 1
        return b0 & 0x0F, data

    def send_json(self, obj):
        payload = json.dumps(obj).encode()
        mask = os.urandom(4)
        hdr = bytes([0x81]) + (bytes([0x80 | len(payload)]) if len(payload) < 126
                               else bytes([0x80 | 126]) + struct.pack(">H", len(payload)))
        self.sock.sendall(hdr + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(payload)))

    def subscribe(self, channel_id: int, sub_id: int):
        self.subscribed[channel_id] = sub_id
        self.send_json({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": channel_id}]})

    def _on_status(self, msg):
        """foxglove-sdk 0.30.3 sends a channel's advertise before it enters the client's channel map:
        a subscribe that arrives in between (a busy host, the first channels) is refused with
        'Unknown channel ID' and never takes effect. Foxglove Studio subscribes on the advertise too;
        this client, like a robust one, subscribes again (until accepted) to a channel it was advertised."""
        self.statuses.append(msg.get("message", ""))
        m = re.fullmatch(r"Unknown channel ID: (\d+)", msg.get("message", ""))
        cid = int(m.group(1)) if m else None
        if cid in self.subscribed and any(c["id"] == cid for c in self.channels.values()):
            time.sleep(0.01)  # the server's advertising thread may still be descheduled: no busy resend
            self.subscribe(cid, self.subscribed[cid])

    def pump(self, until, timeout=15.0):
        """Read frames (advertisements update ``channels``) until ``until(opcode, data)`` is true."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                op, data = self.frame()
            except TimeoutError:  # nothing new for a while: keep waiting until the deadline
                continue
            if op == 1:
                msg = json.loads(data)
                if msg["op"] == "serverInfo":
                    self.server_info = msg
                elif msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["topic"]] = ch
                elif msg["op"] == "status":
                    self._on_status(msg)
            if until(op, data):
                return True
        return False

    def close(self):
        self.sock.close()


def test_client_reads_a_frame_whose_rest_comes_after_a_timeout():
    """The test client itself: a frame split by a socket timeout is read whole once the rest is in."""
    class Sock:
        def __init__(self, parts):
            self.parts = parts

        def recv(self, n):
            part = self.parts.pop(0)
            if part is None:
                raise TimeoutError
            return part
    c = FoxgloveClient.__new__(FoxgloveClient)
    payload = b"\x01" + b"x" * 200
    c.buf, c.frames = b"", {}
    c.sock = Sock([bytes([0x82, 126]) + struct.pack(">H", len(payload)) + payload[:50], None, payload[50:]])
    with pytest.raises(TimeoutError):
        c.frame()
    assert c.frame() == (2, payload)


def test_client_subscribes_again_when_the_server_refuses_an_advertised_channel():
    """The test client itself: the 'Unknown channel ID' a racing server sends for a channel it has
    advertised brings a second subscribe with the same id; one for a channel never advertised does not."""
    def text(obj):
        payload = json.dumps(obj).encode()
        return bytes([0x81, len(payload)]) + payload

    class Sock:
        def __init__(self, parts):
            self.parts, self.sent = parts, []

        def recv(self, n):
            return self.parts.pop(0)

        def sendall(self, data):
            self.sent.append(data)
    c = FoxgloveClient.__new__(FoxgloveClient)
    c.buf, c.frames, c.channels, c.statuses, c.subscribed, c.server_info = b"", {}, {}, [], {}, None
    c.sock = Sock([text({"op": "advertise", "channels": [{"id": 3, "topic": "/a"}]}),
                   text({"op": "status", "level": 2, "message": "Unknown channel ID: 3"}),
                   text({"op": "status", "level": 2, "message": "Unknown channel ID: 9"})])
    c.pump(lambda op, d: c.channels, 1)
    c.subscribe(3, 7)
    c.subscribe(9, 8)
    assert len(c.sock.sent) == 2
    c.pump(lambda op, d: len(c.statuses) == 2, 1)
    assert c.statuses == ["Unknown channel ID: 3", "Unknown channel ID: 9"]

    def unmasked(frame):  # a short masked text frame, as send_json writes it
        mask, payload = frame[2:6], frame[6:]
        return json.loads(bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))
    assert [unmasked(f) for f in c.sock.sent[2:]] == [unmasked(c.sock.sent[0])]
    assert unmasked(c.sock.sent[0]) == {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": 3}]}


def start_graph_bits(tmp_path, bin_dir):
    """The simulated plant behind a CAN bridge: real topics to serve."""
    from test_valve_driver import start_node

    from pam_actuator_ros.bus.bridge import start_bridge
    bproc, url = start_bridge()
    nodes = [start_node(bin_dir, "simulated_plant", url, tmp_path / "sp.log")]
    return bproc, nodes


def test_bridge_serves_topics_with_ros2msg_schema_and_cdr_data(tmp_path, bin_dir):
    from test_valve_driver import stop_node

    from pam_actuator_ros.bus.bridge import stop_bridge
    bproc, nodes = start_graph_bits(tmp_path, bin_dir)
    live = subprocess.Popen([sys.executable, "-m", "pam_actuator_ros.live", "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    client, line = None, ""
    try:
        line = live.stdout.readline()
        m = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
        assert m, line
        port = int(m.group(1))
        # bound on loopback only
        conns = [c for c in psutil.Process(live.pid).net_connections("tcp") if c.status == psutil.CONN_LISTEN]
        assert conns and all(c.laddr.ip == "127.0.0.1" for c in conns), conns
        client = FoxgloveClient(port, timeout=2.0)
        want = {"/pam/sim/joint_states", "/pam/sim/valve_outputs", "/diagnostics"}
        assert client.pump(lambda op, d: want <= set(client.channels), 30), sorted(client.channels)
        assert client.server_info is not None
        ch = client.channels["/pam/sim/joint_states"]
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
        assert ch["schemaName"] == "sensor_msgs/msg/JointState"
        assert "float64[] position" in ch["schema"] and "MSG: std_msgs/Header" in ch["schema"]
        client.subscribe(ch["id"], 7)
        got = []

        def data_frame(op, d):
            if op == 2 and d[0] == 0x01 and struct.unpack_from("<I", d, 1)[0] == 7:
                got.append(d[13:])
            return len(got) >= 5
        assert client.pump(data_frame, 15), (len(got), client.frames, client.statuses, ch)
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState
        msg = deserialize_message(bytes(got[-1]), JointState)
        assert len(msg.position) == 1 and abs(msg.position[0]) < 3.2
    finally:
        if client:
            client.close()
        live.send_signal(signal.SIGINT)
        rc = live.wait(timeout=15)
        print("foxglove bridge output:", line, live.stdout.read())  # shown when the test fails
        for n in nodes:
            stop_node(n)
        stop_bridge(bproc)
    assert rc == 0


def test_bringup_foxglove_serves_and_stops(tmp_path):
    proc = subprocess.Popen([str(Path(sys.executable).parent / "pam-actuator"), "bringup", "--sim", "--composed",
                             "--foxglove", "--foxglove-port", "0", "--log-dir", str(tmp_path / "logs")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        while True:
            line = proc.stdout.readline()
            assert line, "".join(lines)
            lines.append(line)
            m = re.search(r"\[foxglove\].*ws://127\.0\.0\.1:(\d+)", line)
            if m:
                break
        kids = psutil.Process(proc.pid).children(recursive=True)
        client = FoxgloveClient(int(m.group(1)), timeout=2.0)
        try:
            assert client.pump(lambda op, d: {"/pam/sim/joint_states", "/pam/valves/state"} <= set(client.channels),
                               40), sorted(client.channels)
        finally:
            client.close()
    finally:
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
    assert rc == 0, proc.stdout.read()
    assert wait_for(lambda: not any(k.is_running() and k.status() != psutil.STATUS_ZOMBIE for k in kids), 5)
