"""What the suite may rerun: a graph that did not come up (DDS discovery, a process start) is the
test's infrastructure failing, not the code under test. `./scripts/test` reruns only these
(``--only-rerun GraphNotReady``); an assertion, a safety one above all, is never rerun."""


class GraphNotReady(Exception):
    pass


def ready(ok, what: str):
    """Raise GraphNotReady(what) unless ``ok``: for waits on the graph coming up only."""
    if not ok:
        raise GraphNotReady(what)
    return ok
