"""Every training option and its default, with its checks: the one source for the CLI and the training run.

Imports no torch, so the command line can show these defaults without loading it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from starnav.data.split import parse_fractions
from trainer import targets
from trainer.errors import TrainerError

SCHEDULES = ("none", "cosine", "step")
NORMS = ("batch", "group")
AUGMENTS = ("none", "yaw90")
DOWNSAMPLE = ("sum", "max")
"""Pooling methods that keep point sources: area sum (a star's signal) or max (its peak)."""
TIME_FEATURES = ("t", "sin_year", "cos_year")
"""``--time-input``'s features of a sample's epoch (trainer.timeinput): years since J2000 scaled by the training
range, and the Earth's orbital phase."""
TIME_HIDDEN = 256
"""Width of the hidden layer of the head that reads image and time features together (``--time-input``)."""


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
    target: str = "auto"
    split: tuple[float, float, float] = (0.7, 0.15, 0.15)
    input: str = "png"
    device: str = "auto"
    workers: int = 2
    seed: int = 0
    skip_bad: bool = False
    max_samples: int | None = None
    amp: bool = True
    progress: bool | None = None
    online: str | None = None
    online_samples: int = 2000
    heldout: int = 1000
    norm: str = "batch"
    augment: str = "none"
    stars: int = 512
    time_limit: float | None = None
    cache: bool = False
    time_input: bool = False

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
        if self.channels < 3 or self.channels % 3:
            raise TrainerError(f"--channels must be 3 (cameras tiled) or 3 x cameras (stacked: 6 for the seed), got {self.channels}")
        if self.target not in targets.ALL_TARGETS:
            raise TrainerError(f"--target: unknown target {self.target!r}; choose {', '.join(targets.ALL_TARGETS)}")
        if self.downsample not in DOWNSAMPLE:
            raise TrainerError(f"--downsample: unknown method {self.downsample!r}; choose sum or max")
        if self.workers < 0:
            raise TrainerError(f"--workers must be >= 0, got {self.workers}")
        if self.seed < 0:
            raise TrainerError(f"--seed must be >= 0, got {self.seed}")
        if self.max_samples is not None and self.max_samples < 2:
            raise TrainerError(f"--max-samples must be >= 2, got {self.max_samples}")
        if self.norm not in NORMS:
            raise TrainerError(f"--norm: unknown normalisation {self.norm!r}; choose batch or group")
        if self.augment not in AUGMENTS:
            raise TrainerError(f"--augment: unknown augmentation {self.augment!r}; choose none or yaw90")
        if self.stars < 8:
            raise TrainerError(f"--stars must be >= 8 detections per camera, got {self.stars}")
        if self.time_limit is not None and not self.time_limit > 0:
            raise TrainerError(f"--time-limit must be a positive number of minutes, got {self.time_limit}")
        if self.online_samples < 1:
            raise TrainerError(f"--online-samples must be >= 1, got {self.online_samples}")
        if self.time_input and self.online:
            raise TrainerError("--time-input: --online renders samples without epochs; train on a DATA_DIR made with "
                               "--epoch-range (without --online)")
        if not self.data_dir and not self.online:
            raise TrainerError("give a DATA_DIR, --online CONFIG, or both")
        self.split = parse_fractions(self.split)
