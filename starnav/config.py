"""Generation settings: every default, every preset and every validity check, in one place.

Pure python/numpy: imported by Blender's bundled Python too.
"""

from __future__ import annotations

import dataclasses
import math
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


class ConfigError(ValueError):
    """A user-facing configuration mistake; its message is one line naming the option."""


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
    # uniform in 2025..2035, orbital velocity with aberration, and the ecliptic4 rig (cameras along the ecliptic).
    "solar": Preset(frame="ecliptic", distance_model="catalogue", sampler="uniform", aberration=True, rig="ecliptic4",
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
    # The sensor model (starnav/sensor.py): left out of identity() at these defaults, so ideal datasets keep theirs.
    SENSOR_DEFAULTS = {"sensor": "ideal", "randomize": None, "raw": False}
    # Fields added with the general probe: left out of identity() at their defaults, so the
    # seed's and the default preset's manifests (and older datasets) keep their identity.
    PROBE_DEFAULTS = {"rig": "seed", "attitude": "yaw", "velocity": "none", "y_range": 0.0, "aberration": False}
    # The solar system (starnav/bodies.py): left out of identity() at these defaults too.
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
    def has_epoch(self) -> bool:
        """Whether every sample has a time (--epoch or --epoch-range): labels gain epoch_tdb."""
        return self.epoch is not None or self.epoch_range is not None

    def to_dict(self) -> dict[str, Any]:
        """All fields as a JSON-ready dict."""
        return dataclasses.asdict(self)


def resolve(overrides: dict[str, Any]) -> GenConfig:
    """Build a validated config: explicit overrides beat the preset, the preset beats the defaults.

    ``overrides`` maps field names to values; ``None`` values are ignored.
    """
    given = {k: v for k, v in overrides.items() if v is not None}
    unknown = set(given) - {f.name for f in dataclasses.fields(GenConfig)}
    if unknown:
        raise ConfigError(f"unknown option(s): {', '.join(sorted(unknown))}")
    preset_name = given.get("preset", "default")
    if preset_name not in PRESET_VALUES:
        raise ConfigError(f"--preset: unknown preset {preset_name!r}; choose from {', '.join(PRESETS)}")
    values = dataclasses.asdict(PRESET_VALUES[preset_name])
    values.update(given)
    if given.get("epoch") is not None and given.get("epoch_range") is None:
        values["epoch_range"] = None  # an explicit --epoch replaces a preset's epoch range
    config = GenConfig(**values)
    validate(config)
    return config


def validate(c: GenConfig) -> None:
    """Raise ConfigError naming the first impossible option."""
    if not isinstance(c.n, int) or c.n <= 0:
        raise ConfigError(f"--n must be a positive integer, got {c.n}")
    if not isinstance(c.offset, int) or c.offset < 0:
        raise ConfigError(f"--offset must be >= 0, got {c.offset}")
    if c.engine not in ENGINES:
        raise ConfigError(f"--engine: unknown engine {c.engine!r}; choose from {', '.join(ENGINES)}")
    if c.frame not in ("ecliptic", "equatorial"):
        raise ConfigError(f"--frame: unknown frame {c.frame!r}; choose ecliptic or equatorial")
    if c.distance_model not in DISTANCE_MODELS:
        raise ConfigError(f"unknown distance model {c.distance_model!r}")
    if c.sampler not in SAMPLERS:
        raise ConfigError(f"unknown sampler {c.sampler!r}")
    if not isinstance(c.resolution, int) or c.resolution < 16:
        raise ConfigError(f"--resolution must be an integer >= 16 px, got {c.resolution}")
    if not (math.isfinite(c.fov_deg) and 0.0 < c.fov_deg < 180.0):
        raise ConfigError(f"--fov must be in (0, 180) degrees, got {c.fov_deg}")
    if not (math.isfinite(c.radius) and c.radius > 0):
        raise ConfigError(f"--radius must be a positive number of 1e6 km, got {c.radius}")
    if not (math.isfinite(c.position_range) and c.position_range > 0):
        raise ConfigError(f"--position-range must be positive, got {c.position_range}")
    if c.distance_model == "sphere" and c.radius <= 1.5 * c.position_range:
        raise ConfigError(
            f"--radius {c.radius} must exceed the probe's reach ({1.5 * c.position_range:g}): the probe would leave the star sphere"
        )
    if not math.isfinite(c.mag_limit):
        raise ConfigError(f"--mag-limit must be a number, got {c.mag_limit}")
    if not (math.isfinite(c.psf_sigma) and 0.05 <= c.psf_sigma <= 10.0):
        raise ConfigError(f"--psf-sigma must be in [0.05, 10] px, got {c.psf_sigma}")
    if not math.isfinite(c.zero_point_mag):
        raise ConfigError(f"--zero-point-mag must be a number, got {c.zero_point_mag}")
    if not isinstance(c.samples, int) or c.samples <= 0:
        raise ConfigError(f"--samples must be a positive integer, got {c.samples}")
    if c.device not in DEVICES:
        raise ConfigError(f"--device: unknown device {c.device!r}; choose cpu or gpu")
    if not isinstance(c.workers, int) or c.workers < 1:
        raise ConfigError(f"--workers must be a positive integer, got {c.workers}")
    if c.workers > 1 and c.engine != "reference":
        raise ConfigError(f"--workers {c.workers}: Blender engines render in one process; run several shards instead")
    if c.sensor != "ideal" or c.randomize is not None or c.raw:
        from starnav.sensor_render import check_config  # --sensor, --randomize, --raw

        check_config(c)
    if not isinstance(c.seed, int) or c.seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {c.seed}")
    _validate_probe(c)


def _validate_probe(c: GenConfig) -> None:
    """The general probe's options: rig, attitude, velocity, y range."""
    from starnav.poses import parse_cone, parse_speed
    from starnav.rigs import load_rig

    if c.attitude not in ("yaw", "uniform"):
        try:
            parse_cone(c.attitude)
        except ValueError as exc:
            raise ConfigError(f"--attitude: {exc} (choose yaw, uniform or cone:RA,DEC,DEG)") from None
    if c.velocity not in ("none", "orbital"):
        try:
            parse_speed(c.velocity)
        except ValueError as exc:
            raise ConfigError(f"--velocity: {exc} (choose none, orbital or uniform:KMS)") from None
    if not (math.isfinite(c.y_range) and c.y_range >= 0):
        raise ConfigError(f"--y-range must be a non-negative number of 1e6 km, got {c.y_range}")
    if c.y_range and c.sampler != "uniform":
        raise ConfigError("--y-range applies to the uniform sampler (the seed preset draws its own thin slab)")
    if c.distance_model == "sphere" and c.radius <= 1.5 * max(c.position_range, c.y_range):
        raise ConfigError(f"--radius {c.radius} must exceed the probe's reach: the probe would leave the star sphere")
    if c.aberration and c.velocity == "none" and c.preset not in ("physical", "solar"):
        raise ConfigError("--aberration needs a velocity (--velocity orbital or uniform:KMS)")
    load_rig(c.rig, c.resolution, c.fov_deg)  # raises ConfigError naming the rig file and field
    if c.bodies != "none" or c.epoch is not None or c.epoch_range is not None:
        from starnav.bodies import check_config as check_bodies  # --bodies, --epoch, --epoch-range

        check_bodies(c)
    if (c.sensor != "ideal" or c.randomize is not None or c.raw) and c.rig != "seed" and c.engine != "reference":
        raise ConfigError(f"--sensor {c.sensor}: the sensor model takes --rig {c.rig} with --engine reference only for now "
                          f"(the Blender engines' sensor path is wired for the seed rig)")
