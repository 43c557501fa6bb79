"""Atomic writes: a file appears whole under its final name or not at all.

A write that fails (a full disk, a quota, a read-only folder) removes its temporary file and ends in a
:class:`starnav.errors.DatasetError` naming the final file: one line, nothing half-written left behind.  A PNG or
OpenEXR file is checked whole before it takes its name (:func:`starnav.io.verify.incomplete`): Blender's writer
leaves a cut file on a full disk and reports nothing.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterator

from starnav.errors import DatasetError
from starnav.io.verify import incomplete


def temp_path(final: Path) -> Path:
    """A temporary sibling of ``final`` (same folder, so the rename is atomic), keeping its suffix."""
    final = Path(final)
    return final.with_name(f".{final.stem}.tmp{os.getpid()}{final.suffix}")


def _disk_full(path: Path) -> bool:
    """True when the filesystem holding ``path`` has no block left for this user."""
    try:
        return os.statvfs(Path(path).parent).f_bavail == 0
    except (OSError, AttributeError):  # AttributeError: no statvfs (Windows)
        return False


def _full_note(path: Path) -> str:
    return ": no space left on device" if _disk_full(path) else ""


def write_failure(final: Path, exc: OSError) -> DatasetError:
    """The one-line error of a failed write of ``final`` (``cannot write it: No space left on device``)."""
    return DatasetError(f"{final}: cannot write it: {exc.strerror or exc}")


@contextlib.contextmanager
def atomic_file(final: Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success rename it onto ``final``, on failure remove it.

    An OSError of the temporary file (or of no named file: a write's ENOSPC names none) becomes a DatasetError naming
    ``final``; one of another file passes as it is.
    """
    tmp = temp_path(final)
    try:
        yield tmp
        if not tmp.exists():
            raise DatasetError(f"{final}: the renderer wrote nothing{_full_note(tmp)}")
        problem = incomplete(tmp)
        if problem:
            raise DatasetError(f"{final}: the writer left an incomplete file ({problem}){_full_note(tmp)}")
        os.replace(tmp, final)
    except OSError as exc:
        if exc.filename is not None and os.fspath(exc.filename) not in (os.fspath(tmp), os.fspath(final)):
            raise
        raise write_failure(Path(final), exc) from exc
    except DatasetError:
        raise
    except Exception as exc:  # a writer that reports a full disk its own way (OpenEXR, torch.save: RuntimeError)
        if _disk_full(tmp):
            raise DatasetError(f"{final}: cannot write it: No space left on device") from exc
        raise
    finally:
        with contextlib.suppress(OSError):  # a failing clean-up must not hide the error the user should see
            tmp.unlink(missing_ok=True)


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
