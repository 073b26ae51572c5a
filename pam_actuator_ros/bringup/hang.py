"""Which running node processes have left the ROS graph: bringup's watch for hung participants.

A process can stay alive and yet be gone for the graph. Fast DDS 2.14 can deadlock a participant's
event thread (docs/reliability.md, nineteenth session): a receive thread holding the discovery
mutex waits for the event thread, which waits for that mutex. The process then no longer
announces itself, its peers drop it when its lease ends (3 s), and it neither sends nor hears a
sample again; bringup's exit-based respawn never sees it. So a process none of whose nodes has
been in bringup's view of the graph for ``timeout`` s is taken as hung, and bringup --respawn
kills it to start it again. (Silence on /diagnostics is not the sign: two nodes whose statuses
stopped reaching bringup for 10 s on a loaded host were in the graph, and killing them did harm.)

Not where bringup sees no node at all: then its own discovery may be the one stuck, and killing
every node for it would be wrong (so a graph of one process is not watched in effect). A process
not yet seen since its start has ``start_grace`` s (its imports and discovery beside a busy
graph). Pure bookkeeping, no ROS: the caller says what it sees, and when."""
from __future__ import annotations


class HangWatch:
    """Processes keyed by any hashable name (bringup: (namespace, process)); ``nodes`` are the
    fully qualified names of the nodes each one hosts."""

    def __init__(self, timeout: float, start_grace: float = 30.0):
        self.timeout = timeout
        self.start_grace = max(timeout, start_grace)
        self._since: dict = {}  # process -> time it was (re)started or last seen
        self._seen_once: set = set()  # processes seen since their (re)start
        self._grace: dict = {}  # process -> its start grace
        self._owner: dict[str, object] = {}  # node name -> process
        self._last_seen = None  # any node seen at all: bringup's own discovery works

    def started(self, process, nodes, now: float, grace: float | None = None):
        """A process (re)started at ``now``: it has ``grace`` s (``start_grace``) to be seen. bringup
        gives a spare math.inf: one not yet in the graph is no worse than a cold start, and at nice
        19 beside CPU hogs its imports alone can take longer than any fixed grace."""
        self._grace[process] = self.start_grace if grace is None else grace
        self._since[process] = now
        self._seen_once.discard(process)
        for n in nodes:
            self._owner[n] = process

    def watching(self, process) -> bool:
        return process in self._since

    def seen(self, node: str, now: float):
        """Node ``node`` (fully qualified) is in the graph at ``now``."""
        process = self._owner.get(node)
        if process is not None:
            self._since[process] = max(self._since[process], now)
            self._seen_once.add(process)
            self._last_seen = now if self._last_seen is None else max(self._last_seen, now)

    def sees_any(self, now: float) -> bool:
        """Whether any watched node was seen within ``timeout`` (bringup's discovery works)."""
        return self._last_seen is not None and now - self._last_seen <= self.timeout

    def hung(self, now: float, alive) -> list:
        """The processes of ``alive`` not seen for more than ``timeout`` s (``start_grace`` before
        they are first seen); none while bringup itself sees no node (``sees_any``)."""
        if self.timeout <= 0 or not self.sees_any(now):
            return []
        return [p for p in alive if p in self._since
                and now - self._since[p] > (self.timeout if p in self._seen_once else self._grace[p])]

    def unseen_for(self, process, now: float) -> float:
        return now - self._since[process]
