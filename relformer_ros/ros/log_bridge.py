"""Forward the package's Python log records to an rclpy logger (one format, and /rosout)."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from typing import Any

PACKAGE_LOGGER = "relformer_ros"


class RclpyHandler(logging.Handler):
    """Emit ``relformer_ros.*`` records through ``rclpy_logger`` (a child logger per module)."""

    def __init__(self, rclpy_logger: Any) -> None:
        super().__init__()
        self._logger = rclpy_logger
        self._children: dict[str, Any] = {}

    def retarget(self, rclpy_logger: Any) -> None:
        """Emit through ``rclpy_logger`` from now on (the node's own, once it exists: its
        name follows ``__node`` / ``__ns`` remaps, and only its children reach /rosout), at
        its effective level (``--log-level``)."""
        self._logger, self._children = rclpy_logger, {}
        logging.getLogger(PACKAGE_LOGGER).setLevel(rclpy_level(rclpy_logger))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            name = record.name.removeprefix(PACKAGE_LOGGER).lstrip(".") or PACKAGE_LOGGER
            child = self._children.get(name)
            if child is None:
                child = self._children[name] = self._logger.get_child(name)
            text = self.format(record)
            if record.levelno >= logging.ERROR:
                child.error(text)
            elif record.levelno >= logging.WARNING:
                child.warning(text)
            elif record.levelno >= logging.INFO:
                child.info(text)
            else:
                child.debug(text)
        except Exception:
            self.handleError(record)


def rclpy_level(rclpy_logger: Any) -> int:
    """The Python logging level of ``rclpy_logger``'s effective severity (rcutils' DEBUG..FATAL
    are 10..50, as Python's DEBUG..CRITICAL)."""
    return int(rclpy_logger.get_effective_level()) or logging.INFO


@contextlib.contextmanager
def package_logging_to(rclpy_logger: Any) -> Iterator[RclpyHandler]:
    """Within the block, the package logger writes only through ``rclpy_logger``, at its
    effective level (``RclpyHandler.retarget`` switches to another)."""
    root = logging.getLogger(PACKAGE_LOGGER)
    handler = RclpyHandler(rclpy_logger)
    handler.setFormatter(logging.Formatter("%(message)s"))
    saved = root.level, root.propagate
    root.addHandler(handler)
    root.setLevel(rclpy_level(rclpy_logger))
    root.propagate = False  # not also to a root handler (a second copy in another format)
    try:
        yield handler
    finally:
        root.removeHandler(handler)
        root.level, root.propagate = saved
