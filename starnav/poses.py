"""Probe poses drawn from an RNG keyed by (dataset seed, global index).

Any split of indices into shards therefore yields the same samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from starnav.frames import label_to_world

POSE_STREAM = 0x5354524E  # "STRN": keeps pose draws apart from any other use of the seed


@dataclass(frozen=True)
class Pose:
    """One sample's label: position (x, z, y) in 1e6 km (seed's Y-up naming) and yaw in degrees."""

    index: int
    x: float
    z: float
    y: float
    yaw_deg: float

    @property
    def theta(self) -> float:
        """The seed's rotation label: quaternion component sin(yaw / 2)."""
        return math.sin(math.radians(self.yaw_deg) / 2.0)

    @property
    def position(self) -> np.ndarray:
        """World position (X, Y, Z) in 1e6 km."""
        return label_to_world(self.x, self.z, self.y)


def rng_for(seed: int, index: int) -> np.random.Generator:
    """The generator that draws sample ``index`` of the dataset with ``seed``."""
    return np.random.default_rng([POSE_STREAM, int(seed), int(index)])


def sample_pose(seed: int, index: int, sampler: str = "uniform", position_range: float = 100.0) -> Pose:
    """Draw the pose of sample ``index``.

    ``uniform``: x, z uniform in [-R, R], y = 0, yaw uniform in [0, 360).
    ``seed``: the seed code's Unity sampling: a random unit vector times U(0.1, R)
    gives x and z, then y = U(-0.1, 0.1); yaw is an integer degree in 0..179.
    """
    rng = rng_for(seed, index)
    if sampler == "uniform":
        x, z = rng.uniform(-position_range, position_range, size=2)
        return Pose(index=index, x=float(x), z=float(z), y=0.0, yaw_deg=float(rng.uniform(0.0, 360.0)))
    if sampler == "seed":
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        r = rng.uniform(0.1, position_range)
        x, z = v[0] * r, v[2] * r
        y = rng.uniform(-0.1, 0.1)
        yaw = int(rng.integers(0, 180))
        return Pose(index=index, x=float(x), z=float(z), y=float(y), yaw_deg=float(yaw))
    raise ValueError(f"unknown sampler {sampler!r}")


def position_bounds(sampler: str, position_range: float) -> dict[str, tuple[float, float]]:
    """The range each label column can take under a sampler (for data checks)."""
    if sampler == "uniform":
        return {"x": (-position_range, position_range), "z": (-position_range, position_range), "y": (0.0, 0.0), "yaw_deg": (0.0, 360.0)}
    if sampler == "seed":
        return {"x": (-position_range, position_range), "z": (-position_range, position_range), "y": (-0.1, 0.1), "yaw_deg": (0.0, 179.0)}
    raise ValueError(f"unknown sampler {sampler!r}")
