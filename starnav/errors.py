"""The errors a user's mistake raises: one line each, naming the option or file."""

from __future__ import annotations


class ConfigError(ValueError):
    """A user-facing configuration mistake; its message is one line naming the option."""


class DatasetError(RuntimeError):
    """A dataset folder that cannot be written or read as asked; one-line message."""
