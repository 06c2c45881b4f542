"""A background thread at a lower CPU priority, for work that must not slow the frames down.

On a 2-core robot computer the camera driver, the image transport and the frame thread already
use both cores; a save of 1,000 anchors hashes and writes ~200 MB. Run on a thread whose nice
value is raised (Linux schedules threads as tasks, each with its own nice value), that work
takes the CPU the frames leave, not the frames' share. Elsewhere the priority is left as is
(``os.setpriority`` would change the whole process's).
"""

from __future__ import annotations

import logging
import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

logger = logging.getLogger(__name__)

BACKGROUND_NICE = 10
"""Nice value added to a background thread's (nice 10 gets ~1/10 of a nice-0 thread's CPU when
both want the same core)."""


def _lower_priority(increment: int) -> None:
    if not sys.platform.startswith("linux"):
        return
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + increment)
    except OSError as e:  # e.g. a seccomp profile that forbids it: the work still runs
        logger.info("background thread keeps its priority (%s)", e)


def background_executor(name: str, increment: int = BACKGROUND_NICE) -> ThreadPoolExecutor:
    """One worker thread named ``name`` whose nice value is raised by ``increment``."""
    return ThreadPoolExecutor(
        1, thread_name_prefix=name, initializer=_lower_priority, initargs=(increment,)
    )
