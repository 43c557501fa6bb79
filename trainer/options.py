"""Every training option and its default, with its checks: the one source for the CLI and the training run.

Imports no torch, so the command line can show these defaults without loading it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trainer import targets
from trainer.errors import TrainerError
from starnav.split import parse_fractions

SCHEDULES = ("none", "cosine", "step")
DOWNSAMPLE = ("sum", "max")
"""Pooling methods that keep point sources: area sum (a star's signal) or max (its peak)."""


@dataclass
class TrainConfig:
    """Every training option (the command line's, one to one)."""

    data_dir: str
    out: str | None = None
    arch: str = "resnet50"
    weights: str = "none"
    epochs: int = 50
    batch_size: int = 12
    lr: float = 1e-3
    lr_schedule: str = "none"
    patience: int | None = None
    image_size: int | None = None
    downsample: str = "sum"
    channels: int = 3
    target: str = "yaw"
    split: tuple[float, float, float] = (0.7, 0.15, 0.15)
    input: str = "png"
    device: str = "auto"
    workers: int = 2
    seed: int = 0
    skip_bad: bool = False
    max_samples: int | None = None
    amp: bool = True
    progress: bool | None = None

    def check(self) -> None:
        """TrainerError naming the first impossible option."""
        if self.epochs < 1:
            raise TrainerError(f"--epochs must be >= 1, got {self.epochs}")
        if self.batch_size < 1:
            raise TrainerError(f"--batch-size must be >= 1, got {self.batch_size}")
        if not (self.lr > 0 and np.isfinite(self.lr)):
            raise TrainerError(f"--lr must be a positive number, got {self.lr}")
        if self.lr_schedule not in SCHEDULES:
            raise TrainerError(f"--lr-schedule: unknown schedule {self.lr_schedule!r}; choose none, cosine or step")
        if self.patience is not None and self.patience < 1:
            raise TrainerError(f"--patience must be >= 1 epoch, got {self.patience}")
        if self.channels not in (3, 6):
            raise TrainerError(f"--channels must be 3 or 6, got {self.channels}")
        if self.target not in targets.TARGETS:
            raise TrainerError(f"--target: unknown target {self.target!r}; choose yaw or theta")
        if self.downsample not in DOWNSAMPLE:
            raise TrainerError(f"--downsample: unknown method {self.downsample!r}; choose sum or max")
        if self.workers < 0:
            raise TrainerError(f"--workers must be >= 0, got {self.workers}")
        if self.seed < 0:
            raise TrainerError(f"--seed must be >= 0, got {self.seed}")
        if self.max_samples is not None and self.max_samples < 2:
            raise TrainerError(f"--max-samples must be >= 2, got {self.max_samples}")
        self.split = parse_fractions(self.split)
