"""Generation settings as data: every default and every preset, in one place (the checks are in :mod:`starnav.options`).

Pure python/numpy: imported by Blender's bundled Python too.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

ENGINES = ("reference", "cycles", "eevee")
PRESETS = ("default", "seed", "physical", "solar")
DISTANCE_MODELS = ("sphere", "catalogue")
SAMPLERS = ("uniform", "seed")
DEVICES = ("cpu", "gpu")

DEFAULT_OUT = "data"
SEED_RADIUS = 1000.0
"""The seed code's star sphere radius in 1e6 km (1e9 km)."""
SEED_FOV_DEG = 60.0
"""The seed code's camera field of view in degrees."""
ZERO_POINT_MAG = 3.0
"""Exposure: a star of this magnitude deposits a total linear signal of 1.0 (summed over its pixels)."""


def uses_seed_geometry(rig: str, yaw_only: bool) -> bool:
    """The seed rig under a yaw-only attitude: star positions go through the seed's square-camera projection
    (:func:`starnav.geometry.frames.project`), the one geometry of the paper's setup."""
    return rig == "seed" and yaw_only


@dataclass(frozen=True)
class Preset:
    """Values a preset fixes unless the user overrides them."""

    frame: str
    distance_model: str
    sampler: str
    radius: float = SEED_RADIUS
    fov_deg: float = SEED_FOV_DEG
    aberration: bool = False
    rig: str = "seed"
    velocity: str = "none"
    bodies: str = "none"
    epoch_range: str | None = None


PRESET_VALUES: dict[str, Preset] = {
    # Ecliptic frame, all stars on one sphere of radius 1000 units (1e9 km), x, z uniform.
    "default": Preset(frame="ecliptic", distance_model="sphere", sampler="uniform"),
    # The seed code: equatorial frame, sphere shell positions, integer yaw 0..179.
    "seed": Preset(frame="equatorial", distance_model="sphere", sampler="seed"),
    # The real sky: each star at its Hipparcos distance; stellar aberration on (with --velocity).
    "physical": Preset(frame="ecliptic", distance_model="catalogue", sampler="uniform", aberration=True),
    # The real sky with the solar system: Hipparcos distances, Sun, Moon and planets from DE421 at epochs
    # uniform in 2025..2035, orbital velocity with aberration, and the ecliptic6 rig (six 60 deg cameras around the
    # ecliptic band, where the planets are: issue 29; ecliptic4 saw 1.6 bodies per pose, ecliptic6 sees 4.9).
    "solar": Preset(frame="ecliptic", distance_model="catalogue", sampler="uniform", aberration=True, rig="ecliptic6",
                    velocity="orbital", bodies="all", epoch_range="2025-01-01/2035-01-01"),
}


@dataclass(frozen=True)
class GenConfig:
    """Everything that decides a dataset's images and labels, plus per-run options.

    ``identity()`` is the part that must agree between shards of one dataset.
    """

    n: int = 8
    offset: int = 0
    out: str = DEFAULT_OUT
    engine: str = "reference"
    preset: str = "default"
    seed: int = 0
    resolution: int = 512
    fov_deg: float = SEED_FOV_DEG
    radius: float = SEED_RADIUS
    frame: str = "ecliptic"
    distance_model: str = "sphere"
    sampler: str = "uniform"
    position_range: float = 100.0
    mag_limit: float = 6.5
    catalog: str | None = None
    psf_sigma: float = 0.8
    zero_point_mag: float = ZERO_POINT_MAG
    samples: int = 16
    device: str = "cpu"
    png16: bool = False
    exr: bool = False
    sensor: str = "ideal"
    randomize: str | None = None
    raw: bool = False
    quiet: bool = False
    workers: int = 1
    rig: str = "seed"
    attitude: str = "yaw"
    velocity: str = "none"
    y_range: float = 0.0
    aberration: bool = False
    bodies: str = "none"
    epoch: str | None = None
    epoch_range: str | None = None
    sun_exclusion_deg: float = 45.0
    extra: dict[str, Any] = field(default_factory=dict)

    # Fields that change only how a run goes, not what it produces.
    RUN_ONLY = ("n", "offset", "out", "quiet", "device", "workers", "extra")
    # The sensor model (starnav/sensor/model.py): left out of identity() at these defaults, so ideal datasets keep theirs.
    SENSOR_DEFAULTS = {"sensor": "ideal", "randomize": None, "raw": False}
    # Fields added with the general probe: left out of identity() at their defaults, so the
    # seed's and the default preset's manifests (and older datasets) keep their identity.
    PROBE_DEFAULTS = {"rig": "seed", "attitude": "yaw", "velocity": "none", "y_range": 0.0, "aberration": False}
    # The solar system (starnav/sky/bodies.py): left out of identity() at these defaults too.
    BODY_DEFAULTS = {"bodies": "none", "epoch": None, "epoch_range": None, "sun_exclusion_deg": 45.0}

    def identity(self) -> dict[str, Any]:
        """The configuration that every shard of one dataset must share."""
        return {k: v for k, v in dataclasses.asdict(self).items()
                if k not in self.RUN_ONLY and not (k in self.PROBE_DEFAULTS and v == self.PROBE_DEFAULTS[k])
                and not (k in self.SENSOR_DEFAULTS and v == self.SENSOR_DEFAULTS[k])
                and not (k in self.BODY_DEFAULTS and v == self.BODY_DEFAULTS[k])}

    @property
    def general_labels(self) -> bool:
        """Whether the labels take the general form (quaternion, velocity, a column per camera) instead of the seed's."""
        return (self.rig != "seed" or self.attitude != "yaw" or self.velocity != "none" or self.bodies != "none"
                or self.has_epoch)

    @property
    def seed_geometry(self) -> bool:
        """Whether this configuration renders and solves through the seed's geometry (:func:`uses_seed_geometry`)."""
        return uses_seed_geometry(self.rig, self.attitude == "yaw")

    @property
    def has_epoch(self) -> bool:
        """Whether every sample has a time (--epoch or --epoch-range): labels gain epoch_tdb."""
        return self.epoch is not None or self.epoch_range is not None

    def to_dict(self) -> dict[str, Any]:
        """All fields as a JSON-ready dict."""
        return dataclasses.asdict(self)


