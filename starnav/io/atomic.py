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


def check_writable(final: Path, option: str = "") -> None:
    """DatasetError naming ``final`` (and the option that gave it) unless a file can be written there now.

    Writes and removes the temporary sibling :func:`write_text_atomic` would use, so a command can
    refuse an unwritable output before its work, not after it.
    """
    final = Path(final)
    where = f"{option} {final}" if option else str(final)
    if final.is_dir():
        raise DatasetError(f"{where}: is a folder, not a file name")
    tmp = temp_path(final)
    try:
        with open(tmp, "x", encoding="utf-8"):
            pass
    except OSError as exc:
        raise DatasetError(f"{where}: cannot write there ({exc.strerror})") from None
    tmp.unlink(missing_ok=True)


def write_text_atomic(final: Path, text: str) -> None:
    """Write a whole text file atomically."""
    with atomic_file(final) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
