"""Validation of incoming set-points and samples (pure): each returns the value or raises
InputError with a one-line reason; the nodes count and warn, and keep the last valid value."""
from __future__ import annotations

import math


class InputError(ValueError):
    """An input message that must be rejected; ``key`` names the counter."""

    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key


def finite(value, key: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(key, f"{key}: not a number: {value!r}") from None
    if not math.isfinite(v):
        raise InputError(key, f"{key}: not finite: {v!r}")
    if not lo <= v <= hi:
        raise InputError(key, f"{key}: {v:.6g} outside [{lo:.6g}, {hi:.6g}]")
    return v


def joint_position(names, positions, joint_name: str, key: str, max_abs: float = math.inf) -> float:
    """The position of ``joint_name`` in a JointState's (name, position) arrays; a message with a
    single unnamed position is accepted too."""
    names, positions = list(names), list(positions)
    if not positions:
        raise InputError(key, f"{key}: empty position array")
    if names:
        if joint_name not in names:
            raise InputError(key, f"{key}: no joint '{joint_name}' in {names}")
        i = names.index(joint_name)
        if i >= len(positions):
            raise InputError(key, f"{key}: {len(names)} names but {len(positions)} positions")
    elif len(positions) != 1:
        raise InputError(key, f"{key}: {len(positions)} positions without names")
    else:
        i = 0
    return finite(positions[i], key, -max_abs, max_abs)
