"""The trainer's one user-facing error type."""

from __future__ import annotations


class TrainerError(RuntimeError):
    """A user mistake or unusable input; its message is one line naming the file or option."""
