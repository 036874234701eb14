"""Drive the suite's managed nodes through their lifecycle over the standard services.

Every node of the suite is an ``rclpy.lifecycle`` node (``nodes.common.ManagedNode``) offering
``<node>/change_state`` (``lifecycle_msgs/srv/ChangeState``) and ``<node>/get_state``
(``lifecycle_msgs/srv/GetState``).  :class:`LifecycleManager` calls them from one client node,
the same way whether the nodes share the entry script's process or run one per process; a
transition request is answered when the transition has finished (the planner's configure returns
once its OCP is built), so readiness is the ``active`` state, not a status text.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any

from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState

#: Transition ids (``lifecycle_msgs/msg/Transition``) by what they do.
CONFIGURE = Transition.TRANSITION_CONFIGURE
ACTIVATE = Transition.TRANSITION_ACTIVATE
DEACTIVATE = Transition.TRANSITION_DEACTIVATE
CLEANUP = Transition.TRANSITION_CLEANUP
#: Primary state ids (``lifecycle_msgs/msg/State``).
UNCONFIGURED = State.PRIMARY_STATE_UNCONFIGURED
INACTIVE = State.PRIMARY_STATE_INACTIVE
ACTIVE = State.PRIMARY_STATE_ACTIVE
FINALIZED = State.PRIMARY_STATE_FINALIZED


class LifecycleManager:
    """ChangeState / GetState clients of ``names`` (relative: in ``node``'s namespace).

    ``node`` must be spun by an executor on another thread (the calls wait on futures).
    ``check()``, when given, is called while waiting and may raise to stop at once (a node
    process that died)."""

    def __init__(self, node: Any, names: Iterable[str],
                 check: Callable[[], None] | None = None) -> None:
        self.node = node
        self.names = list(names)
        self.check = check
        self._change = {n: node.create_client(ChangeState, f"{n}/change_state") for n in self.names}
        self._get = {n: node.create_client(GetState, f"{n}/get_state") for n in self.names}

    def _poll(self, done: Callable[[], bool], deadline: float) -> bool:
        while not done():
            if self.check is not None:
                self.check()
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)
        return True

    def wait_for_services(self, timeout: float) -> None:
        """Wait until every node's lifecycle services are available (RuntimeError naming the
        missing ones after ``timeout`` [s, wall])."""
        deadline = time.monotonic() + timeout
        clients = [*self._change.items(), *self._get.items()]
        if not self._poll(lambda: all(c.service_is_ready() for _, c in clients), deadline):
            missing = sorted({n for n, c in clients if not c.service_is_ready()})
            raise RuntimeError(f"lifecycle services of {missing} not available within "
                               f"{timeout:.0f} s: is every node running?")

    def change(self, transition: int, names: Iterable[str] | None = None,
               timeout: float = 60.0) -> dict[str, bool]:
        """Request ``transition`` of ``names`` (default: all) at once; wait for every answer.
        Returns name -> success (False: the node refused it or its callback failed).
        RuntimeError naming the nodes that did not answer within ``timeout`` [s, wall]."""
        names = self.names if names is None else list(names)
        futures = {n: self._change[n].call_async(ChangeState.Request(
            transition=Transition(id=transition))) for n in names}
        deadline = time.monotonic() + timeout
        if not self._poll(lambda: all(f.done() for f in futures.values()), deadline):
            late = [n for n, f in futures.items() if not f.done()]
            for n, f in futures.items():
                if not f.done():
                    self._change[n].remove_pending_request(f)
            raise RuntimeError(f"no answer to lifecycle transition {transition} from {late} "
                               f"within {timeout:.0f} s")
        return {n: bool(f.result() is not None and f.result().success)
                for n, f in futures.items()}

    def states(self, names: Iterable[str] | None = None, timeout: float = 10.0) -> dict[str, int]:
        """The current primary state id of each of ``names`` (``lifecycle_msgs/msg/State``)."""
        names = self.names if names is None else list(names)
        futures = {n: self._get[n].call_async(GetState.Request()) for n in names}
        deadline = time.monotonic() + timeout
        if not self._poll(lambda: all(f.done() for f in futures.values()), deadline):
            late = [n for n, f in futures.items() if not f.done()]
            raise RuntimeError(f"no answer to get_state from {late} within {timeout:.0f} s")
        return {n: int(f.result().current_state.id) for n, f in futures.items()}

    def destroy(self) -> None:
        for client in (*self._change.values(), *self._get.values()):
            self.node.destroy_client(client)


__all__ = ["ACTIVATE", "ACTIVE", "CLEANUP", "CONFIGURE", "DEACTIVATE", "FINALIZED", "INACTIVE",
           "LifecycleManager", "UNCONFIGURED"]
