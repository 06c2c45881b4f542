"""An event that a signal handler may set.

Python runs a signal handler in the main thread between two of its bytecodes. ``threading.Event``
guards its flag with a plain lock: when the signal lands while the main thread holds that lock
(entering or leaving ``Event.wait``), a handler calling ``Event.set()`` waits for the lock its
own thread holds, for ever (the bag player hung on Ctrl-C now and then, until killed).
``SignalSafeEvent.set()`` takes no lock: it sets a flag and writes a byte to a pipe that the
waits poll, so a wait in progress wakes at once.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import time

MAX_POLL_MS = 2**31 - 1
"""poll()'s longest timeout (about 24.8 days); a longer wait polls again."""


class SignalSafeEvent:
    """``is_set`` / ``set`` / ``wait`` as ``threading.Event`` (no ``clear``); ``set`` is safe in a
    signal handler, and from any thread. ``close()`` releases its pipe."""

    def __init__(self) -> None:
        self._flag = self._closed = False
        self._read, self._write = os.pipe()
        os.set_blocking(self._write, False)

    def is_set(self) -> bool:
        return self._flag

    def set(self) -> None:
        self._flag = True
        if self._closed:  # its descriptors' numbers may belong to another file by now
            return
        with contextlib.suppress(OSError):  # full (BlockingIOError: woken already), or closed
            os.write(self._write, b"\0")  # never read: the pipe stays readable, every wait wakes

    def wait(self, timeout: float | None = None) -> bool:
        """Block until set or ``timeout`` seconds have passed (None: no limit); the flag."""
        if self._flag or self._closed or (timeout is not None and timeout <= 0):
            return self._flag
        poller = select.poll()
        poller.register(self._read, select.POLLIN)
        if timeout is None:
            poller.poll()
            return self._flag
        deadline = time.monotonic() + timeout
        while not self._flag and (left := deadline - time.monotonic()) > 0:
            poller.poll(math.ceil(min(left * 1000, MAX_POLL_MS)))  # never early
        return self._flag

    def close(self) -> None:
        """Release the pipe (a wait after this returns the flag at once)."""
        if self._closed:
            return
        self._closed = True
        for fd in (self._read, self._write):
            with contextlib.suppress(OSError):
                os.close(fd)
