"""The error raised for malformed dataset files, naming the file and line."""

from __future__ import annotations

import pathlib


class DataFormatError(ValueError):
    """A dataset file is missing or malformed; the message names the file (and line, if any)."""

    def __init__(self, path: str | pathlib.Path, message: str, line: int | None = None) -> None:
        self.path = pathlib.Path(path)
        self.line = line
        where = f"{self.path}:{line}" if line is not None else f"{self.path}"
        super().__init__(f"{where}: {message}")
