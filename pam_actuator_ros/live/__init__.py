"""Live view: the graph's topics served to Foxglove Studio on 127.0.0.1 (foxglove-sdk)."""
from .foxglove_bridge import DEFAULT_PORT, FoxgloveBridge

__all__ = ["DEFAULT_PORT", "FoxgloveBridge"]
