"""A node that starts, reports in /diagnostics and logs until its issue lands."""
from __future__ import annotations

from ._runtime import MODEL_PARAMS, WARN, PamNode, run


def make_main(name: str):
    class Placeholder(PamNode):
        PARAMS = MODEL_PARAMS

        def __init__(self):
            super().__init__(name)
            self.get_logger().info(f"{name}: placeholder node running (not implemented yet)")

        def diagnostics(self):
            return WARN, "placeholder: not implemented yet", {}

    def main(args=None):
        raise SystemExit(run(Placeholder, args))

    return main
