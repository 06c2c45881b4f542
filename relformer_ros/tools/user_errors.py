"""How the command-line tools end on a user's mistake or Ctrl-C: one line naming the problem and
exit 1, or exit 130 on an interrupt, instead of a traceback (``--log-level DEBUG`` logs it)."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable

from relformer_ros.model.checkpoint import CheckpointError

INTERRUPTED_EXIT = 130
"""The shell's code for a process ended by SIGINT."""

USER_ERRORS = (ValueError, OSError, CheckpointError)
"""What a recipe, config, dataset, checkpoint or output folder that cannot be used raises
(ConfigError, DataFormatError and ResumeError are ValueErrors; a missing file or RunExistsError
an OSError)."""


def run_reporting(
    prog: str,
    body: Callable[[], int | None],
    errors: tuple[type[BaseException], ...],
    interrupted: str = "interrupted",
) -> int:
    """``body()``'s exit status; ``errors`` it raises become ``prog: error: ...`` and 1, Ctrl-C
    becomes ``prog: interrupted`` and 130."""
    try:
        return int(body() or 0)
    except errors as e:
        logging.getLogger(prog).debug("%s failed", prog, exc_info=True)
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return INTERRUPTED_EXIT
