"""The node's service calls in progress, so that deactivation lets them finish first.

A deactivation (and so a shutdown) destroys the services and then, with ``save_on_shutdown``,
saves the anchors. A call already running at that moment (an ``add_anchor`` encoding its image,
a ``remove_anchor``) would commit after the save's snapshot and lose its change, and its
response would find the service gone. ``ServiceCalls`` counts the calls that run; ``close``
refuses new ones and waits, for a bounded time, for those running to respond.
"""

from __future__ import annotations

import collections
import contextlib
import threading
import time
from collections.abc import Iterator


class ServiceCalls:
    """Counts the service calls running; refuses new ones between ``close`` and ``open``."""

    def __init__(self) -> None:
        self._changed = threading.Condition()
        self._running: collections.Counter[str] = collections.Counter()
        self._open = False

    def open(self) -> None:
        """Accept calls again (activation)."""
        with self._changed:
            self._open = True

    @contextlib.contextmanager
    def run(self, name: str) -> Iterator[bool]:
        """Around one call of service ``name``: yields False (the call must be refused) once
        ``close`` has begun, True otherwise, counting the call as running until it returns."""
        with self._changed:
            accepted = self._open
            if accepted:
                self._running[name] += 1
        try:
            yield accepted
        finally:
            if accepted:
                with self._changed:
                    self._running[name] -= 1
                    self._changed.notify_all()

    def close(self, timeout_s: float) -> list[str]:
        """Refuse new calls and wait up to ``timeout_s`` for the running ones to return; the
        names of those still running after it (empty when all returned)."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            self._open = False
            while self._busy() and (left := deadline - time.monotonic()) > 0:
                self._changed.wait(left)
            return self._busy()

    def _busy(self) -> list[str]:
        return sorted(name for name, n in self._running.items() if n > 0)
