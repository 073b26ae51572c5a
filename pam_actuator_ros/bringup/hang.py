"""Which running node processes have gone silent: bringup's watch over /diagnostics.

A process can stay alive and yet be gone for the graph. Fast DDS 2.14 can deadlock a participant's
event thread (docs/reliability.md, nineteenth session): a receive thread holding the discovery
mutex waits for the event thread, which waits for that mutex. The process then no longer
announces itself, its peers drop it when its lease ends, and it neither sends nor hears a sample
again; bringup's exit-based respawn never sees it. Every node publishes /diagnostics once a
second, so a process none of whose nodes has reported for ``timeout`` s is taken as hung, and
bringup --respawn kills it to start it again.

Not where bringup itself hears nothing: then its own reception may be the one stuck, and killing
every node for it would be wrong (so a graph of one process is not watched in effect). A process
not yet heard from since its start has ``start_grace`` s (its imports and discovery beside a busy
graph). Pure bookkeeping, no ROS: the times come from the caller."""
from __future__ import annotations


class HangWatch:
    """Processes keyed by any hashable name (bringup: (namespace, process)); ``nodes`` are the
    diagnostics status names each one reports under (its hosted nodes)."""

    def __init__(self, timeout: float, start_grace: float = 30.0):
        self.timeout = timeout
        self.start_grace = max(timeout, start_grace)
        self._since: dict = {}  # process -> time it was (re)started or last reported
        self._reported: set = set()  # processes heard from since their (re)start
        self._nodes: dict = {}  # process -> its status names
        self._owner: dict[str, object] = {}  # status name -> process
        self._last_heard = None  # any report at all: bringup's own reception works

    def started(self, process, nodes, now: float):
        """A process (re)started at ``now``: it has ``timeout`` s to report."""
        self._since[process] = now
        self._reported.discard(process)
        self._nodes[process] = tuple(nodes)
        for n in nodes:
            self._owner[n] = process

    def heard(self, status_name: str, now: float):
        """A /diagnostics status named ``status_name`` arrived at ``now``."""
        process = self._owner.get(status_name)
        if process is not None:
            self._since[process] = max(self._since[process], now)
            self._reported.add(process)
            self._last_heard = now if self._last_heard is None else max(self._last_heard, now)

    def hearing(self, now: float) -> bool:
        """Whether any watched node reported within ``timeout`` (bringup's reception works)."""
        return self._last_heard is not None and now - self._last_heard <= self.timeout

    def hung(self, now: float, alive) -> list:
        """The processes of ``alive`` silent for more than ``timeout`` s (``start_grace`` before
        their first report); none while bringup itself hears nothing (``hearing``)."""
        if self.timeout <= 0 or not self.hearing(now):
            return []
        return [p for p in alive if p in self._since
                and now - self._since[p] > (self.timeout if p in self._reported else self.start_grace)]

    def silent_for(self, process, now: float) -> float:
        return now - self._since[process]
