"""Per-thread scratch buffers of the sensor passes: reused maps of a frame's size, so that a frame allocates no megabytes.

Each thread has its own (:data:`_SCRATCH`); a map that a pass writes is all zero again when
the frame is done (the caller zeroes what it wrote), a buffer holds what its last use left.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

_SCRATCH = threading.local()
IMAGE_SCRATCH = "image"
"""The :func:`_scratch` map that the compiled convolutions put a sparse image on (all zero again after each frame)."""


def _marks(n: int) -> np.ndarray:
    """A reused all-zero bitmap of at least ``n`` pixels (uint64 words; one per thread;
    :func:`starnav.sensor.kernels_exact._sparse_lookup` leaves it so)."""
    maps = _SCRATCH.__dict__
    marks = maps.get("marks")
    if marks is None or marks.size * 64 < n:
        marks = maps["marks"] = np.zeros((n + 63) // 64, dtype=np.uint64)
    return marks


def _buffer(name: str, n: int, dtype: Any = np.float32) -> np.ndarray:
    """A reused buffer (float32, or ``dtype``) of at least ``n`` pixels (its first ``n``; one per thread), contents left from its
    last use."""
    maps = _SCRATCH.__dict__
    buf = maps.get("buffer_" + name)
    if buf is None or buf.size < n or buf.dtype != dtype:
        buf = maps["buffer_" + name] = np.empty(n, dtype=dtype)
    return buf[:n]


def _scratch(name: str, n: int) -> np.ndarray:
    """A reused all-zero float32 map of at least ``n`` pixels (its first ``n``; one per thread); the caller zeroes what it wrote."""
    maps = _SCRATCH.__dict__
    buf = maps.get(name)
    if buf is None or buf.size < n:
        buf = maps[name] = np.zeros(n, dtype=np.float32)
    return buf[:n]
