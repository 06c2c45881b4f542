"""Run ``LocalizerNode`` in this process: rclpy up with the node's own signal handlers, spin on
the node's executor until a signal (or, managed, the shutdown transition), then close in order
(the services drained, ``save_on_shutdown``), with the exit code the docs give (docs/node.md).
"""

from __future__ import annotations

import re
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.exceptions import InvalidHandle
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.signals import SignalHandlerOptions

from relformer_ros.ros.executor import QueueAwareExecutor
from relformer_ros.ros.log_bridge import RclpyHandler, package_logging_to
from relformer_ros.ros.node import NODE_NAME, LocalizerNode
from relformer_ros.ros.parameters import ParameterError

EXECUTOR_THREADS = 4
SHUTDOWN_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""Each stops the node cleanly (save_on_shutdown included): SIGHUP is what a closed terminal
or an ssh session's end sends."""


def run(args: Sequence[str] | None = None, managed: bool = False) -> int:
    """Start rclpy and the node, spin until SIGINT/SIGTERM/SIGHUP (or, managed, until its
    shutdown transition), shut down cleanly; the exit code.

    ``args``: the command line (``--ros-args ...`` is read from it; default ``sys.argv``).
    ``managed``: leave the lifecycle to a manager (launch, nav2's lifecycle manager, the
    ``change_state`` service); otherwise configure and activate at once.
    Returns 0 after a signal, 2 for invalid parameters or (unmanaged) an unusable anchor file
    (one that cannot be loaded, or with save_on_shutdown one that cannot be written), 1 when
    (unmanaged) the model cannot be loaded or the shutdown save failed.
    """
    context = rclpy.Context()
    # our own handlers (not rclpy's): a signal only sets an event, and the spin loop below
    # notices it within one spin_once, then saves anchors and tears down in order
    try:
        rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as e:  # rcl's RCLError, UnknownROSArgsError: a bad --ros-args
        print(f"{NODE_NAME}: invalid ROS arguments: {ros_args_error(e)}", file=sys.stderr)
        return 2
    log = rclpy.logging.get_logger(NODE_NAME)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in SHUTDOWN_SIGNALS}
    try:
        with package_logging_to(log) as bridge:
            return _run_node(args, managed, context, stop, log, bridge)
    finally:
        rclpy.try_shutdown(context=context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run_node(
    args: Sequence[str] | None,
    managed: bool,
    context: Any,
    stop: threading.Event,
    log: Any,
    bridge: RclpyHandler,
) -> int:
    """Make the node, bring it up (unless ``managed``) and spin it; the exit code. The node is
    destroyed before the package's records leave its logger (what it logs then reaches it)."""
    try:
        node = LocalizerNode(sys.argv if args is None else args, context=context)
    except ParameterError as e:
        log.error(str(e))
        return 2
    try:
        log = node.get_logger()  # its name follows __node / __ns remaps; reaches /rosout
        bridge.retarget(log)
        if not managed:
            if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                error = node.startup_error
                return error.exit_code if error is not None else 1
            node.trigger_activate()
        else:
            log.info("managed: waiting for the configure transition")
        return _spin(node, context, stop, log)
    finally:
        node.destroy_node()


def ros_args_error(exc: RuntimeError) -> str:
    """What rclpy.init's error says, without rcl's source locations (``, at file.c:123``)."""
    if type(exc).__name__ == "UnknownROSArgsError":
        return f"unknown ROS argument(s) {exc}"
    return re.sub(r", at \S+:\d+", "", str(exc)).removeprefix("failed to initialize rcl: ")


def _spin(node: LocalizerNode, context: Any, stop: threading.Event, log: Any) -> int:
    """Spin until a signal or the shutdown transition; close and return the exit code."""
    executor = QueueAwareExecutor(EXECUTOR_THREADS, context=context)
    executor.add_node(node)
    switch_ms = node.settings.gil_switch_interval_ms
    if switch_ms > 0:  # this process is the node's own: the interpreter setting is ours to set
        sys.setswitchinterval(switch_ms * 1e-3)
    saved = False
    try:

        def running() -> bool:
            return not stop.is_set() and node.lifecycle_state != "finalized"

        _spin_while(executor, context, running, log)
    finally:
        log.info("shutting down")
        saved = _close_spinning(node, executor, context, log)
        executor.shutdown(timeout_sec=2.0)
    return 0 if saved else 1


def _spin_while(executor: Any, context: Any, running: Callable[[], bool], log: Any) -> None:
    """Spin ``executor`` while ``running()`` and the context are ok."""
    while running() and context.ok():
        try:
            executor.spin_once(timeout_sec=0.1)
        except InvalidHandle:
            # a transition (a service callback on another executor thread) destroyed a
            # subscription while this thread was adding it to the wait set; the next
            # spin builds the wait set again from the entities that remain
            continue
        except Exception as e:  # a callback's bug (surfaced here) must not end the node
            log.error(f"a callback raised {e!r}; the node goes on:\n{traceback.format_exc()}")


def _close_spinning(node: LocalizerNode, executor: Any, context: Any, log: Any) -> bool:
    """``node.close()`` on a thread of its own while this one goes on spinning: the calls it
    waits for are answered, their depth images arrive, and calls that come meanwhile are
    refused with a message rather than left unanswered. Whether the close (its save) worked."""
    result: list[bool] = []

    def close() -> None:
        try:
            result.append(node.close())
        except Exception as e:
            log.error(f"closing the node failed: {e!r}\n{traceback.format_exc()}")

    closing = threading.Thread(target=close, name="close")
    closing.start()
    _spin_while(executor, context, closing.is_alive, log)
    closing.join()
    return bool(result and result[0])
