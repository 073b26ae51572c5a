"""Thin rclpy adapters around the pure core: parameters in, subscriptions → core → publications.

Every node is built on ``_runtime.PamNode`` (declared parameter table, /diagnostics at ≥ 1 Hz,
throttled rejection warnings) and started by ``_runtime.run`` (EventsExecutor spun with a
timeout, clean SIGINT/SIGTERM handling, one-line parameter errors with exit code 2).
"""
