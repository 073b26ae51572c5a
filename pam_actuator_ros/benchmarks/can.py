"""`pam-actuator bench can`: frame round trip (median/p99) and sustained frames/s through the
python-can-remote bridge on 127.0.0.1, with the echo side in a separate process (as in the graph)."""
from __future__ import annotations

import statistics
import subprocess
import sys
import time

import can

from ..bus.bridge import _die_with_parent, start_bridge, stop_bridge
from ..bus.interfaces import open_bus

PING, PONG, FLOOD, DONE = 0x301, 0x302, 0x303, 0x304


def _echo(url: str):
    """Echo PING as PONG; count FLOOD frames and report the count on DONE."""
    bus = open_bus("remote", url)
    n = 0
    bus.send(can.Message(arbitration_id=PONG, data=b"ready", is_extended_id=False))
    try:
        while True:
            msg = bus.recv(5.0)
            if msg is None:
                break
            if msg.arbitration_id == PING:
                bus.send(can.Message(arbitration_id=PONG, data=msg.data, is_extended_id=False))
            elif msg.arbitration_id == FLOOD:
                n += 1
            elif msg.arbitration_id == DONE:
                bus.send(can.Message(arbitration_id=DONE, data=n.to_bytes(4, "little"), is_extended_id=False))
                break
    finally:
        bus.shutdown()


def _recv(bus, cob, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = bus.recv(max(0.0, end - time.monotonic()))
        if msg is not None and msg.arbitration_id == cob:
            return msg
    return None


def run(args) -> dict:
    seconds = getattr(args, "seconds", None) or 2.0
    proc, url = start_bridge()
    bus = echo = None
    try:
        bus = open_bus("remote", url)  # before the echo starts, so its "ready" frame is not missed
        echo = subprocess.Popen([sys.executable, "-m", "pam_actuator_ros.benchmarks.can", "--echo", url],
                                preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
        if _recv(bus, PONG, 15.0) is None:
            raise RuntimeError("echo process did not come up")
        rtt = []
        end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < end or len(rtt) < 200:
            data = (k & 0xFFFFFFFF).to_bytes(4, "little")
            t0 = time.perf_counter()
            bus.send(can.Message(arbitration_id=PING, data=data, is_extended_id=False))
            msg = _recv(bus, PONG)
            if msg is not None and bytes(msg.data) == data:
                rtt.append(time.perf_counter() - t0)
            k += 1
            if k > 200000:
                break
        n_flood = 20000
        payload = bytes(8)
        t0 = time.perf_counter()
        for _ in range(n_flood):
            bus.send(can.Message(arbitration_id=FLOOD, data=payload, is_extended_id=False))
        bus.send(can.Message(arbitration_id=DONE, data=b"", is_extended_id=False))
        done = _recv(bus, DONE, 30.0)
        elapsed = time.perf_counter() - t0
        received = int.from_bytes(done.data, "little") if done is not None else 0
        print(f"can: {len(rtt)} round trips; flood {received}/{n_flood} frames received", file=sys.stderr)
        rtt_ms = sorted(1000.0 * r for r in rtt)
        return {"rtt_median_ms": statistics.median(rtt_ms),
                "rtt_p99_ms": rtt_ms[min(len(rtt_ms) - 1, int(0.99 * len(rtt_ms)))],
                "frames_per_s": received / elapsed}
    finally:
        if bus is not None:
            bus.shutdown()
        if echo is not None:
            try:
                echo.wait(10)
            except subprocess.TimeoutExpired:
                echo.kill()
                echo.wait()
        stop_bridge(proc)


if __name__ == "__main__" and len(sys.argv) == 3 and sys.argv[1] == "--echo":
    _echo(sys.argv[2])
