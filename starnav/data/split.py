"""Train/val/test assignment by a hash of the sample index: the same on every machine, whatever the row order."""

from __future__ import annotations

import hashlib
import math
from typing import Iterable, Sequence

from starnav.errors import ConfigError

SPLITS = ("train", "val", "test")
DEFAULT_SPLIT = (0.7, 0.15, 0.15)


def parse_fractions(text: str | Sequence[float]) -> tuple[float, float, float]:
    """'0.7,0.15,0.15' -> (0.7, 0.15, 0.15); ConfigError naming --split when impossible."""
    if isinstance(text, str):
        parts = [p.strip() for p in text.split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise ConfigError(f"--split: {text!r} is not three comma-separated numbers like 0.7,0.15,0.15") from None
    else:
        values = [float(v) for v in text]
    if len(values) != 3:
        raise ConfigError(f"--split: need three fractions train,val,test; got {len(values)}")
    if not all(math.isfinite(v) and v >= 0 for v in values):
        raise ConfigError(f"--split: fractions must be non-negative numbers, got {values}")
    if abs(sum(values) - 1.0) > 1e-6:
        raise ConfigError(f"--split: fractions must sum to 1, got {sum(values):g}")
    if values[0] <= 0 or values[1] <= 0:
        raise ConfigError("--split: the train and val fractions must be positive (val picks best.pt)")
    return values[0], values[1], values[2]


def unit_hash(index: int) -> float:
    """A number in [0, 1) fixed by the index alone (first 8 bytes of SHA-256 of its decimal text)."""
    digest = hashlib.sha256(str(int(index)).encode("ascii")).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def split_of(index: int, fractions: Sequence[float] = DEFAULT_SPLIT) -> str:
    """'train', 'val' or 'test' for one index."""
    u = unit_hash(index)
    if u < fractions[0]:
        return "train"
    if u < fractions[0] + fractions[1]:
        return "val"
    return "test"


def assign(indices: Iterable[int], fractions: Sequence[float] = DEFAULT_SPLIT) -> dict[str, list[int]]:
    """Sorted indices of each split."""
    out: dict[str, list[int]] = {s: [] for s in SPLITS}
    for i in sorted(int(i) for i in indices):
        out[split_of(i, fractions)].append(i)
    return out
