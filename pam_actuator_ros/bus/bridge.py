"""Start/stop a python-can-remote server on 127.0.0.1 (a subprocess) so several processes share one
emulated bus when the kernel has no vcan. Used by tests, ``pam-actuator bringup --sim`` and demo.

The server stands in for the kernel's CAN stack, whose frames do not queue behind user processes:
it runs at SCHED_FIFO ``PRIORITY`` where the OS allows it (else at normal priority, as before).
Beside two CPU hogs the processes graph's 10° hold left 1° in 2, 2, 31 and 20 episodes per 90 s
at normal priority (worst 4.1°, 2.0°, 26.6°, 25.2°), in 0, 0, 10, 7, 1 and 58 with the bridge at
this one (worst 0.7°, 0.9°, 5.3°, 11.6°, 4.1°, 31.3°): fewer as a rule, not cured (docs/reliability.md)."""
from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

from ..realtime import set_thread_priority

#: SCHED_FIFO priority of the server's threads: below the valve driver's loop (rt thread_priority 50)
PRIORITY = 40


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def channel_url(port: int) -> str:
    return f"ws://127.0.0.1:{port}/"


def _die_with_parent():
    """Linux: the process gets SIGTERM when its parent dies, so a killed test/bringup leaves no orphan."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _child_setup():
    """In the server before exec: die with the parent, and SCHED_FIFO PRIORITY, which exec keeps
    and the server's threads inherit (refused without the right: normal priority)."""
    _die_with_parent()
    set_thread_priority(PRIORITY)


def start_bridge(port: int | None = None, channel: str = "pam", timeout: float = 10.0):
    """Start python-can-remote's server (can_remote_server: mended) on a virtual bus; returns
    (Popen, channel_url) once it accepts connections. Raises RuntimeError if it does not come up
    within ``timeout`` seconds."""
    port = port or free_port()
    proc = subprocess.Popen([sys.executable, "-m", "pam_actuator_ros.bus.can_remote_server", "--interface=virtual",
                             f"--channel={channel}", "-H", "127.0.0.1", "-p", str(port)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            preexec_fn=_child_setup if sys.platform.startswith("linux") else None)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"python-can-remote server exited with {proc.returncode} (port {port} in use?)")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return proc, channel_url(port)
        except OSError:
            time.sleep(0.05)
    stop_bridge(proc)
    raise RuntimeError(f"python-can-remote server did not listen on 127.0.0.1:{port} within {timeout} s")


def stop_bridge(proc: subprocess.Popen, timeout: float = 3.0):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
