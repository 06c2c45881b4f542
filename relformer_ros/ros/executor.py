"""The node's executor: rclpy's ``MultiThreadedExecutor`` without its busy loop.

In the rclpy of the Jazzy wheels, the executor's wait yields every task that has not started
executing, and a task handed to the thread pool has not started until a pool thread takes it
(and the GIL). Until then each ``spin_once`` returns the same task at once, without waiting, and
submits it to the pool again (the pool then skips it): the spinning thread loops, holding the GIL
the pool thread needs. Measured on the node under a 30 Hz image stream: 3,000-6,500 loops a
second, a quarter to nearly half of a core, and frames lost because the image callback could not
run in time (ros2/rclpy#1452; rclpy fixed it after the Jazzy wheels were built).

``QueueAwareExecutor`` submits a task once; while it waits in the pool's queue the spinning
thread sleeps until a pool thread starts a task (at most ``QUEUED_WAIT_S``) instead of looping.
A coroutine task that suspends and is yielded again is submitted again, as rclpy intends.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from rclpy.executors import (
    ConditionReachedException,
    ExternalShutdownException,
    MultiThreadedExecutor,
    ShutdownException,
    TimeoutException,
)

# longest sleep of the spinning thread while a task it submitted waits for a pool thread: new
# work that arrives meanwhile is dispatched at most this late
QUEUED_WAIT_S = 0.01

_NOTHING_READY = (
    ConditionReachedException,
    ExternalShutdownException,
    ShutdownException,
    TimeoutException,
)


class QueueAwareExecutor(MultiThreadedExecutor):
    """A ``MultiThreadedExecutor`` that never submits a task still waiting in its pool."""

    def __init__(self, num_threads: int, *, context: Any = None) -> None:
        super().__init__(num_threads=num_threads, context=context)
        self._queued: set[Any] = set()  # tasks submitted, not yet started by a pool thread
        self._started = threading.Condition()
        self.resubmissions_avoided = 0  # tasks yielded again while queued (diagnostics, tests)

    def _spin_once_impl(
        self, timeout_sec: Any = None, wait_condition: Callable[[], bool] = lambda: False
    ) -> None:
        try:
            handler, _, _ = self.wait_for_ready_callbacks(timeout_sec, None, wait_condition)
        except _NOTHING_READY:
            return
        with self._started:
            if handler in self._queued:  # yielded again before a pool thread took it
                self.resubmissions_avoided += 1
                self._started.wait(QUEUED_WAIT_S)
                return
            self._queued.add(handler)
        self._executor.submit(self._start, handler)
        self._futures.append(handler)
        for future in [f for f in self._futures if f.done()]:
            self._futures.remove(future)
            future.result()  # a callback's exception surfaces here, as in rclpy

    def _start(self, handler: Any) -> None:
        with self._started:
            self._queued.discard(handler)
            self._started.notify_all()
        handler()
