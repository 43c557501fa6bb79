"""Checkpoints: written atomically (temporary file + rename), read with one-line errors.

They hold only tensors and plain Python values, so they load with
torch.load(weights_only=True): opening a checkpoint never runs pickled code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from starnav.io.atomic import atomic_file
from trainer.errors import TrainerError

FORMAT = "starnav-trainer-checkpoint-1"
LAST, BEST = "last.pt", "best.pt"


def save(obj: dict[str, Any], path: Path) -> None:
    """torch.save to a temporary sibling, then rename: a kill never leaves half a checkpoint."""
    with atomic_file(Path(path)) as tmp:
        torch.save({"format": FORMAT, **obj}, tmp)


def load(path: Path) -> dict[str, Any]:
    """A checkpoint written by save(); TrainerError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise TrainerError(f"{path}: no such checkpoint")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise TrainerError(f"{path}: unreadable checkpoint ({type(exc).__name__})") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise TrainerError(f"{path}: not a starnav trainer checkpoint")
    return obj


def find(run: Path, which: str = "best") -> Path:
    """RUN/best.pt or RUN/last.pt (or an explicit file); TrainerError naming what is missing."""
    run = Path(run)
    if which not in ("best", "last"):
        path = Path(which)
        if not path.is_file():
            raise TrainerError(f"--checkpoint: {path}: no such file")
        return path
    if not run.exists():
        raise TrainerError(f"{run}: no such run folder")
    if not run.is_dir():
        raise TrainerError(f"{run}: not a run folder")
    path = run / (BEST if which == "best" else LAST)
    if not path.is_file():
        raise TrainerError(f"{path}: no checkpoint in this run folder (train first, or pick --checkpoint last)")
    return path
