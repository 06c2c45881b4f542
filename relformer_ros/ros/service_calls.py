"""The node's service calls in progress, so that deactivation lets them finish first.

A deactivation (and so a shutdown) destroys the services and then, with ``save_on_shutdown``,
saves the anchors. A call already running at that moment (an ``add_anchor`` encoding its image,
a ``remove_anchor``) would commit after the save's snapshot and lose its change, and its
response would find the service gone. ``ServiceCalls`` counts each call from its start until
its response is sent (rclpy sends it after the callback returns: ``watch`` wraps the service's
``send_response``); ``close`` refuses new calls and waits, for a bounded time, for the running
ones to be answered.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Any


class ServiceCalls:
    """Counts the service calls not yet answered; refuses new ones between ``close`` and
    ``open``."""

    def __init__(self) -> None:
        self._changed = threading.Condition()
        self._running: collections.Counter[str] = collections.Counter()
        self._open = False

    def open(self) -> None:
        """Accept calls again (activation)."""
        with self._changed:
            self._open = True

    def watch(self, service: Any, name: str) -> None:
        """Count ``service``'s calls (named ``name``) as answered once rclpy has sent their
        response, whether the send succeeds or not."""
        send = service.send_response

        def send_then_count(response: Any, header: Any) -> None:
            try:
                send(response, header)
            finally:
                self.answered(name)

        service.send_response = send_then_count

    def begin(self, name: str) -> bool:
        """A call of ``name`` starts: counted until ``answered``; False when it must be refused
        (``close`` has begun)."""
        with self._changed:
            self._running[name] += 1
            return self._open

    def answered(self, name: str) -> None:
        """The response of a call of ``name`` was sent (or the call ended without one)."""
        with self._changed:
            self._running[name] -= 1
            self._changed.notify_all()

    def close(self, timeout_s: float) -> list[str]:
        """Refuse new calls and wait up to ``timeout_s`` for the running ones to be answered;
        the names of those still unanswered after it (empty when all were)."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            self._open = False
            while self._busy() and (left := deadline - time.monotonic()) > 0:
                self._changed.wait(left)
            return self._busy()

    def _busy(self) -> list[str]:
        return sorted(name for name, n in self._running.items() if n > 0)
