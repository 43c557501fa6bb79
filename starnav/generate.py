"""Dataset generation: one command line for every engine and every entry point.

``starnav gen``, ``python blender_gen/make.py`` and ``blender -b -P blender_gen/make.py --``
all end in :func:`main`.  Pure python + numpy (argparse, not click), so it runs in
Blender's bundled Python too.  User mistakes end in one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Iterator, Sequence

from starnav import __version__
from starnav.config import DEVICES, ENGINES, PRESETS, SEED_FOV_DEG, SEED_RADIUS, ConfigError, GenConfig, resolve
from starnav.dataset import DatasetError, ShardWriter
from starnav.machine import describe_machine
from starnav.poses import Pose, pose_of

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
    p.add_argument("--sensor", default="ideal", help="ideal (default: today's images), a built-in sensor (--sensor list) or a sensor .toml file")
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


def make_renderer(config: GenConfig, sky: Any) -> Any:
    """The renderer object for the configured engine, looked up in :mod:`starnav.engines` (Blender engines import bpy here)."""
    from starnav.engines import EngineUnavailable, renderer_class

    try:
        cls = renderer_class(config.engine)
    except EngineUnavailable as exc:
        raise ConfigError(str(exc)) from exc
    return cls(config, sky)


def output_paths(writer: ShardWriter, index: int) -> dict[tuple[str, str], Path]:
    """The files one sample must produce, keyed by (camera, extension)."""
    exts = ["png", "exr"] if writer.config.exr else ["png"]
    return {(cam, ext): writer.image_path(index, cam, ext) for cam in writer.cameras for ext in exts}


_WORKER: dict[str, Any] = {}


def _render_one(index: int) -> tuple[Pose, float]:
    """Render sample ``index`` with the process's renderer; returns its pose and render seconds."""
    config, renderer, writer = _WORKER["config"], _WORKER["renderer"], _WORKER["writer"]
    pose = pose_of(config, index)
    t = time.perf_counter()
    if config.sensor != "ideal" or config.randomize is not None:  # the sensor model's dense branch
        from starnav.sensor_render import render_pair_with_sensor

        render_pair_with_sensor(renderer, config, pose, output_paths(writer, index))
    else:
        renderer.render_pair(pose, output_paths(writer, index))
    return pose, time.perf_counter() - t


def _rendered(config: GenConfig, renderer: Any, writer: ShardWriter, todo: list[int]) -> Iterator[tuple[Pose, float]]:
    """Render the samples in order, in this process or (reference engine) in forked workers."""
    _WORKER.update(config=config, renderer=renderer, writer=writer)
    if config.workers == 1 or len(todo) < 2:
        yield from map(_render_one, todo)
        return
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(config.workers) as pool:
        yield from pool.imap(_render_one, todo, chunksize=8)


def _rig_description(config: GenConfig) -> list[dict[str, Any]]:
    """The rig's cameras as the shard manifest records them."""
    from starnav.rigs import load_rig

    return load_rig(config.rig, config.resolution, config.fov_deg).describe()


def run(config: GenConfig, log=print) -> dict[str, Any]:
    """Generate one shard; returns its manifest.  Raises ConfigError/DatasetError/CatalogError."""
    from starnav.sky import load_sky

    t0 = time.perf_counter()
    sky = load_sky(config)
    renderer = make_renderer(config, sky)
    build_s = time.perf_counter() - t0
    run_info = {
        "starnav_version": __version__,
        "renderer": renderer.name,
        "renderer_version": renderer.version,
        "catalog": sky.catalog_name,
        "stars": len(sky),
        "rig": _rig_description(config),
        "distance_model": config.distance_model,
        "scene_build_seconds": round(build_s, 4),
        "python": platform.python_version(),
        "machine": describe_machine(),
        "sensor": __import__("starnav.sensor_render", fromlist=["sensor_manifest"]).sensor_manifest(config),
    }
    if config.bodies != "none" or config.has_epoch:
        from starnav.bodies import manifest_entry

        run_info["solar_system"] = manifest_entry(config)
    writer = ShardWriter(config, run_info)
    todo = writer.open()
    done_before = config.n - len(todo)
    if not config.quiet:
        log(f"{renderer.name}: {len(sky)} stars, shard {config.offset}..{config.offset + config.n - 1}, "
            f"{done_before} done before, {len(todo)} to render into {config.out}")
    last_report = time.perf_counter()
    for k, (pose, seconds) in enumerate(_rendered(config, renderer, writer, todo), 1):
        writer.commit(pose, seconds)
        if not config.quiet and (time.perf_counter() - last_report > 5.0 or k == len(todo)):
            log(f"  {k}/{len(todo)} pairs, {writer.render_seconds / k:.4f} s/pair of render time")
            last_report = time.perf_counter()
    if config.randomize is not None:
        from starnav.sensor_render import write_sidecar

        write_sidecar(config)  # labels/sensor_{offset:07d}.csv: the drawn sensor parameters
    manifest = writer.close()
    log(f"wrote {config.n} pairs ({writer.rendered} rendered now) to {config.out} [{manifest['status']}]")
    return manifest


def main(argv: Sequence[str] | None = None, prog: str = "starnav gen", default_engine: str = "reference") -> int:
    """Command-line entry: parse, generate, and turn user mistakes into one line and exit code 2."""
    from catalogs import CatalogError

    argv = list(sys.argv[1:] if argv is None else argv)
    from starnav.sensor_render import maybe_list_sensors

    if maybe_list_sensors(argv):  # --sensor list
        return 0
    try:
        config = parse_config(argv, prog, default_engine)
        if config is None:
            print(f"{prog}: this shard starts past --total; nothing to render")
            return 0
        run(config)
    except (UsageError, ConfigError, DatasetError, CatalogError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return USAGE_ERROR
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    return 0
