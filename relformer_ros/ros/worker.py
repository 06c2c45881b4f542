"""The inference thread: a one-slot mailbox that keeps only the newest frame, and its consumer.

The image callback only ``put``s into the mailbox (never waits); the worker thread ``take``s
and runs the slow part. A frame that arrives while the previous one is still waiting replaces
it (``put`` returns True and the node counts a drop), so frames never queue and the age of a
published pose is bounded by one inference, however fast the camera is.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

logger = logging.getLogger(__name__)

T = TypeVar("T")


class Mailbox(Generic[T]):
    """Holds at most one item: ``put`` replaces an untaken one, ``take`` waits for one."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: T | None = None
        self._closed = False

    def put(self, item: T) -> bool:
        """Store ``item`` (never blocks); True when it replaced an item nobody took."""
        with self._cond:
            replaced = self._item is not None
            self._item = item
            self._cond.notify()
            return replaced

    def take(self, timeout: float | None = None) -> T | None:
        """The newest item (removing it), or None on timeout or once closed."""
        with self._cond:
            self._cond.wait_for(lambda: self._item is not None or self._closed, timeout)
            if self._closed:
                return None
            item, self._item = self._item, None
            return item

    def close(self) -> None:
        """Wake every waiting ``take`` (which returns None from now on)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class Worker(Generic[T]):
    """A thread that calls ``handle(item)`` for each item taken from ``mailbox`` until stopped.

    An exception from ``handle`` is passed to ``on_error`` (default: logged) and the thread
    carries on with the next item: one bad frame never stops localization.
    """

    def __init__(
        self,
        mailbox: Mailbox[T],
        handle: Callable[[T], None],
        on_error: Callable[[BaseException], None] | None = None,
        name: str = "worker",
    ) -> None:
        self.mailbox = mailbox
        self._handle = handle
        self._on_error = on_error or (lambda e: logger.exception("worker: %s", e))
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self.mailbox.take()
            if item is None:
                return
            try:
                self._handle(item)
            except Exception as e:  # keep the thread alive whatever one item does
                self._on_error(e)

    def stop(self, timeout: float | None = None) -> bool:
        """Close the mailbox and wait for the item in progress; True when the thread ended."""
        self.mailbox.close()
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()
