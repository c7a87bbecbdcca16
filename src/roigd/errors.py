"""Errors that the CLI turns into one line and a non-zero exit."""

from __future__ import annotations

from pathlib import Path


class RoigdError(Exception):
    """Base of every error roigd reports to a user (one line, no traceback)."""


class DataError(RoigdError):
    """Bad input data: names the file, the line where known, and the problem."""

    def __init__(self, path: str | Path | None, message: str, line: int | None = None) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.message = message
        where = self.path or "<input>"
        if line is not None:
            where = f"{where}:{line}"
        super().__init__(f"{where}: {message}")


class UsageError(RoigdError):
    """Arguments that cannot work together, or values out of range."""
