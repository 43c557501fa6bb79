"""Samples -> a torch Dataset of (input tensor, target, index)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from trainer import targets
from trainer.images import load_pair
from starnav.validate import Sample


@dataclass(frozen=True)
class InputSpec:
    """How image files become a network input; stored in every checkpoint."""

    kind: str  # png | exr
    resolution: int  # the dataset's per-camera size
    factor: int  # integer downsampling factor
    method: str  # sum | max
    channels: int  # 3 | 6

    @property
    def image_size(self) -> int:
        return self.resolution // self.factor

    def shape(self) -> tuple[int, int, int]:
        s = self.image_size
        return (3, 2 * s, s) if self.channels == 3 else (6, s, s)


class PairDataset(Dataset):
    """Image pairs of the given samples with encoded targets."""

    def __init__(self, samples: Sequence[Sample], spec: InputSpec, target: str, position_range: float):
        self.samples = list(samples)
        self.spec = spec
        self.targets = torch.from_numpy(targets.encode(
            np.array([s.x for s in self.samples]), np.array([s.z for s in self.samples]),
            np.array([s.yaw_deg for s in self.samples]), target, position_range,
        )) if self.samples else torch.zeros(0, targets.OUTPUTS[target])

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor, int]:
        s = self.samples[i]
        sp = self.spec
        return load_pair(s.top, s.bottom, sp.kind, sp.factor, sp.method, sp.channels), self.targets[i], s.index
