"""Options: argv to a validated generation config, every check in one place.

Pure python/numpy: Blender's bundled Python runs it too.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
from typing import Any, Sequence

from starnav.config import DEVICES, DISTANCE_MODELS, ENGINES, PRESET_VALUES, PRESETS, SAMPLERS, SEED_FOV_DEG, SEED_RADIUS, GenConfig
from starnav.errors import ConfigError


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
    if not str(c.out).strip():
        raise ConfigError("--out is empty: name the dataset folder (e.g. --out data; --out . for this folder)")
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
        check_sensor(c)
    if not isinstance(c.seed, int) or c.seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {c.seed}")
    _validate_probe(c)


def _validate_probe(c: GenConfig) -> None:
    """The general probe's options: rig, attitude, velocity, y range."""
    from starnav.geometry.rigs import load_rig
    from starnav.probe.poses import parse_cone, parse_speed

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
        check_bodies(c)
    if (c.sensor != "ideal" or c.randomize is not None or c.raw) and c.rig != "seed" and c.engine != "reference":
        raise ConfigError(f"--sensor {c.sensor}: the sensor model takes --rig {c.rig} with --engine reference only for now "
                          f"(the Blender engines' sensor path is wired for the seed rig)")


IMAGE_BYTES_PER_PIXEL = {"reference": 6, "cycles": 96, "eevee": 192}
"""Peak memory of rendering a pair, in bytes per pixel of its largest camera, by engine (measured peaks, rounded up:
``docs/guides/generate.md``); ``--png16`` adds :data:`PNG16_BYTES_PER_PIXEL`, ``--exr`` :data:`EXR_BYTES_PER_PIXEL`, the
sensor model :data:`SENSOR_BYTES_PER_PIXEL`, and each ``--workers`` process its own image."""
PNG16_BYTES_PER_PIXEL, EXR_BYTES_PER_PIXEL, SENSOR_BYTES_PER_PIXEL = 4, 56, 160
PROCESS_BYTES = {"reference": 512 << 20, "cycles": 1 << 30, "eevee": 1 << 30}
"""What a run holds besides its images (the interpreter, the catalogue, compiled kernels, Blender)."""


def check_image_memory(c: GenConfig, rig: Any) -> None:
    """ConfigError (one line, naming --resolution or the rig file's camera) when the largest image cannot fit in memory.

    The need is :data:`IMAGE_BYTES_PER_PIXEL` (and the extras) times the largest camera's pixels, per worker, plus
    :data:`PROCESS_BYTES`; the room is :func:`starnav.machine.available_memory`.  The generator checks it before it
    writes anything (:func:`starnav.generate.run`); reading a dataset's configuration (``solve``, ``observe``) does not.
    """
    from starnav.machine import available_memory

    room = available_memory()
    if room is None:
        return
    sensor = c.sensor != "ideal" or c.randomize is not None or c.raw
    per_px = (IMAGE_BYTES_PER_PIXEL.get(c.engine, max(IMAGE_BYTES_PER_PIXEL.values())) + PNG16_BYTES_PER_PIXEL * c.png16
              + EXR_BYTES_PER_PIXEL * c.exr + SENSOR_BYTES_PER_PIXEL * sensor) * c.workers
    camera = max(rig.cameras, key=lambda cam: cam.width * cam.height)
    fixed = PROCESS_BYTES.get(c.engine, max(PROCESS_BYTES.values()))
    need = fixed + per_px * camera.width * camera.height
    available, what = room
    if need <= available:
        return
    side = int(math.sqrt(max(available - fixed, 0) / per_px))
    from starnav.geometry.rigs import BUILTIN_RIGS

    where = f"--resolution {c.resolution}" if c.rig in BUILTIN_RIGS else (
        f"--rig {c.rig}: camera {camera.name!r}")
    raise ConfigError(f"{where}: a {camera.width} x {camera.height} px image needs about {_gib(need)} to render "
                      f"({per_px} bytes a pixel for --engine {c.engine}{' with the sensor' if sensor else ''}"
                      f"{' and --exr' if c.exr else ''}), but {what} leaves {_gib(available)}: "
                      f"at most about {side} x {side} px fit")


def _gib(n: float) -> str:
    return f"{n / (1 << 30):.3g} GiB"


USAGE_ERROR = 2


class UsageError(Exception):
    """An argument the parser rejected; one line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line instead of usage + message
        raise UsageError(message)


def build_parser(prog: str = "starnav gen", default_engine: str = "reference") -> argparse.ArgumentParser:
    """The generator's argument parser; defaults of None mean 'the preset decides'."""
    d = GenConfig()
    p = _Parser(prog=prog, description="Render image pairs of the star sky seen by a two-camera probe, with labels.")
    p.add_argument("--engine", choices=ENGINES, default=default_engine, help=f"renderer (default {default_engine})")
    p.add_argument("--n", type=int, default=None, help=f"number of samples in this shard (default {d.n})")
    p.add_argument("--offset", type=int, default=None, help="global index of the shard's first sample (default 0)")
    p.add_argument("--shard-index", type=int, default=None, help="shard number I: offset = I x shard size")
    p.add_argument("--shard-index-from-env", metavar="VAR", default=None,
                   help="read I from an environment variable (JOB_COMPLETION_INDEX, SLURM_ARRAY_TASK_ID, AWS_BATCH_JOB_ARRAY_INDEX, ...)")
    p.add_argument("--shard-size", type=int, default=None, help="samples per shard S (default: --n)")
    p.add_argument("--total", type=int, default=None, help="dataset size: the last shard stops at this many samples")
    p.add_argument("--out", default=d.out, help=f"dataset folder (default {d.out}/)")
    p.add_argument("--seed", type=int, default=d.seed, help="dataset seed: poses depend on (seed, index) only")
    p.add_argument("--preset", choices=PRESETS, default=d.preset,
                   help="default: ecliptic, radius-1000 sphere; seed: the paper's code; physical: Hipparcos distances")
    p.add_argument("--resolution", type=int, default=d.resolution, help=f"image width = height in px (default {d.resolution})")
    p.add_argument("--fov", dest="fov_deg", type=float, default=None, help=f"full field of view in degrees (default {SEED_FOV_DEG:g})")
    p.add_argument("--radius", type=float, default=None, help=f"star sphere radius in 1e6 km (default {SEED_RADIUS:g}; sphere presets)")
    p.add_argument("--frame", choices=("ecliptic", "equatorial"), default=None, help="world frame (default from preset)")
    p.add_argument("--position-range", type=float, default=d.position_range, help="x, z drawn within +-R (1e6 km)")
    p.add_argument("--mag-limit", type=float, default=d.mag_limit, help=f"faintest magnitude rendered (default {d.mag_limit})")
    p.add_argument("--catalog", default=None, help="star catalogue file (default: bundled Hipparcos 2 table)")
    p.add_argument("--psf-sigma", type=float, default=d.psf_sigma, help=f"reference PSF sigma in px (default {d.psf_sigma})")
    p.add_argument("--zero-point-mag", type=float, default=d.zero_point_mag,
                   help=f"magnitude whose total signal is 1.0 (default {d.zero_point_mag})")
    p.add_argument("--samples", type=int, default=d.samples, help=f"Blender render samples per pixel (default {d.samples})")
    p.add_argument("--device", choices=DEVICES, default=d.device, help="Blender Cycles device (default cpu)")
    p.add_argument("--png16", action="store_true", help="write 16-bit PNGs instead of 8-bit")
    p.add_argument("--exr", action="store_true", help="also write linear float OpenEXR images")
    p.add_argument("--sensor", default="ideal",
                   help="ideal (default: the renderer's noiseless images), a built-in sensor (--sensor list) or a sensor .toml file")
    p.add_argument("--randomize", default=None, help="TOML file of per-parameter sensor distributions, drawn per sample")
    p.add_argument("--raw", action="store_true", help="write the sensor's ADU as uint16 grey PNGs (and EXRs) instead of developed images")
    p.add_argument("--workers", type=int, default=d.workers, help="processes rendering in parallel (reference engine only)")
    p.add_argument("--rig", default=None, help="camera rig: seed (default), tracker3, ecliptic4, ecliptic6 or a rig .toml file")
    p.add_argument("--attitude", default=d.attitude, help="yaw (default), uniform (on SO(3)) or cone:RA,DEC,DEG")
    p.add_argument("--velocity", default=None, help="none (default), orbital or uniform:KMS (km/s)")
    p.add_argument("--y-range", type=float, default=d.y_range, help="y drawn within +-Y (1e6 km; uniform sampler)")
    p.add_argument("--aberration", action=argparse.BooleanOptionalAction, default=None,
                   help="stellar aberration from the probe's velocity (default: on for the physical preset)")
    p.add_argument("--bodies", choices=("none", "planets", "all"), default=None,
                   help="solar-system bodies from JPL DE421: none (default), planets (Mercury..Neptune) or all (+ Sun, Moon)")
    p.add_argument("--epoch", default=None, help="every sample's time, ISO 8601 TDB (e.g. 2030-06-01T12:00)")
    p.add_argument("--epoch-range", nargs=2, metavar=("START", "END"), default=None, action=_JoinRange,
                   help="sample times uniform between two ISO 8601 TDB dates")
    p.add_argument("--sun-exclusion", dest="sun_exclusion_deg", type=float, default=None,
                   help=f"flag a camera whose boresight is within DEG of the Sun's limb (default {d.sun_exclusion_deg:g})")
    p.add_argument("--quiet", action="store_true", help="print only the summary line")
    return p


class _JoinRange(argparse.Action):
    """Store --epoch-range START END as the ISO 8601 interval 'START/END'."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:  # noqa: D102
        setattr(namespace, self.dest, "/".join(str(v) for v in values))


SHARD_OPTIONS = ("shard_index", "shard_index_from_env", "shard_size", "total")


def shard_range(args: dict[str, Any], environ: dict[str, str]) -> tuple[int | None, int | None]:
    """(n, offset) from --n/--offset or from --shard-index[-from-env]/--shard-size/--total.

    Returns (None, offset) for a shard that lies wholly past --total.  Raises ConfigError.
    """
    index, var, size, total = (args.pop(k) for k in SHARD_OPTIONS)
    if var is not None:
        if index is not None:
            raise ConfigError("give --shard-index or --shard-index-from-env, not both")
        raw = environ.get(var)
        if raw is None:
            raise ConfigError(f"--shard-index-from-env: environment variable {var} is not set")
        try:
            index = int(raw)
        except ValueError:
            raise ConfigError(f"--shard-index-from-env: {var}={raw!r} is not an integer") from None
    n, offset = args["n"], args["offset"]
    if index is None:
        if size is not None or total is not None:
            raise ConfigError("--shard-size and --total need --shard-index or --shard-index-from-env")
        return n, offset
    if offset is not None:
        raise ConfigError("--offset cannot be combined with --shard-index (offset = index x shard size)")
    if index < 0:
        raise ConfigError(f"--shard-index must be >= 0, got {index}")
    size = size if size is not None else n if n is not None else GenConfig.n
    if size <= 0:
        raise ConfigError(f"--shard-size must be positive, got {size}")
    if n is not None and n != size:
        raise ConfigError(f"--n {n} disagrees with --shard-size {size}; give one of them")
    offset = index * size
    if total is not None:
        if total <= 0:
            raise ConfigError(f"--total must be positive, got {total}")
        if offset >= total:
            return None, offset
        size = min(size, total - offset)
    return size, offset


def parse_config(
    argv: Sequence[str], prog: str = "starnav gen", default_engine: str = "reference", environ: dict[str, str] | None = None
) -> GenConfig | None:
    """Parse and validate a generator command line; None for a shard past --total.  Raises UsageError/ConfigError."""
    args = vars(build_parser(prog, default_engine).parse_args(list(argv)))
    past_total = any(args.get(k) is not None for k in ("shard_index", "shard_index_from_env")) and args.get("total") is not None
    n, offset = shard_range(args, dict(os.environ if environ is None else environ))
    if n is None and past_total:
        return None
    args.update(n=n, offset=offset)
    return resolve(args)


def check_bodies(config: Any) -> None:
    """ConfigError (one line) for impossible --bodies, --epoch, --epoch-range or --sun-exclusion values."""
    from starnav.sky.bodies import BODY_SETS, epoch_bounds
    from starnav.sky.ephemeris import load_ephemeris

    if config.bodies not in BODY_SETS:
        raise ConfigError(f"--bodies: unknown value {config.bodies!r}; choose none, planets or all")
    if config.epoch is not None and config.epoch_range is not None:
        raise ConfigError("give --epoch or --epoch-range, not both")
    if not (math.isfinite(config.sun_exclusion_deg) and 0.0 <= config.sun_exclusion_deg <= 180.0):
        raise ConfigError(f"--sun-exclusion must be in [0, 180] degrees, got {config.sun_exclusion_deg}")
    bounds = epoch_bounds(config)
    if bounds is None:
        raise ConfigError(f"--bodies {config.bodies}: the bodies need a time: give --epoch ISO8601 or --epoch-range START END")
    if bounds[1] < bounds[0]:
        raise ConfigError(f"--epoch-range: the end {config.epoch_range.split('/')[1]} is before the start")
    eph = load_ephemeris()
    option = "--epoch" if config.epoch is not None else "--epoch-range"
    eph.check(bounds[0], option)
    eph.check(bounds[1], option)


def check_sensor(config: GenConfig) -> None:
    """Validate --sensor, --randomize and --raw together; ConfigError in one line."""
    from starnav.sensor.render import base_sensor, randomization_for

    sensor = base_sensor(config)
    rand = randomization_for(config)
    if rand is not None and sensor.ideal:
        raise ConfigError("--randomize needs a physical --sensor to draw around (e.g. --sensor startracker), not ideal")
    if config.raw and sensor.ideal:
        raise ConfigError("--raw needs a --sensor other than ideal (the ideal sensor has no counts)")


def maybe_list_sensors(argv: Sequence[str], out=print) -> bool:
    """Print the built-in sensors (one a line, name first) when argv asks for ``--sensor list``; True if it did."""
    from starnav.sensor.model import list_sensors

    args = list(argv)
    for k, a in enumerate(args):
        if (a == "--sensor" and k + 1 < len(args) and args[k + 1] == "list") or a == "--sensor=list":
            for line in list_sensors():
                out(line)
            return True
    return False
