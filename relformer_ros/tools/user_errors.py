"""How the command-line tools end on a user's mistake or Ctrl-C: one line naming the problem and
exit 1, or exit 130 on an interrupt, instead of a traceback (``--log-level DEBUG`` logs it)."""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Callable, Iterator

from relformer_ros.model.checkpoint import CheckpointError

INTERRUPTED_EXIT = 130
"""The shell's code for a process ended by SIGINT (128 + the signal: 143 for SIGTERM)."""

USER_ERRORS = (ValueError, OSError, CheckpointError)
"""What a recipe, config, dataset, checkpoint or output folder that cannot be used raises
(ConfigError, DataFormatError and ResumeError are ValueErrors; a missing file or RunExistsError
an OSError)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, unwinding like Ctrl-C (a cluster's preemption, ``kill``, systemd's stop)."""


@contextlib.contextmanager
def _sigterm_unwinds() -> Iterator[None]:
    """Within the block SIGTERM raises ``Terminated`` in the main thread (its files are
    finished or removed on the way out, as after Ctrl-C); elsewhere nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminate(signum: int, frame: object) -> None:
        raise Terminated(signal.Signals(signum).name)

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_reporting(
    prog: str,
    body: Callable[[], int | None],
    errors: tuple[type[BaseException], ...],
    interrupted: str | Callable[[], str] = "interrupted",
) -> int:
    """``body()``'s exit status; ``errors`` it raises become ``prog: error: ...`` and 1, Ctrl-C
    becomes ``prog: interrupted`` (``interrupted``, or what it returns then) and 130, SIGTERM
    the same and 143."""
    try:
        with _sigterm_unwinds():
            return int(body() or 0)
    except errors as e:
        logging.getLogger(prog).debug("%s failed", prog, exc_info=True)
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as e:
        said = interrupted() if callable(interrupted) else interrupted
        by = " (SIGTERM)" if isinstance(e, Terminated) else ""
        print(f"{prog}: {said}{by}", file=sys.stderr)
        return 128 + signal.SIGTERM if isinstance(e, Terminated) else INTERRUPTED_EXIT
