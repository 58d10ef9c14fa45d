"""Exceptions raised by the library. Only the CLI turns them into messages and exit codes."""

from __future__ import annotations

from pathlib import Path


class DsphPostError(Exception):
    """Base class of every error dsph-post raises on purpose."""


class InputError(DsphPostError):
    """An input file is unreadable, truncated, inconsistent or holds invalid values.

    The message always names the file and what was wrong with it.
    """

    def __init__(self, path: str | Path | None, problem: str):
        self.path = Path(path) if path is not None else None
        self.problem = problem
        where = f"{self.path}: " if self.path is not None else ""
        super().__init__(f"{where}{problem}")


class SettingsError(DsphPostError):
    """A setting or command-line option has an invalid value."""
