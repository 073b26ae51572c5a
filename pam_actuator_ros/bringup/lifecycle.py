"""bringup's lifecycle manager: it drives the managed nodes of each graph through the standard
`~/change_state` service, as nav2's lifecycle_manager does, instead of letting them autostart:
configure every managed node, then activate them; at stop the valve drivers are deactivated first
(every valve closed, the devices PRE-OPERATIONAL) before any process is signalled."""
from __future__ import annotations

import time

from ..nodes.registry import MANAGED_NODES


class LifecycleError(RuntimeError):
    pass


class LifecycleManager:
    """One rclpy node in the bringup process, with a ChangeState client per managed node."""

    def __init__(self):
        import rclpy
        from rclpy.experimental import EventsExecutor

        from ..nodes._runtime import network_defaults
        network_defaults()
        self._ctx = rclpy.Context()
        rclpy.init(args=[], context=self._ctx)
        self.node = rclpy.create_node("pam_lifecycle_manager", namespace="/pam", context=self._ctx)
        self.ex = EventsExecutor(context=self._ctx)
        self.ex.add_node(self.node)
        self._clients = {}
        self._state_clients = {}

    def _client(self, fqn: str):
        from lifecycle_msgs.srv import ChangeState
        if fqn not in self._clients:
            self._clients[fqn] = self.node.create_client(ChangeState, f"{fqn}/change_state")
        return self._clients[fqn]

    def _spin_until(self, done, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not done():
            if time.monotonic() > end:
                return False
            self.ex.spin_once(timeout_sec=0.02)
        return True

    def change(self, fqn: str, label: str, timeout: float = 10.0) -> None:
        """Request one transition ("configure", "activate", "deactivate", ...); raise LifecycleError
        if the node does not answer within ``timeout`` or refuses it."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        client = self._client(fqn)
        if not self._spin_until(client.service_is_ready, timeout):
            raise LifecycleError(f"{fqn}: no {fqn}/change_state service within {timeout:g} s")
        future = client.call_async(ChangeState.Request(transition=Transition(label=label)))
        if not self._spin_until(future.done, timeout):
            raise LifecycleError(f"{fqn}: '{label}' not answered within {timeout:g} s")
        if not future.result().success:
            raise LifecycleError(f"{fqn}: '{label}' failed (see its log)")

    def wait_answering(self, fqn: str, timeout: float, ask_every: float = 0.2) -> None:
        """Until the node answers ``~/get_state`` (asked again every ``ask_every`` s, an answer to
        any of the requests counts; raise LifecycleError after ``timeout``). After a respawn the
        killed process's services stay matched until its participant's lease ends (3 s): a request
        sent then reached it alone and was never answered, so `bringup --respawn` gave up on
        configuring a restarted valve driver after 30 s and stopped the graph. A get_state may be
        asked twice; a transition may not."""
        from lifecycle_msgs.srv import GetState
        if fqn not in self._state_clients:
            self._state_clients[fqn] = self.node.create_client(GetState, f"{fqn}/get_state")
        client, end, asked = self._state_clients[fqn], time.monotonic() + timeout, []
        try:
            while time.monotonic() < end:
                if self._spin_until(client.service_is_ready, min(ask_every, end - time.monotonic())):
                    asked.append(client.call_async(GetState.Request()))
                    if self._spin_until(lambda: any(f.done() for f in asked),
                                        min(ask_every, max(0.0, end - time.monotonic()))):
                        return
        finally:
            for future in asked:
                if not future.done():
                    client.remove_pending_request(future)
        raise LifecycleError(f"{fqn}: no answer from {fqn}/get_state within {timeout:g} s")

    def bring_up(self, namespace: str, nodes, timeout: float = 30.0) -> list[str]:
        """Configure, then activate, the managed ones of ``nodes`` (names in ``namespace``); the
        first answer may wait for the process to start (``timeout``). Returns the names driven."""
        managed = [n for n in MANAGED_NODES if n in nodes]
        ns = namespace.rstrip("/")
        for n in managed:  # the process that answers is the one just started
            self.wait_answering(f"{ns}/{n}", timeout)
        for label in ("configure", "activate"):  # every bus open before the devices start
            for n in managed:
                self.change(f"{ns}/{n}", label, timeout)
        return managed

    def deactivate(self, namespace: str, nodes, timeout: float = 3.0) -> list[str]:
        """Deactivate the managed ones of ``nodes``, the valve driver first; a node that does not
        answer is named in the result (its process is stopped next either way)."""
        failed = []
        for n in [n for n in MANAGED_NODES if n in nodes]:
            try:
                self.change(f"{namespace.rstrip('/')}/{n}", "deactivate", timeout)
            except LifecycleError as e:
                failed.append(str(e))
        return failed

    def nodes_in_graph(self) -> set[str]:
        """Fully qualified names of the nodes this participant's discovery knows now."""
        return {f"{ns.rstrip('/')}/{n}" for n, ns in self.node.get_node_names_and_namespaces()}

    def close(self):
        from ..nodes.signals import close_ros
        close_ros(self.ex, [self.node], self._ctx)
