"""Exceptions with one-line, user-facing messages.

Bad input anywhere in fast3d raises a :class:`Fast3DError` subclass whose message names the file
(or record) and the problem in one line; the CLI prints it and exits with status 2.
"""

from __future__ import annotations

from pathlib import Path


class Fast3DError(ValueError):
    """Base class of fast3d's user-facing errors."""


class DataError(Fast3DError):
    """A file or record that cannot be used: ``"<path>: <problem>"``."""

    def __init__(self, path: str | Path | None, problem: str):
        self.path = None if path is None else Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}" if path is not None else problem)

    def __reduce__(self):
        # rebuilt from (path, problem), so an error raised in a worker process (parallel
        # sequences) reaches the parent as itself rather than breaking the process pool
        return (type(self), (self.path, self.problem))


class ConfigError(Fast3DError):
    """An invalid configuration value."""
