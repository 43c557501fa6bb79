"""A generation run resolved once: the validated config and the pieces it names, built.

:func:`plan_run` turns a :class:`starnav.config.GenConfig` (from :func:`starnav.options.resolve`)
into a :class:`RunPlan`: the camera rig, the star sky, the solar-system bodies drawn and
whether frames go through the sensor model.  The generator builds it once per run and hands
each stage the piece it needs (the rig to the shard writer and the renderer, the sky to the
renderer), so nothing below rebuilds them from names.
"""

from __future__ import annotations

from dataclasses import dataclass

from starnav.config import GenConfig
from starnav.geometry.rigs import Rig, load_rig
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


def plan_run(config: GenConfig) -> RunPlan:
    """Build the run's rig, sky and bodies from a validated config (ConfigError/CatalogError on bad files)."""
    from starnav.sensor.render import sensor_active

    return RunPlan(
        config=config,
        rig=load_rig(config.rig, config.resolution, config.fov_deg),
        sky=load_sky(config),
        bodies=body_names(config.bodies),
        sensor_active=sensor_active(config),
    )
