"""Atomic writes: a file appears whole under its final name or not at all."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterator

from starnav.errors import DatasetError


def temp_path(final: Path) -> Path:
    """A temporary sibling of ``final`` (same folder, so the rename is atomic), keeping its suffix."""
    final = Path(final)
    return final.with_name(f".{final.stem}.tmp{os.getpid()}{final.suffix}")


@contextlib.contextmanager
def atomic_file(final: Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success rename it onto ``final``, on failure remove it."""
    tmp = temp_path(final)
    try:
        yield tmp
        if not tmp.exists():
            raise DatasetError(f"{final}: the renderer wrote nothing")
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(final: Path, text: str) -> None:
    """Write a whole text file atomically."""
    with atomic_file(final) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
