"""Shared ROS 2 test fixtures (no launch_testing).

* DDS stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
* ``ros_domain_id``: a fresh domain id per test, from 100-140.
* ``ros_context``: an initialised ``rclpy.Context`` on that domain (torn down after the test).
* ``ros_context_factory``: more contexts on the same domain (e.g. one per simulated process).
* ``ros_executor``: a ``SingleThreadedExecutor`` on ``ros_context`` spinning in a background
  thread; add nodes with ``ros_executor.add_node(node)``.
* ``wait_for(predicate, timeout_s)``: poll a condition with a bounded timeout.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Callable, Iterator

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

_DOMAIN_IDS = itertools.cycle(range(100, 141))


def wait_for(predicate: Callable[[], bool], timeout_s: float = 10.0, period_s: float = 0.01) -> bool:
    """Poll ``predicate`` until true or ``timeout_s`` elapsed; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return bool(predicate())
        time.sleep(period_s)


@pytest.fixture(name="wait_for")
def wait_for_fixture() -> Callable[..., bool]:
    """The :func:`wait_for` helper as a fixture."""
    return wait_for


@pytest.fixture
def ros_domain_id() -> int:
    """A ROS domain id for this test (100-140, cycling)."""
    return next(_DOMAIN_IDS)


def _make_context(domain_id: int) -> Context:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    return ctx


@pytest.fixture
def ros_context_factory(ros_domain_id: int) -> Iterator[Callable[[], Context]]:
    """Factory of additional contexts on the test's domain; all shut down after the test."""
    made: list[Context] = []

    def factory() -> Context:
        ctx = _make_context(ros_domain_id)
        made.append(ctx)
        return ctx

    yield factory
    for ctx in made:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def ros_context(ros_domain_id: int) -> Iterator[Context]:
    """An initialised rclpy Context on the test's own domain."""
    ctx = _make_context(ros_domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)


class SpinningExecutor:
    """An executor spun by a background thread until :meth:`stop`."""

    def __init__(self, executor: Executor) -> None:
        self.executor = executor
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="test-executor", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.executor.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def add_node(self, node: object) -> None:
        self.executor.add_node(node)

    def remove_node(self, node: object) -> None:
        self.executor.remove_node(node)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop spinning and join the thread (bounded)."""
        self._stop.set()
        self.executor.wake()
        self._thread.join(timeout_s)


def spinning_executor(context: Context) -> SpinningExecutor:
    """A SingleThreadedExecutor on ``context`` spinning in a background thread."""
    return SpinningExecutor(SingleThreadedExecutor(context=context))


@pytest.fixture
def ros_executor(ros_context: Context) -> Iterator[SpinningExecutor]:
    """A SingleThreadedExecutor on ``ros_context``, spinning in a background thread.

    Teardown stops the thread, destroys the nodes added to it and shuts the executor down.
    """
    ex = spinning_executor(ros_context)
    yield ex
    ex.stop()
    for node in list(ex.executor.get_nodes()):
        try:
            node.destroy_node()
        except Exception:
            pass
    ex.executor.shutdown(timeout_sec=2)
