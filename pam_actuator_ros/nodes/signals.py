"""SIGINT and SIGTERM for every process that spins rclpy: the nodes (``_runtime.run``) and the CLI
tools that loop themselves (demo, command, identify).

rclpy's own handler raises KeyboardInterrupt wherever Python is, also inside an executor's C++
call: a callback then dies with it (logged as fatal), or it surfaces as pybind11's "Unable to
convert call argument" RuntimeError with a traceback (a CI run of ``command --watch``). Ours only
set a flag, checked between spins.
"""
from __future__ import annotations

import signal

#: the signal (SIGINT, SIGTERM) that asked this process to stop, once one came (catch_signals)
_SIGNALLED = {"signal": None}


def _on_signal(signum, frame):
    _SIGNALLED["signal"] = signum


def catch_signals() -> dict:
    """Install our handlers; returns the keyword for rclpy.init that keeps rclpy's own away."""
    from rclpy.signals import SignalHandlerOptions
    _SIGNALLED["signal"] = None
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    return {"signal_handler_options": SignalHandlerOptions.NO}


def signalled() -> bool:
    return _SIGNALLED["signal"] is not None


def spin_once(executor, timeout_sec: float) -> None:
    """One spin of ``executor`` for a tool that loops itself; KeyboardInterrupt (after the spin,
    outside the executor) if a signal came (catch_signals)."""
    executor.spin_once(timeout_sec=timeout_sec)
    if signalled():
        raise KeyboardInterrupt


def close_ros(executor, nodes, context=None) -> None:
    """Tear rclpy down in the order its entities need: the executor first, then the nodes, then
    the context. An EventsExecutor holds every subscription, timer and QoS event of its nodes in
    use and gives them back only in its ``shutdown``. Left to the garbage collector, that came
    after ``rclpy.shutdown``: a feed-forward process hung there once in about 20 suite runs, in
    rclpy's ``EventHandler.__exit__`` (2026-12-22 and run LF)."""
    import rclpy
    try:
        if executor is not None:
            executor.shutdown(timeout_sec=5.0)  # nothing spins it now: returns at once
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
