"""Fault-injection and measurement helpers for the reliability tests and `bench soak`.

``analysis`` is pure (no rclpy); ``probe`` is an in-process rclpy node watching the graph's
ground truth (sim/ topics) and /diagnostics.
"""
