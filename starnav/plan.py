"""A generation run resolved once: the validated config and the pieces it names, built.

:func:`plan_run` turns a :class:`starnav.config.GenConfig` (from :func:`starnav.options.resolve`)
into a :class:`RunPlan`: the camera rig, the star sky, the solar-system bodies and the
epoch range, and the sensor with its randomisation.  The generator builds it once per run
and hands each stage the piece it needs (the rig to the shard writer and the renderer,
the sky to the renderer), so nothing below rebuilds them from names.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from starnav.config import GenConfig
from starnav.geometry.rigs import Rig, load_rig
from starnav.sky.bodies import body_names, epoch_bounds
from starnav.sky.stars import Sky, load_sky

if TYPE_CHECKING:
    from starnav.sensor.model import Sensor
    from starnav.sensor.randomize import Randomization


@dataclass(frozen=True)
class RunPlan:
    """What one generation run renders: the config and everything it names, built once."""

    config: GenConfig
    rig: Rig
    sky: Sky
    bodies: tuple[str, ...]
    """The solar-system bodies drawn (empty for ``--bodies none``)."""
    epochs: tuple[float, float] | None
    """(start, end) Julian dates (TDB) of the samples' epochs, or None without a time."""
    sensor: Sensor
    randomization: Randomization | None
    sensor_active: bool
    """Whether frames go through the sensor model (:func:`starnav.sensor.render.sensor_active`)."""

    @property
    def cameras(self) -> tuple[str, ...]:
        """The rig's camera names, in the order of the label columns."""
        return self.rig.names


def plan_run(config: GenConfig) -> RunPlan:
    """Build the run's rig, sky, bodies, epochs and sensor from a validated config (ConfigError/CatalogError on bad files)."""
    from starnav.sensor.render import base_sensor, randomization_for, sensor_active

    return RunPlan(
        config=config,
        rig=load_rig(config.rig, config.resolution, config.fov_deg),
        sky=load_sky(config),
        bodies=body_names(config.bodies),
        epochs=epoch_bounds(config),
        sensor=base_sensor(config),
        randomization=randomization_for(config),
        sensor_active=sensor_active(config),
    )
