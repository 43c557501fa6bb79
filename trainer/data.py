"""Samples -> torch Datasets: image pairs or detected star lists, with encoded targets.

:class:`PairDataset` is what the trainer uses; :class:`StarnavDataset` is the same data for
people with their own training loop; :func:`read_labels` is a dataset's label table as a pandas
DataFrame.  Online (rendered on the fly) samples live in :mod:`trainer.online`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from trainer import targets
from trainer.errors import TrainerError
from trainer.images import downsample, load_pair, read_image, stack_pair
from starnav.validate import Sample

AUGMENTS = ("none", "yaw90")
"""Physically valid augmentation: ``yaw90`` turns the probe by a random multiple of 90 degrees of yaw
(both images turned by quarter turns in opposite senses, label yaw + 90 k; exact for square images)."""


@dataclass(frozen=True)
class InputSpec:
    """How image files become a network input; stored in every checkpoint."""

    kind: str  # png | exr
    resolution: int  # the dataset's per-camera size
    factor: int  # integer downsampling factor
    method: str  # sum | max
    channels: int  # 3 | 6
    stars: int = 0  # > 0: star lists of this many detections per camera instead of images

    @property
    def image_size(self) -> int:
        return self.resolution // self.factor

    def shape(self) -> tuple[int, int, int]:
        if self.stars:
            from trainer.stars import FEATURES

            return (2, self.stars, FEATURES)
        s = self.image_size
        return (3, 2 * s, s) if self.channels == 3 else (6, s, s)


def load_input(spec: InputSpec, top: Path, bottom: Path) -> torch.Tensor:
    """One network input from two image files (images, or star lists when ``spec.stars``)."""
    if spec.stars:
        from trainer.stars import load_star_pair

        return load_star_pair(top, bottom, spec.stars)
    return load_pair(top, bottom, spec.kind, spec.factor, spec.method, spec.channels)


def quarter_turns(seed: int, epoch: int, index: int) -> int:
    """The augmentation's quarter turns for (seed, epoch, index): a fixed hash, the same on every machine."""
    digest = hashlib.sha256(f"yaw90:{seed}:{epoch}:{index}".encode("ascii")).digest()
    return digest[0] % 4


def augment_pair(x: torch.Tensor, spec: InputSpec, q: int) -> torch.Tensor:
    """The network input ``x`` as the probe would see it after q x 90 degrees more yaw."""
    from trainer.stars import rotate_images, rotate_stars

    if q % 4 == 0:
        return x
    if spec.stars:
        return rotate_stars(x, q)
    s = spec.image_size
    top, bottom = (x[:, :s], x[:, s:]) if spec.channels == 3 else (x[:3], x[3:])
    return stack_pair(*rotate_images(top, bottom, q), spec.channels)


class EpochSampler(Sampler[int]):
    """Wraps a sampler with an ``epoch`` (DistributedSampler) and yields ``epoch * n + i``.

    Datasets that vary per epoch (augmentation, online rendering) decode the epoch from the
    item number, so persistent DataLoader workers need no message when the epoch changes.
    """

    def __init__(self, inner: Any, n: int):
        self.inner, self.n = inner, n

    def __iter__(self):
        e = int(getattr(self.inner, "epoch", 0))
        return (e * self.n + int(i) for i in self.inner)

    def __len__(self) -> int:
        return len(self.inner)


class PairDataset(Dataset):
    """Image pairs (or star lists) of the given samples with encoded targets.

    Item ``j`` is sample ``j % len`` in epoch ``j // len`` (see :class:`EpochSampler`); with
    ``augment='yaw90'`` the epoch and index pick its quarter turns.
    """

    def __init__(self, samples: Sequence[Sample], spec: InputSpec, target: str, position_range: float,
                 augment: str = "none", seed: int = 0, cache: dict[int, torch.Tensor] | None = None):
        self.samples = list(samples)
        self.spec = spec
        self.target, self.position_range = target, position_range
        self.augment, self.seed = augment, seed
        self.cache = cache if cache is not None else {}
        self.targets = torch.from_numpy(targets.encode(
            np.array([s.x for s in self.samples]), np.array([s.z for s in self.samples]),
            np.array([s.yaw_deg for s in self.samples]), target, position_range,
        )) if self.samples else torch.zeros(0, targets.OUTPUTS[target])

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, j: int) -> tuple[torch.Tensor, torch.Tensor, int]:
        epoch, i = divmod(int(j), len(self.samples))
        s = self.samples[i]
        x = self.cache.get(s.index)
        if x is None:
            x = load_input(self.spec, s.top, s.bottom)
        if self.augment == "yaw90":
            q = quarter_turns(self.seed, epoch, s.index)
            if q:
                y = torch.from_numpy(targets.encode(np.array([s.x]), np.array([s.z]), np.array([s.yaw_deg + 90.0 * q]),
                                                    self.target, self.position_range)[0])
                return augment_pair(x, self.spec, q), y, s.index
        return x, self.targets[i], s.index


def _star_item(args: tuple[int, str, str, int]) -> tuple[int, torch.Tensor]:
    from trainer.stars import load_star_pair

    index, top, bottom, k = args
    return index, load_star_pair(Path(top), Path(bottom), k)


def detect_all(samples: Sequence[Sample], k: int, workers: int = 1,
               log: Callable[[str], None] = lambda _m: None) -> dict[int, torch.Tensor]:
    """Star lists of every sample, detected once (``workers`` processes): the cache of a star model's epochs."""
    import time

    t = time.perf_counter()
    jobs = [(s.index, str(s.top), str(s.bottom), k) for s in samples]
    if workers > 1 and len(jobs) > 8:
        import multiprocessing

        with multiprocessing.get_context("fork").Pool(workers) as pool:
            out = dict(pool.imap_unordered(_star_item, jobs, chunksize=16))
    else:
        out = dict(map(_star_item, jobs))
    log(f"detected stars in {len(jobs)} pairs in {time.perf_counter() - t:.1f} s")
    return out


def read_labels(data_dir: Path | str, split: str = "all", fractions: Sequence[float] = (0.7, 0.15, 0.15)):
    """The label table of a dataset folder as a pandas DataFrame (checked first; TrainerError on problems).

    Columns: index, x, z, y (1e6 km), yaw_deg, theta, top, bottom (absolute image paths) and
    split (train | val | test by the index hash under ``fractions``).  ``split`` keeps one split.
    """
    import pandas as pd

    from starnav.split import split_of

    samples = _checked_samples(data_dir)
    df = pd.DataFrame({
        "index": [s.index for s in samples], "x": [s.x for s in samples], "z": [s.z for s in samples],
        "y": [s.y for s in samples], "yaw_deg": [s.yaw_deg for s in samples], "theta": [s.theta for s in samples],
        "top": [str(s.top) for s in samples], "bottom": [str(s.bottom) for s in samples],
        "split": [split_of(s.index, tuple(fractions)) for s in samples],
    })
    if split != "all":
        _check_split(split)
        df = df[df["split"] == split].reset_index(drop=True)
    return df


def _check_split(split: str) -> None:
    if split not in ("train", "val", "test", "all"):
        raise TrainerError(f"split: unknown split {split!r}; choose train, val, test or all")


def _checked_samples(data_dir: Path | str, input_kind: str = "png") -> list[Sample]:
    from starnav.config import ConfigError
    from starnav.dataset import DatasetError
    from trainer.probe import load_checked

    try:
        return load_checked(data_dir, input_kind, log=lambda _m: None).samples
    except (DatasetError, ConfigError) as exc:
        raise TrainerError(str(exc)) from None


class StarnavDataset(Dataset):
    """A starnav dataset folder for your own training loop.

    ``StarnavDataset("data/", split="train", image_size=128)`` yields ``(image, labels)``:
    ``image`` a float32 tensor (3, 2S, S) (top camera above bottom; ``channels=6`` gives
    (6, S, S)) of the stored sRGB values in [0, 1], area-sum pooled to ``image_size`` (default:
    the dataset's resolution); with ``stars=K`` instead the (2, K, 4) star lists of
    :mod:`trainer.stars`.  ``labels`` is a dict of tensors: ``index``, ``x``, ``z``, ``y``
    (1e6 km), ``yaw_deg``, ``theta`` and ``target`` (the trainer's encoded target, ``target``
    mode yaw or theta).  The split is the trainer's (hash of the index, ``fractions``).
    """

    def __init__(self, data_dir: Path | str, split: str = "train", image_size: int | None = None, channels: int = 3,
                 downsample: str = "sum", stars: int = 0, target: str = "yaw",
                 fractions: Sequence[float] = (0.7, 0.15, 0.15), input: str = "png"):
        from starnav.split import parse_fractions, split_of
        from trainer.probe import load_checked
        from starnav.config import ConfigError
        from starnav.dataset import DatasetError
        from trainer.images import downsample_factor

        _check_split(split)
        if target not in targets.TARGETS:
            raise TrainerError(f"target: unknown target {target!r}; choose yaw or theta")
        if channels not in (3, 6):
            raise TrainerError(f"channels must be 3 or 6, got {channels}")
        try:
            check = load_checked(data_dir, input, log=lambda _m: None)
            fr = parse_fractions(fractions)
        except (DatasetError, ConfigError) as exc:
            raise TrainerError(str(exc)) from None
        res = int(check.config["resolution"])
        self.config = check.config
        self.position_range = float(check.config["position_range"])
        self.spec = InputSpec(kind=input, resolution=res, factor=downsample_factor(res, image_size), method=downsample,
                              channels=channels, stars=int(stars))
        self.samples = [s for s in check.samples if split == "all" or split_of(s.index, fr) == split]
        self.target = target
        self._targets = PairDataset(self.samples, self.spec, target, self.position_range).targets

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        s = self.samples[i]
        labels = {"index": torch.tensor(s.index), "x": torch.tensor(s.x), "z": torch.tensor(s.z), "y": torch.tensor(s.y),
                  "yaw_deg": torch.tensor(s.yaw_deg), "theta": torch.tensor(s.theta), "target": self._targets[i]}
        return load_input(self.spec, s.top, s.bottom), labels

    def decode(self, outputs: torch.Tensor | np.ndarray) -> dict[str, np.ndarray]:
        """Network outputs (N, 4 or 3) -> x, z (1e6 km) and yaw_deg, the inverse of the ``target`` label."""
        out = outputs.detach().cpu().numpy() if isinstance(outputs, torch.Tensor) else np.asarray(outputs)
        x, z, yaw = targets.decode(out, self.target, self.position_range)
        return {"x": x, "z": z, "yaw_deg": yaw}


__all__ = ["AUGMENTS", "EpochSampler", "InputSpec", "PairDataset", "StarnavDataset", "augment_pair", "detect_all",
           "load_input", "read_image", "read_labels", "downsample"]
