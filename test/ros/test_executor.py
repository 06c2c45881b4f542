"""The node's executor (``relformer_ros.ros.executor``) against rclpy's, on a real rclpy graph.

A one-thread pool is kept busy by a blocking callback while a second callback waits in the
pool's queue: rclpy's ``MultiThreadedExecutor`` yields the queued task again on every
``spin_once`` and submits it again each time; ``QueueAwareExecutor`` submits it once. Both run
every callback and surface a callback's exception.
"""

from __future__ import annotations

import collections
import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402

from relformer_ros.ros.executor import QueueAwareExecutor  # noqa: E402

BLOCKED_S = 0.5


@pytest.fixture
def context(ros_env):
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _blocked_pool(context, make_executor):
    """Spin a node whose first callback holds the only pool thread for ``BLOCKED_S`` while a
    second timer's task waits in the queue; (how often each task was handed to the pool, calls
    of each callback, executor)."""
    node = rclpy.create_node("executor_probe", context=context)
    release, calls = threading.Event(), {"blocker": 0, "queued": 0}

    def blocker():
        calls["blocker"] += 1
        release.wait(10.0)

    def queued():
        calls["queued"] += 1

    first = node.create_timer(0.01, blocker, MutuallyExclusiveCallbackGroup())
    node.create_timer(0.01, queued, MutuallyExclusiveCallbackGroup())
    executor = make_executor(context)
    executor.add_node(node)
    submitted: collections.Counter = collections.Counter()
    alive: list = []  # every task handed over, kept so that no id is reused
    pool_submit = executor._executor.submit  # the real pool, its submissions counted

    def counting_submit(fn, *args):
        task = args[-1] if args else fn
        alive.append(task)
        submitted[id(task)] += 1
        return pool_submit(fn, *args)

    executor._executor.submit = counting_submit
    try:
        while calls["blocker"] == 0:  # until the blocker holds the pool thread
            executor.spin_once(timeout_sec=0.1)
        end = time.monotonic() + BLOCKED_S
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        first.cancel()
        release.set()
        end = time.monotonic() + 5.0
        while calls["queued"] < 3 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        return submitted, dict(calls), executor
    finally:
        release.set()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()


# a one-thread pool on purpose: the queued task must wait behind the blocking one
@pytest.mark.filterwarnings("ignore:MultiThreadedExecutor is used with a single thread")
def test_a_queued_task_is_handed_to_the_pool_once(context):
    ours, calls, executor = _blocked_pool(context, lambda c: QueueAwareExecutor(1, context=c))
    theirs, rclpy_calls, _ = _blocked_pool(
        context, lambda c: MultiThreadedExecutor(num_threads=1, context=c)
    )
    assert max(ours.values()) == 1, ours
    assert executor.resubmissions_avoided >= 3  # it was yielded again while it waited
    # rclpy's submits the waiting task again on every yield (ros2/rclpy#1452)
    assert max(theirs.values()) >= 3, theirs
    # every callback still runs, the queued one again and again once the pool is free
    assert calls["blocker"] == 1 and calls["queued"] >= 3, calls
    assert rclpy_calls["queued"] >= 3, rclpy_calls


def test_a_callback_exception_surfaces_from_spin_once(context):
    node = rclpy.create_node("executor_raiser", context=context)

    def boom():
        raise RuntimeError("callback failed")

    node.create_timer(0.01, boom)
    executor = QueueAwareExecutor(2, context=context)
    executor.add_node(node)
    try:
        with pytest.raises(RuntimeError, match="callback failed"):
            end = time.monotonic() + 5.0
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
