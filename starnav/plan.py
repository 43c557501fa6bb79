"""A generation run resolved once: the validated config and the pieces it names, built.

:func:`plan_run` turns a :class:`starnav.config.GenConfig` (from :func:`starnav.options.resolve`)
into a :class:`RunPlan`: the camera rig, the star sky, the solar-system bodies drawn,
whether frames go through the sensor model, and the content records of the files it names.  The generator builds it once per run and hands
each stage the piece it needs (the rig to the shard writer and the renderer, the sky to the
renderer), so nothing below rebuilds them from names.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from starnav.config import GenConfig
from starnav.data.inputs import input_records
from starnav.geometry.rigs import BUILTIN_RIGS, Rig, load_rig
from starnav.sky.bodies import body_names
from starnav.sky.stars import Sky, load_sky


@dataclass(frozen=True)
class RunPlan:
    """What one generation run renders: the config and what it names, built once."""

    config: GenConfig
    rig: Rig
    sky: Sky
    bodies: tuple[str, ...]
    """The solar-system bodies drawn (empty for ``--bodies none``)."""
    sensor_active: bool
    """Whether frames go through the sensor model (:func:`starnav.sensor.render.sensor_active`)."""
    inputs: dict[str, dict[str, str]] = field(default_factory=dict)
    """The content records (path, SHA-256) of the files the config names (:func:`input_files`), for the shard manifest."""


def input_files(config: GenConfig) -> dict[str, str]:
    """The fields of a config that name files (rig, sensor, randomisation, catalogue), with their paths; built-ins are not files."""
    from starnav.sensor.model import BUILTIN

    named = {"rig": None if config.rig in BUILTIN_RIGS else config.rig,
             "sensor": None if config.sensor in BUILTIN else config.sensor,
             "randomize": config.randomize, "catalog": config.catalog}
    return {k: v for k, v in named.items() if v is not None}


def plan_run(config: GenConfig) -> RunPlan:
    """Build the run's rig, sky and bodies from a validated config (ConfigError/CatalogError on bad files)."""
    from starnav.sensor.render import sensor_active

    return RunPlan(
        config=config,
        rig=load_rig(config.rig, config.resolution, config.fov_deg),
        sky=load_sky(config),
        bodies=body_names(config.bodies),
        sensor_active=sensor_active(config),
        inputs=input_records(input_files(config)),
    )
