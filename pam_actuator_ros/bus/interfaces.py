"""The one place that opens a python-can bus from (interface, channel, bitrate).

python-can-remote 0.3.0 breaks canopen's heartbeat: its client ``CyclicSendTask.modify_data``
raises TypeError and the server's ``periodic_stop`` raises KeyError on a double stop and drops the
connection. Workaround, tested: periodic tasks of a remote bus run client-side with python-can's
own thread-based cyclic task. That task stops quietly when the bridge goes away (its default
re-raises in its thread and prints a traceback per task): the master reports the loss itself,
once, and reconnects (seen beside CPU hogs when a bridge restarted mid-run).
"""
from __future__ import annotations

import logging

import can

_PATCHED = False


def _send_periodic_stopping_on_error(self, *args, **kwargs):
    """python-can's own thread-based cyclic task, stopping on a send error instead of raising."""
    task = can.BusABC._send_periodic_internal(self, *args, **kwargs)
    task.on_error = lambda exc: False  # (read by the task's thread on each error)
    return task


class _NoLostBridgeTraceback(logging.Filter):
    """python-can logs each failed cyclic send with a traceback; a closed bridge connection is
    reported by the master instead."""

    def filter(self, record):
        exc = record.exc_info[1] if record.exc_info else None
        return not isinstance(exc, (OSError, can.CanError))


def _patch_remote():
    global _PATCHED
    if _PATCHED:
        return
    from can_remote.client import RemoteBus
    RemoteBus._send_periodic_internal = _send_periodic_stopping_on_error
    logging.getLogger("can.bcm").addFilter(_NoLostBridgeTraceback())  # (can/broadcastmanager.py's logger)
    _PATCHED = True


def open_bus(interface: str, channel: str, bitrate: int | None = None, **kwargs) -> can.BusABC:
    """Open a bus; raises can.CanError/OSError/ValueError (with the cause) if it cannot."""
    if interface == "remote":
        _patch_remote()
    cfg = dict(kwargs)
    if bitrate and interface not in ("virtual",):
        cfg["bitrate"] = int(bitrate)
    if interface == "virtual":
        cfg.setdefault("receive_own_messages", False)
    return can.Bus(interface=interface, channel=channel, **cfg)


def what_to_check(interface: str, channel: str) -> str:
    """One hint for the error line when the bus cannot be opened."""
    if interface == "socketcan":
        return (f"is '{channel}' present and up? (`ip link show {channel}`; "
                f"`sudo ip link set {channel} up type can bitrate <bitrate>`, or vcan0 for a virtual bus)")
    if interface == "remote":
        return (f"is the python-can-remote server running at {channel}? "
                "(`pam-actuator bringup --sim` starts one, or `python -m can_remote --interface=virtual "
                "--channel=pam -H 127.0.0.1 -p PORT`)")
    return f"is the {interface} interface installed and channel '{channel}' correct?"
