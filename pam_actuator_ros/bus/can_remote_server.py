"""``python -m pam_actuator_ros.bus.can_remote_server``: python-can-remote 0.3.0's server (the same
options as ``python -m can_remote``) with its send thread mended, as ``bridge.start_bridge`` runs it.

In 0.3.0 the thread that forwards the bus to a client ends with an exception when the client is
gone (kill -9: BrokenPipeError on the next frame), before its ``bus.shutdown()``. The client's
virtual bus then stays on the channel, and python-can's virtual bus gives every later frame a deep
copy in its unbounded queue. After five killed clients the server grew 2 MB/s and took three times
the CPU (docs/reliability.md); after a `bench safety` run's kills it stalled for 0.2-0.4 s in its
garbage collector at intervals growing ×1.25, and the valve driver saw the bus fall silent.
"""
from __future__ import annotations

import logging

from can_remote import server

logger = logging.getLogger("can_remote.server")


def _send_to_client(self):
    """Forward the bus to the client until it goes; then (also on a send error) leave the channel."""
    try:
        while self.running:
            msg = self.bus.recv(0.5)
            if msg is not None:
                self.send_msg(msg)
    except Exception as e:  # the client is gone (BrokenPipeError, ConnectionResetError, ...)
        logger.info("Client gone: %r", e)
    finally:
        self.running = False
        logger.info("Disconnecting from CAN bus")
        self.bus.shutdown()


server.RemoteServerProtocol._send_to_client = _send_to_client

if __name__ == "__main__":
    from can_remote.__main__ import main
    main()
