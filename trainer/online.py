"""On-the-fly training data: fresh samples from the reference renderer inside the DataLoader workers.

``--online CONFIG`` is a generator command line (``"--preset seed --resolution 256"``) or a
dataset's shard JSON (``data/shards/0000000.json``).  Item ``j`` of epoch ``e`` = ``j // n`` is
the pose of global index ``ONLINE_BASE + (seed * 1_000_003 + e) * n + j % n`` of that
configuration (:func:`starnav.probe.poses.sample_pose`), so every (seed, epoch, index) always gives
the same sample and no online index collides with a dataset folder's (indices < ONLINE_BASE).
A sample is rendered in memory, encoded to the very 8-bit (or 16-bit) sRGB pixels its PNG
would hold, then turned into the network input exactly as a file would be (pooled images, or
star lists detected by :func:`starnav.solve.detect.detect_stars`).  Validation and test stay fixed:
a folder rendered once.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from trainer import targets
from trainer.data import InputSpec, augment_pair, quarter_turns
from trainer.errors import TrainerError
from trainer.images import downsample, stack_pair

ONLINE_BASE = 10**9
"""Online sample indices start here; dataset folders must stay below it."""
RUN_ONLY = ("engine", "samples", "device")
"""Configuration keys that do not change the reference renderer's samples."""


def parse_online(spec: str) -> Any:
    """A GenConfig from a generator command line or a shard JSON; TrainerError otherwise.

    The engine is always the reference renderer (a Cycles dataset's JSON gives the same
    geometry and photometry).
    """
    from starnav.config import GenConfig
    from starnav.errors import ConfigError
    from starnav.options import UsageError, parse_config, resolve

    path = Path(spec)
    try:
        if spec.endswith(".json") or path.is_file():
            if not path.is_file():
                raise TrainerError(f"--online: {path}: no such shard JSON")
            try:
                config = json.loads(path.read_text(encoding="utf-8"))["config"]
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise TrainerError(f"--online: {path}: not a shard JSON with a 'config' ({type(exc).__name__})") from None
            fields = set(GenConfig.__dataclass_fields__)
            unknown = set(config) - fields
            if unknown:
                raise TrainerError(f"--online: {path}: unknown configuration keys {', '.join(sorted(unknown))}")
            return resolve({**config, "engine": "reference"})
        argv = shlex.split(spec)
        if "--engine" in argv:
            raise TrainerError("--online: renders with the reference engine; drop --engine from the generator command line")
        config = parse_config(argv)
    except (ConfigError, UsageError) as exc:
        raise TrainerError(f"--online: {exc}") from None
    except ValueError as exc:
        raise TrainerError(f"--online: {spec!r}: {exc}") from None
    if config is None:
        raise TrainerError("--online: the command line selects a shard past --total")
    return config


def identity(config: Any) -> dict[str, Any]:
    """The configuration that decides an online sample (the dataset identity less engine options)."""
    return {k: v for k, v in config.identity().items() if k not in RUN_ONLY}


def check_compatible(config: Any, folder_config: dict[str, Any], data_dir: str) -> None:
    """TrainerError when online samples would differ from the folder's in anything but the engine."""
    from starnav.data.layout import config_differences

    diffs = config_differences(identity(config), {k: v for k, v in folder_config.items() if k not in RUN_ONLY})
    if diffs:
        raise TrainerError(f"--online: the configuration differs from {data_dir}'s ({'; '.join(diffs[:3])}); "
                           "pass that dataset's shard JSON as --online")


class OnlineDataset(Dataset):
    """``n`` fresh reference-renderer samples per epoch (see the module docstring); item j -> (input, target, index)."""

    def __init__(self, config: Any, n: int, spec: InputSpec, target: str, seed: int = 0, augment: str = "none"):
        if n < 1:
            raise TrainerError(f"--online-samples must be >= 1, got {n}")
        self.config, self.n, self.spec, self.target, self.seed, self.augment = config, n, spec, target, seed, augment
        self.position_range = float(config.position_range)
        self._renderer: Any = None

    def renderer(self) -> Any:
        """The process's reference renderer (built on first use; forked workers inherit a built one)."""
        if self._renderer is None:
            from starnav.render.reference import ReferenceRenderer
            from starnav.sky.stars import load_sky

            self._renderer = ReferenceRenderer(self.config, load_sky(self.config))
        return self._renderer

    def __len__(self) -> int:
        return self.n

    def global_index(self, j: int) -> int:
        """The pose index of item j (j // n is the epoch)."""
        epoch, i = divmod(int(j), self.n)
        return ONLINE_BASE + (self.seed * 1_000_003 + epoch) * self.n + i

    def pixels(self, pose: Any) -> tuple[np.ndarray, np.ndarray]:
        """The two cameras' PNG pixels (H, W, 3) of a pose, as the files would hold them."""
        r = self.renderer()
        return r.encode(r.render_planes(pose, "top")), r.encode(r.render_planes(pose, "bottom"))

    def input_of(self, top: np.ndarray, bottom: np.ndarray) -> torch.Tensor:
        """Network input from the two cameras' PNG pixels (the same as :func:`trainer.data.load_input` of the files)."""
        sp = self.spec
        if sp.stars:
            from trainer.stars import pair_tables

            return pair_tables(top, bottom, sp.stars)
        scale = 65535.0 if top.dtype == np.uint16 else 255.0
        t, b = (downsample(torch.from_numpy(np.ascontiguousarray(p.transpose(2, 0, 1))).float() / scale, sp.factor, sp.method)
                for p in (top, bottom))
        return stack_pair(t, b, sp.channels)

    def __getitem__(self, j: int) -> tuple[torch.Tensor, torch.Tensor, int]:
        from starnav.probe.poses import sample_pose

        c = self.config
        g = self.global_index(j)
        pose = sample_pose(c.seed, g, c.sampler, c.position_range)
        x = self.input_of(*self.pixels(pose))
        yaw = pose.yaw_deg
        if self.augment == "yaw90":
            q = quarter_turns(self.seed, int(j) // self.n, g)
            x, yaw = augment_pair(x, self.spec, q), yaw + 90.0 * q
        y = torch.from_numpy(targets.encode(np.array([pose.x]), np.array([pose.z]), np.array([yaw]), self.target,
                                            self.position_range)[0])
        return x, y, g


def render_heldout(config: Any, out: Path, n: int, log: Any = print) -> Path:
    """Render the fixed held-out folder (indices 0..n-1) once; rerunning finds it finished."""
    import dataclasses

    from starnav.generate import run

    if n < 20:
        raise TrainerError(f"--heldout must be >= 20 pairs (validation and test come from it), got {n}")
    cfg = dataclasses.replace(config, n=n, offset=0, out=str(out), quiet=True, workers=1)
    run(cfg, log=lambda _m: None)
    log(f"held-out set: {n} pairs in {out} (validation and test by the index hash; its train part is trained on too)")
    return out
