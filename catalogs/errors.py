"""The one exception the catalogue package raises for bad input files, and its message helpers."""

from __future__ import annotations

import math
import re
from pathlib import Path


class CatalogError(Exception):
    """A catalogue file is missing, unreadable, not in a known format, or has a bad record.

    The message is one line naming the file and the problem; for a bad record
    it is ``"<file>: line N: field <name>: <problem>"`` (``record N`` for the
    binary BSC5 format, whose records are not lines).
    """


MAG_RANGE = (-2.0, 16.0)
"""Magnitudes accepted in any catalogue (Sirius is V -1.46; 16 is far past every supported catalogue)."""

BV_RANGE = (-1.0, 6.0)
"""B-V colour indices accepted (hot stars reach -0.4, the reddest carbon stars about +5.5)."""

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")


def record_error(path: str | Path, where: str, field: str, problem: str) -> CatalogError:
    """``CatalogError("<path>: <where>: field <field>: <problem>")``, kept to one line."""
    msg = f"{path}: {where}: field {field}: {problem}"
    return CatalogError(" ".join(msg.split()))


def parse_number(text: str) -> float | None:
    """The float written in ``text`` (plain decimal or exponent notation), or None.

    Stricter than ``float()``: no ``nan``/``inf``, no ``_`` digit separators,
    no embedded blanks.
    """
    s = text.strip()
    if not _NUMBER.match(s):
        return None
    value = float(s)
    return value if math.isfinite(value) else None


def fmt_range(lo: float, hi: float, hi_open: bool = False) -> str:
    """``"-2..16"`` or ``"0..<24"`` for messages."""
    return f"{lo:g}..{'<' if hi_open else ''}{hi:g}"
