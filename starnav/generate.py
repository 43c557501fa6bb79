"""Dataset generation: one command line for every engine and every entry point.

``starnav gen``, ``python blender_gen/make.py`` and ``blender -b -P blender_gen/make.py --``
all end in :func:`main`.  Pure python + numpy (argparse, not click), so it runs in
Blender's bundled Python too.  User mistakes end in one line on stderr and exit 2.
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path
from typing import Any, Iterator, Sequence

from starnav.config import GenConfig
from starnav.data.layout import ShardWriter
from starnav.errors import ConfigError, DatasetError
from starnav.machine import describe_machine
from starnav.options import USAGE_ERROR, UsageError, check_image_memory, parse_config
from starnav.parallel import fork_map, shared
from starnav.plan import RunPlan, plan_run
from starnav.probe.poses import Pose, pose_of
from starnav.render.engines import Renderer
from starnav.sky.bodies import sun_in_view
from starnav.version import __version__


def make_renderer(plan: RunPlan) -> Renderer:
    """The renderer of the plan's engine, looked up in :mod:`starnav.render.engines` (Blender engines import bpy here)."""
    from starnav.render.engines import EngineUnavailable, renderer_class

    try:
        cls = renderer_class(plan.config.engine)
    except EngineUnavailable as exc:
        raise ConfigError(str(exc)) from exc
    return cls(plan.config, plan.sky, rig=plan.rig)


def output_paths(writer: ShardWriter, index: int) -> dict[tuple[str, str], Path]:
    """The files one sample must produce, keyed by (camera, extension)."""
    exts = ["png", "exr"] if writer.config.exr else ["png"]
    return {(cam, ext): writer.image_path(index, cam, ext) for cam in writer.cameras for ext in exts}


def _render_one(index: int) -> tuple[Pose, float]:
    """Render sample ``index`` with the run's renderer (:func:`starnav.parallel.shared`); returns its pose and render seconds."""
    work = shared()
    config, renderer, writer = work["config"], work["renderer"], work["writer"]
    pose = pose_of(config, index)
    t = time.perf_counter()
    if work["sensor_active"]:  # the sensor model's dense branch
        from starnav.sensor.render import render_pair_with_sensor

        render_pair_with_sensor(renderer, config, pose, output_paths(writer, index))
    else:
        renderer.render_pair(pose, output_paths(writer, index))
    return pose, time.perf_counter() - t


def _rendered(config: GenConfig, renderer: Renderer, writer: ShardWriter, todo: list[int],
              sensor_active: bool) -> Iterator[tuple[Pose, float]]:
    """Render the samples in order, in this process or (reference engine, ``--workers`` > 1) in forked workers."""
    with fork_map(_render_one, todo, config.workers, chunksize=8,
                  shared={"config": config, "renderer": renderer, "writer": writer, "sensor_active": sensor_active}) as rendered:
        yield from rendered


def run(config: GenConfig, log=print) -> dict[str, Any]:
    """Generate one shard; returns its manifest.  Raises ConfigError/DatasetError/CatalogError.

    The config is resolved once into a :class:`starnav.plan.RunPlan` (rig, sky, bodies,
    whether the sensor model runs) whose pieces the renderer and the shard writer share.
    """
    t0 = time.perf_counter()
    plan = plan_run(config)
    check_image_memory(config, plan.rig)  # before anything is written: a too-large image is one line, no shard JSON
    sky = plan.sky
    renderer = make_renderer(plan)
    build_s = time.perf_counter() - t0
    run_info = {
        "starnav_version": __version__,
        "renderer": renderer.name,
        "renderer_version": renderer.version,
        "catalog": sky.catalog_name,
        "stars": len(sky),
        "rig": plan.rig.describe(),
        "distance_model": config.distance_model,
        "scene_build_seconds": round(build_s, 4),
        "python": platform.python_version(),
        "machine": describe_machine(),
        "sensor": __import__("starnav.sensor.render", fromlist=["sensor_manifest"]).sensor_manifest(config),
    }
    if config.bodies != "none" or config.has_epoch:
        from starnav.sky.bodies import manifest_entry

        run_info["solar_system"] = manifest_entry(config)
    writer = ShardWriter(config, run_info, rig=plan.rig, inputs=plan.inputs)
    todo = writer.open()  # holds the shard's lock until close() (or release() below)
    try:
        return _write_shard(config, plan, renderer, writer, todo, log)
    finally:
        writer.release()


def _write_shard(config: GenConfig, plan: RunPlan, renderer: Renderer, writer: ShardWriter, todo: list[int], log) -> dict[str, Any]:
    """Render the shard's missing samples into an opened writer, then close it; returns the manifest."""
    sky = plan.sky
    done_before = config.n - len(todo)
    if not config.quiet:
        log(f"{renderer.name}: {len(sky)} stars, shard {config.offset}..{config.offset + config.n - 1}, "
            f"{done_before} done before, {len(todo)} to render into {config.out}")
        for index, problem in sorted(writer.repairs.items())[:10]:
            log(f"  re-rendering sample {index}: {problem}")
    last_report = time.perf_counter()
    for k, (pose, seconds) in enumerate(_rendered(config, renderer, writer, todo, plan.sensor_active), 1):
        sun_flags = sun_in_view(config, pose, plan.rig.cameras) if plan.bodies else None  # the labels' sun_in_view_*
        writer.commit(pose, seconds, sun_flags)
        if not config.quiet and (time.perf_counter() - last_report > 5.0 or k == len(todo)):
            log(f"  {k}/{len(todo)} pairs, {writer.render_seconds / k:.4f} s/pair of render time")
            last_report = time.perf_counter()
    if config.randomize is not None:
        from starnav.sensor.render import write_sidecar

        write_sidecar(config)  # labels/sensor_{offset:07d}.csv: the drawn sensor parameters
    manifest = writer.close()
    repaired = f", {len(writer.repairs)} of them broken before" if writer.repairs else ""
    log(f"wrote {config.n} pairs ({writer.rendered} rendered now{repaired}) to {config.out} [{manifest['status']}]")
    return manifest


def main(argv: Sequence[str] | None = None, prog: str = "starnav gen", default_engine: str = "reference") -> int:
    """Command-line entry: parse, generate, and turn user mistakes into one line and exit code 2."""
    from catalogs import CatalogError

    argv = list(sys.argv[1:] if argv is None else argv)
    from starnav.options import maybe_list_sensors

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
    except OSError as exc:  # a write outside the atomic writers (a folder on a full disk): one line naming it
        print(f"{prog}: error: {exc.filename or '--out'}: {exc.strerror or exc}", file=sys.stderr)
        return USAGE_ERROR
    except MemoryError:
        print(f"{prog}: error: out of memory while rendering (see starnav.options.check_image_memory): "
              f"lower --resolution or --workers", file=sys.stderr)
        return USAGE_ERROR
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    return 0
