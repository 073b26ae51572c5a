"""Declarative parameter tables: one row per parameter (name, type, default, unit, range, text).

Nodes declare and validate their ROS parameters from these tables and docs/reference.md is
checked against them, so code and docs cannot drift. Pure Python: no rclpy here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence


class ParamError(ValueError):
    """A parameter is missing, has the wrong type or is out of range; ``key`` names it."""

    def __init__(self, key: str, message: str):
        super().__init__(f"parameter '{key}': {message}")
        self.key = key


@dataclass(frozen=True)
class Param:
    name: str
    type: type  # bool, int, float, str, or list (of float)
    default: Any
    unit: str = ""
    range: tuple | None = None  # (lo, hi) inclusive, None = unbounded; for str: allowed values
    description: str = ""
    #: allowed values; or a function returning them, for a list only a library knows (asked when needed,
    #: so declaring the table imports nothing)
    choices: tuple | Callable[[], tuple] = field(default=())

    def allowed(self) -> tuple:
        return self.choices() if callable(self.choices) else self.choices

    def check(self, value: Any) -> Any:
        """Return ``value`` coerced to the declared type, or raise ParamError."""
        t = self.type
        if t is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if t is list:
            if not isinstance(value, (list, tuple)):
                raise ParamError(self.name, f"expected a list, got {type(value).__name__} {value!r}")
            value = [float(v) for v in value]
        elif not isinstance(value, t) or (t is int and isinstance(value, bool)):
            raise ParamError(self.name, f"expected {t.__name__}, got {type(value).__name__} {value!r}")
        if t is float and not math.isfinite(value):
            raise ParamError(self.name, f"must be finite, got {value!r}")
        allowed = self.allowed()
        if allowed and value not in allowed:
            raise ParamError(self.name, f"must be one of {list(allowed)}, got {value!r}")
        if self.range is not None and t in (int, float):
            lo, hi = self.range
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                raise ParamError(self.name, f"{value!r} is outside [{lo}, {hi}] {self.unit}".rstrip())
        return value


def validate(table: Sequence[Param], values: dict[str, Any]) -> dict[str, Any]:
    """Validate ``values`` (missing keys take the default) and return a complete dict."""
    out = {}
    known = {p.name for p in table}
    for p in table:
        out[p.name] = p.check(values.get(p.name, p.default))
    unknown = set(values) - known
    if unknown:
        raise ParamError(sorted(unknown)[0], "unknown parameter")
    return out


def markdown_table(table: Iterable[Param]) -> str:
    """The parameter reference (docs/reference.md) for one node."""
    rows = ["| parameter | type | default | unit | range | description |", "|---|---|---|---|---|---|"]
    for p in table:
        allowed = p.allowed()
        rng = "/".join(map(str, allowed)) if allowed else ("" if p.range is None else f"{p.range[0]}…{p.range[1]}")
        rows.append(f"| `{p.name}` | {p.type.__name__} | `{p.default!r}` | {p.unit} | {rng} | {p.description} |")
    return "\n".join(rows)
