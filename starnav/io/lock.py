"""Advisory OS file locks (``fcntl.flock``): one writer at a time, released by the OS when the process ends.

A lock is an empty file that stays in place (deleting it would let a second process lock
a new file of the same name while the first still holds the old one).  The lock belongs to
the open file: forked workers share it, and it is dropped when the last process holding the
file ends (a killed run whose render workers were killed with it at once), so a stale lock
never blocks a rerun; orphaned workers still running hold it until they end.  Where ``fcntl`` is missing (Windows) locking is a no-op.
On NFS, Linux maps ``flock`` to the server's byte-range locks (NFSv4 locking must work).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]


class FileLock:
    """An exclusive lock on ``path`` (created if missing); :meth:`acquire` then :meth:`release`."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock now."""
        return self._fd is not None

    def acquire(self, wait_s: float = 0.0, poll_s: float = 0.05) -> bool:
        """Take the lock, waiting up to ``wait_s`` seconds; False if another process holds it (OSError if the file cannot be opened)."""
        if self._fd is not None:
            return True
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        if fcntl is None:
            self._fd = fd
            return True
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    os.close(fd)
                    return False
                time.sleep(poll_s)
                continue
            except OSError:  # e.g. ENOLCK: a filesystem without locking (NFS without lockd)
                os.close(fd)
                raise
            self._fd = fd
            return True

    def release(self) -> None:
        """Drop the lock (closing its file releases it); a no-op when not held."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def __del__(self) -> None:  # a writer dropped without close() still frees its lock
        try:
            self.release()
        except Exception:  # noqa: BLE001  interpreter shutdown: the OS frees it anyway
            pass
