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

from starnav.data.check import Sample
from trainer import targets
from trainer.errors import TrainerError
from trainer.images import downsample, downsample_factor, load_cameras, read_image, stack_pair

AUGMENTS = ("none", "yaw90")
"""Physically valid augmentation: ``yaw90`` turns the probe by a random multiple of 90 degrees of yaw
(both images turned by quarter turns in opposite senses, label yaw + 90 k; exact for square images)."""


@dataclass(frozen=True)
class InputSpec:
    """How image files become a network input; stored in every checkpoint."""

    kind: str  # png | exr
    resolution: int  # the dataset's per-camera size (general rigs: the widest camera's width)
    factor: int  # integer downsampling factor
    method: str  # sum | max
    channels: int  # 3 (cameras tiled top to bottom) | 3 x cameras (stacked as channels)
    stars: int = 0  # > 0: star lists of this many detections per camera instead of images
    cameras: tuple[str, ...] = ("top", "bottom")
    """The cameras in input order (the rig's order)."""
    sizes: tuple[tuple[int, int], ...] = ()
    """Per camera (width, height) in px at full resolution; empty: every camera resolution x resolution."""

    @property
    def image_size(self) -> int:
        return self.resolution // self.factor

    def camera_sizes(self) -> tuple[tuple[int, int], ...]:
        """(width, height) of every camera at full resolution."""
        return tuple(self.sizes) or tuple((self.resolution, self.resolution) for _ in self.cameras)

    def shape(self) -> tuple[int, int, int]:
        if self.stars:
            from trainer.stars import FEATURES

            return (len(self.cameras), self.stars, FEATURES)
        pooled = [(w // self.factor, h // self.factor) for w, h in self.camera_sizes()]
        if self.channels == 3:
            return (3, sum(h for _, h in pooled), pooled[0][0])
        return (self.channels, pooled[0][1], pooled[0][0])


def input_spec(config: dict[str, Any], kind: str, image_size: int | None, method: str, channels: int, stars: int,
               general: bool) -> InputSpec:
    """The input of a dataset: the seed's two square cameras, or (``general``) every camera of its rig.

    TrainerError when ``--image-size`` or ``--channels`` cannot lay out the rig's cameras:
    tiling (3 channels) needs equal pooled widths, stacking (3 x cameras) equal pooled sizes.
    """
    resolution = int(config["resolution"])
    if not general:
        if channels not in (3, 6):
            raise TrainerError(f"--channels {channels}: the seed's two cameras take 3 (top above bottom) or 6 (stacked)")
        return InputSpec(kind=kind, resolution=resolution, factor=downsample_factor(resolution, image_size), method=method,
                         channels=channels, stars=stars)
    from starnav.geometry.rigs import load_rig

    rig = load_rig(str(config.get("rig", "seed")), resolution, float(config.get("fov_deg", 60.0)))
    names, sizes = rig.names, tuple((c.width, c.height) for c in rig.cameras)
    widest = max(w for w, _ in sizes)
    factor = downsample_factor(widest, image_size)
    for name, (w, h) in zip(names, sizes):
        if w % factor or h % factor:
            raise TrainerError(f"--image-size {widest // factor}: camera {name} is {w}x{h} px, not a multiple of the "
                               f"pooling factor {factor}")
    pooled = {(w // factor, h // factor) for w, h in sizes}
    if channels not in (3, 3 * len(names)):
        raise TrainerError(f"--channels {channels}: the {rig.name} rig has {len(names)} cameras; use 3 (tiled) "
                           f"or {3 * len(names)} (stacked)")
    if channels == 3 and len({w for w, _ in pooled}) > 1:
        raise TrainerError(f"--channels 3: the {rig.name} rig's cameras have different widths ({sorted(pooled)}); "
                           "tiling needs one width")
    if channels > 3 and len(pooled) > 1:
        raise TrainerError(f"--channels {channels}: the {rig.name} rig's cameras have different sizes "
                           f"({sorted(pooled)}); stacking needs one size, use --channels 3")
    return InputSpec(kind=kind, resolution=widest, factor=factor, method=method, channels=channels, stars=stars,
                     cameras=names, sizes=sizes)


def spec_problem(spec: InputSpec, config: dict[str, Any], general: bool) -> str | None:
    """Why a network with this input cannot read a dataset (its manifest config), or None."""
    if not general:
        res = int(config["resolution"])
        if res != spec.resolution or tuple(spec.cameras) != ("top", "bottom"):
            return f"images are {res} px, the run was trained on {spec.resolution} px images"
        return None
    try:
        other = input_spec(config, spec.kind, spec.image_size, spec.method, spec.channels, spec.stars, True)
    except TrainerError as exc:
        return str(exc)
    if (other.cameras, other.camera_sizes()) != (tuple(spec.cameras), spec.camera_sizes()):
        return (f"cameras {', '.join(f'{n} {w}x{h}' for n, (w, h) in zip(other.cameras, other.camera_sizes()))}; "
                f"the run was trained on {', '.join(f'{n} {w}x{h}' for n, (w, h) in zip(spec.cameras, spec.camera_sizes()))}")
    return None


def sample_paths(spec: InputSpec, s: Sample) -> list[Path]:
    """The image files of a sample in the spec's camera order."""
    if tuple(spec.cameras) == ("top", "bottom") and s.images is None:
        return [s.top, s.bottom]
    images = s.image_paths
    return [images[c] for c in spec.cameras]


def load_input(spec: InputSpec, *paths: Path) -> torch.Tensor:
    """One network input from one image file per camera, in ``spec.cameras`` order (star lists when ``spec.stars``)."""
    if spec.stars:
        from trainer.stars import load_star_pair

        return load_star_pair(paths[0], paths[1], spec.stars)
    return load_cameras(paths, spec.kind, spec.factor, spec.method, spec.channels)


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
    ``augment='yaw90'`` the epoch and index pick its quarter turns.  Items are ``(input, target, index)``;
    with ``times`` (``--time-input``: one row of time features per sample, :mod:`trainer.timeinput`) the
    input is the pair ``(image, time features)``.
    """

    def __init__(self, samples: Sequence[Sample], spec: InputSpec, target: str, position_range: float,
                 augment: str = "none", seed: int = 0, cache: dict[int, torch.Tensor] | None = None, codec: Any = None,
                 times: torch.Tensor | None = None):
        from trainer.codec import SeedCodec

        self.samples = list(samples)
        self.spec = spec
        self.target, self.position_range = target, position_range
        self.codec = codec if codec is not None else SeedCodec(target, position_range)
        self.augment, self.seed = augment, seed
        self.cache = cache if cache is not None else {}
        self.targets = (torch.from_numpy(self.codec.encode(self.samples)) if self.samples
                        else torch.zeros(0, self.codec.outputs))
        if times is not None and len(times) != len(self.samples):
            raise ValueError(f"times: {len(times)} rows for {len(self.samples)} samples")
        self.times = times

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, j: int) -> tuple[Any, torch.Tensor, int]:
        epoch, i = divmod(int(j), len(self.samples))
        s = self.samples[i]
        x = self.cache.get(s.index)
        if x is None:
            x = load_input(self.spec, *sample_paths(self.spec, s))
        y = self.targets[i]
        if self.augment == "yaw90":
            q = quarter_turns(self.seed, epoch, s.index)
            if q:
                y = torch.from_numpy(targets.encode(np.array([s.x]), np.array([s.z]), np.array([s.yaw_deg + 90.0 * q]),
                                                    self.target, self.position_range)[0])
                x = augment_pair(x, self.spec, q)
        if self.times is not None:
            return (x, self.times[i]), y, s.index
        return x, y, s.index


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


def preload_inputs(samples: Sequence[Sample], spec: InputSpec, workers: int = 1,
                   log: Callable[[str], None] = lambda _m: None) -> dict[int, torch.Tensor]:
    """Every sample's network input, decoded and pooled once (``workers`` DataLoader processes): ``--cache``'s epochs
    read memory instead of image files."""
    import time

    from torch.utils.data import DataLoader

    t = time.perf_counter()
    ds = PairDataset(samples, spec, "yaw", 1.0, codec=_NoTargets())
    out: dict[int, torch.Tensor] = {}
    for x, _, index in DataLoader(ds, batch_size=None, num_workers=workers if len(samples) > 8 else 0):
        out[int(index)] = x
    size = sum(a.numel() * a.element_size() for a in out.values())
    log(f"cached {len(out)} inputs ({size / 2**20:.0f} MiB) in {time.perf_counter() - t:.1f} s")
    return out


class _NoTargets:
    """A codec stand-in for :func:`preload_inputs`: inputs only."""

    outputs = 1

    def encode(self, samples: Sequence[Sample]) -> np.ndarray:
        return np.zeros((len(samples), 1), dtype=np.float32)


def read_labels(data_dir: Path | str, split: str = "all", fractions: Sequence[float] = (0.7, 0.15, 0.15)):
    """The label table of a dataset folder as a pandas DataFrame (checked first; TrainerError on problems).

    Columns: index, x, z, y (1e6 km), yaw_deg, theta, top, bottom (absolute image paths) and
    split (train | val | test by the index hash under ``fractions``).  General labels (any rig,
    attitude or velocity) have qw, qx, qy, qz, then vx, vy, vz when labelled, and one image path
    column per camera instead of top, bottom.  ``split`` keeps one split.
    """
    import pandas as pd

    from starnav.columns import SPLIT_COLUMN
    from starnav.data.split import split_of

    samples = _checked_samples(data_dir)
    columns: dict[str, list[Any]] = {
        "index": [s.index for s in samples], "x": [s.x for s in samples], "z": [s.z for s in samples],
        "y": [s.y for s in samples], "yaw_deg": [s.yaw_deg for s in samples], "theta": [s.theta for s in samples],
    }
    if samples and samples[0].quat is not None:  # general labels: the quaternion, the velocity, one path per camera
        for k, key in enumerate(("qw", "qx", "qy", "qz")):
            columns[key] = [s.quat[k] for s in samples]
        if samples[0].velocity is not None:
            for k, key in enumerate(("vx", "vy", "vz")):
                columns[key] = [s.velocity[k] for s in samples]
        for cam in samples[0].image_paths:
            columns[cam] = [str(s.image_paths[cam]) for s in samples]
    else:
        columns.update(top=[str(s.top) for s in samples], bottom=[str(s.bottom) for s in samples])
    columns[SPLIT_COLUMN] = [split_of(s.index, tuple(fractions)) for s in samples]
    df = pd.DataFrame(columns)
    if split != "all":
        _check_split(split)
        df = df[df[SPLIT_COLUMN] == split].reset_index(drop=True)
    return df


def _check_split(split: str) -> None:
    if split not in ("train", "val", "test", "all"):
        raise TrainerError(f"split: unknown split {split!r}; choose train, val, test or all")


def _checked_samples(data_dir: Path | str, input_kind: str = "png") -> list[Sample]:
    from starnav.data.check import load_checked
    from starnav.errors import ConfigError, DatasetError

    try:
        return load_checked(data_dir, input_kind, log=lambda _m: None).samples
    except (DatasetError, ConfigError) as exc:
        raise TrainerError(str(exc)) from None


class StarnavDataset(Dataset):
    """A starnav dataset folder for your own training loop.

    ``StarnavDataset("data/", split="train", image_size=128)`` yields ``(image, labels)``:
    ``image`` a float32 tensor of the stored sRGB values in [0, 1], area-sum pooled to
    ``image_size`` px per camera (default: full resolution): the cameras tiled top to bottom
    (3, C x S, S) (the seed: top above bottom), or with ``channels=3 C`` stacked (3 C, S, S);
    with ``stars=K`` instead the (2, K, 4) star lists of :mod:`trainer.stars` (seed labels only).
    ``labels`` is a dict of tensors: ``index``, ``x``, ``z``, ``y`` (1e6 km), ``yaw_deg``,
    ``theta`` (NaN where the attitude is not yaw-only), for general labels also ``quat``
    (qw, qx, qy, qz, body to world) and ``velocity`` (km/s) when labelled, and ``target``
    (the trainer's encoded target: ``target`` auto, yaw, theta or rot6d, see
    :mod:`trainer.targets`).  The split is the trainer's (hash of the index, ``fractions``).
    With ``time_input=True`` (a dataset made with ``--epoch-range``) ``labels`` also has ``time``, the
    sample's (t, sin_year, cos_year) features of :mod:`trainer.timeinput` under this dataset's scaling
    (``ds.time_scaling``), what ``--time-input`` feeds the network.
    """

    def __init__(self, data_dir: Path | str, split: str = "train", image_size: int | None = None, channels: int = 3,
                 downsample: str = "sum", stars: int = 0, target: str = "auto",
                 fractions: Sequence[float] = (0.7, 0.15, 0.15), input: str = "png", time_input: bool = False):
        from starnav.data.check import load_checked
        from starnav.data.split import parse_fractions, split_of
        from starnav.errors import ConfigError, DatasetError
        from trainer.codec import codec_for

        _check_split(split)
        if target not in targets.ALL_TARGETS:
            raise TrainerError(f"target: unknown target {target!r}; choose {', '.join(targets.ALL_TARGETS)}")
        try:
            check = load_checked(data_dir, input, log=lambda _m: None)
            fr = parse_fractions(fractions)
        except (DatasetError, ConfigError) as exc:
            raise TrainerError(str(exc)) from None
        self.config = check.config
        self.position_range = float(check.config["position_range"])
        self.codec = codec_for(target, check.config, check.samples, str(data_dir))
        if self.codec.full and stars:
            raise TrainerError("stars: star lists are made for the seed's two cameras; this dataset has general labels")
        self.spec = input_spec(check.config, input, image_size, downsample, channels, int(stars), self.codec.full)
        self.samples = [s for s in check.samples if split == "all" or split_of(s.index, fr) == split]
        self.target = self.codec.target
        self._targets = PairDataset(self.samples, self.spec, self.target, self.position_range, codec=self.codec).targets
        self.time_scaling = None
        self._times = None
        if time_input:
            from trainer.timeinput import sample_times, scaling_for

            self.time_scaling = scaling_for(check.config, check.samples, str(data_dir))
            self._times = sample_times(self.time_scaling, self.samples, str(data_dir))

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        s = self.samples[i]
        labels = {"index": torch.tensor(s.index), "x": torch.tensor(s.x), "z": torch.tensor(s.z), "y": torch.tensor(s.y),
                  "yaw_deg": torch.tensor(s.yaw_deg), "theta": torch.tensor(s.theta), "target": self._targets[i]}
        if s.quat is not None:
            labels["quat"] = torch.tensor(s.quat, dtype=torch.float64)
        if s.velocity is not None:
            labels["velocity"] = torch.tensor(s.velocity, dtype=torch.float64)
        if self._times is not None:
            labels["time"] = self._times[i]
        return load_input(self.spec, *sample_paths(self.spec, s)), labels

    def decode(self, outputs: torch.Tensor | np.ndarray) -> dict[str, np.ndarray]:
        """Network outputs -> the pose, the inverse of the ``target`` label: x, z (1e6 km) and yaw_deg, or for
        rot6d x, z, y, rot (N, 3, 3), quat (N, 4) and v (N, 3, km/s) when labelled."""
        out = outputs.detach().cpu().numpy() if isinstance(outputs, torch.Tensor) else np.asarray(outputs)
        return self.codec.decode(out)


__all__ = ["AUGMENTS", "EpochSampler", "InputSpec", "PairDataset", "StarnavDataset", "augment_pair", "detect_all",
           "load_input", "preload_inputs", "read_image", "read_labels", "downsample"]
