"""Errors of writing a session file: the file is taken, lost, or the disk is full.

Reading errors are :class:`hapticlab.session.model.SessionFormatError`. These
are the writer's: each names the file, and the run stops safely on any of them
(stages disabled, every finished trial kept) and prints the message as one line.
"""

from __future__ import annotations


class SessionWriteError(OSError):
    """A session file could not be written; the message names the file and why."""

    def __init__(self, path: str, message: str) -> None:
        self.path = str(path)
        super().__init__(f"{self.path}: {message}")

    def __str__(self) -> str:
        return self.args[0]


class SessionLocked(SessionWriteError):
    """Another process holds the session file (its advisory lock)."""


class SessionFileLost(SessionWriteError):
    """The session file was deleted or replaced while it was being written."""


class SessionDiskFull(SessionWriteError):
    """The disk holding the session file is full ("disk full")."""


class SessionOutputError(SessionWriteError):
    """The output folder cannot take the session file (not writable, not a folder, no room)."""
