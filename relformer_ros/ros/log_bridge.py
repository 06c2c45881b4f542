"""Forward the package's Python log records to an rclpy logger (one format, and /rosout)."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from typing import Any

from rclpy.logging import LoggingSeverity

PACKAGE_LOGGER = "relformer_ros"


class RclpyHandler(logging.Handler):
    """Emit ``relformer_ros.*`` records through ``rclpy_logger`` (a child logger per module)."""

    def __init__(self, rclpy_logger: Any) -> None:
        super().__init__()
        self._logger = rclpy_logger
        self._children: dict[str, Any] = {}

    def retarget(self, rclpy_logger: Any) -> None:
        """Emit through ``rclpy_logger`` from now on (the node's own, once it exists: its
        name follows ``__node`` / ``__ns`` remaps, and only its children reach /rosout)."""
        self._logger, self._children = rclpy_logger, {}

    def emit(self, record: logging.LogRecord) -> None:
        try:
            name = record.name.removeprefix(PACKAGE_LOGGER).lstrip(".") or PACKAGE_LOGGER
            child = self._children.get(name)
            if child is None:
                child = self._children[name] = self._logger.get_child(name)
            severity = _SEVERITIES[min(record.levelno // 10, 4)]
            if not child.is_enabled_for(severity):  # the level now: set_logger_levels moves it
                return
            text = self.format(record)
            # one call site per severity: rclpy ties a call site to the first one it logs
            if severity == LoggingSeverity.ERROR:
                child.error(text)
            elif severity == LoggingSeverity.WARN:
                child.warning(text)
            elif severity == LoggingSeverity.INFO:
                child.info(text)
            else:
                child.debug(text)
        except Exception:
            self.handleError(record)


# rcutils' DEBUG..FATAL are 10..50, as Python's DEBUG..CRITICAL; a record below DEBUG is DEBUG
_SEVERITIES = (
    LoggingSeverity.DEBUG,
    LoggingSeverity.DEBUG,
    LoggingSeverity.INFO,
    LoggingSeverity.WARN,
    LoggingSeverity.ERROR,
)


@contextlib.contextmanager
def package_logging_to(rclpy_logger: Any) -> Iterator[RclpyHandler]:
    """Within the block, the package logger writes only through ``rclpy_logger``, at its
    effective level at each record (``--log-level``, or ``set_logger_levels`` while it runs;
    ``RclpyHandler.retarget`` switches to another logger)."""
    root = logging.getLogger(PACKAGE_LOGGER)
    handler = RclpyHandler(rclpy_logger)
    handler.setFormatter(logging.Formatter("%(message)s"))
    saved = root.level, root.propagate, root.handlers[:]
    root.handlers[:] = [handler]  # only: not also a CLI's stream handler set up earlier
    root.setLevel(logging.DEBUG)  # the handler asks rclpy's level: it may change at run time
    root.propagate = False  # not also to a root handler (a second copy in another format)
    try:
        yield handler
    finally:
        level, root.propagate, root.handlers[:] = saved
        root.setLevel(level)  # (not the attribute: setLevel clears the children's caches)
