"""What the suite may rerun: a graph that did not come up (DDS discovery, a process start) is the
test's infrastructure failing, not the code under test. `./scripts/test` reruns only these
(``--only-rerun GraphNotReady``); an assertion, a safety one above all, is never rerun."""


import os
import zlib


class GraphNotReady(Exception):
    pass


def worker_index() -> int:
    """0, or pytest-xdist's worker number (gw0, gw1): ./scripts/test runs two lanes at once."""
    return int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:] or 0)


def domain_id(key: str, module: bool = False) -> int:
    """A ROS_DOMAIN_ID for ``key`` that no other test running at the same time has: each xdist
    worker draws from its own 50 ids (1…50 / 51…100 per test, 101…150 / 151…200 for a module's
    graph), the pid shifting them between concurrent runs of the suite."""
    base = (101 if module else 1) + 50 * (worker_index() % 2)
    return base + (zlib.crc32(key.encode()) + os.getpid()) % 50


#: params overlay for a graph whose checks wait on /diagnostics: statuses at 5 Hz, not 1 Hz
FAST_STATUS = {"diagnostic_updater.period": 0.2}


def ready(ok, what: str):
    """Raise GraphNotReady(what) unless ``ok``: for waits on the graph coming up only."""
    if not ok:
        raise GraphNotReady(what)
    return ok


def graph_broken(graph, probe) -> str | None:
    """Why a running NodeGraph is no longer usable (a process exited, or the plant's ground truth
    stopped reaching ``probe`` for 3 s), or None."""
    import time
    try:
        graph.check_alive()
    except Exception as e:  # GraphError, with the node's log tail
        return str(e)
    since = time.monotonic()
    if not probe.spin_until(lambda: bool(probe.valves) and probe.valves[-1][0] > since, 3.0):
        return "no sim/valve_outputs for 3 s"
    return None


def rebuild_after_failure(request, graph, probe):
    """For a module-scoped graph, after each test: if the test failed and left the graph broken,
    the graph is stopped and started again, so the failure stays with that test instead of
    failing every later test of the module with it (what the suite saw before: one graph that
    stopped delivering data took a module's remaining tests with it)."""
    rep = getattr(request.node, "rep_call", None)
    if rep is None or not rep.failed:
        return
    why = graph_broken(graph, probe)
    if why is None:
        return
    print(f"\n[infra] {request.node.name} left the graph broken ({why.splitlines()[0]}): rebuilding it")
    graph.stop()
    graph.start()


class LogLines:
    """Stands in for a node's rclpy logger in tests that call a node's method on a fake: records
    (level, text)."""

    def __init__(self):
        self.lines = []

    def error(self, text):
        self.lines.append(("ERROR", text))

    def warning(self, text):
        self.lines.append(("WARN", text))

    def info(self, text):
        self.lines.append(("INFO", text))
