"""The one exception the catalogue package raises for bad input files."""

from __future__ import annotations


class CatalogError(Exception):
    """A catalogue file is missing, unreadable or not in a known format.

    The message is one line naming the file and the problem.
    """
