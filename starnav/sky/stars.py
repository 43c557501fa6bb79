"""The rendered sky: star directions, distances, fluxes and colours for one configuration.

Pure numpy: the Blender scene and the reference renderer build from the same Sky.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catalogs import load_catalog
from catalogs.table import StarTable
from starnav.config import GenConfig
from starnav.geometry.frames import PARSEC_UNITS, aberrate, apparent_directions, star_unit_vectors


@dataclass(frozen=True)
class Sky:
    """Stars as the renderers see them.

    ``unit``: (N, 3) world-frame unit vectors; ``distance``: (N,) in 1e6 km;
    ``flux``: (N,) total linear signal per star at the configured exposure,
    ``10 ** (-0.4 (mag - zero_point_mag))``; ``rgb``: (N, 3) linear colour of unit
    luminance; ``mag``: (N,) catalogue magnitudes.
    """

    unit: np.ndarray
    distance: np.ndarray
    flux: np.ndarray
    rgb: np.ndarray
    mag: np.ndarray
    ident: np.ndarray
    catalog_name: str
    distance_model: str

    def __len__(self) -> int:
        return int(self.unit.shape[0])

    def directions_from(self, position: np.ndarray, velocity_kms: np.ndarray | None = None) -> np.ndarray:
        """Apparent unit directions of all stars from a probe at ``position`` (world, 1e6 km), aberrated by a velocity."""
        return aberrate(apparent_directions(self.unit, self.distance, position), velocity_kms)


def sky_from_table(stars: StarTable, config: GenConfig) -> Sky:
    """Place a star table in the world frame with the configuration's distance model and exposure."""
    unit = star_unit_vectors(stars.ra_rad, stars.dec_rad, config.frame)
    if config.distance_model == "sphere":
        distance = np.full(len(stars), float(config.radius))
    else:
        distance = np.asarray(stars.distance_pc, dtype=np.float64) * PARSEC_UNITS
    flux = 10.0 ** (-0.4 * (np.asarray(stars.mag, dtype=np.float64) - config.zero_point_mag))
    return Sky(
        unit=unit, distance=distance, flux=flux, rgb=np.asarray(stars.rgb, dtype=np.float64),
        mag=np.asarray(stars.mag, dtype=np.float64), ident=np.asarray(stars.ident),
        catalog_name=stars.name, distance_model=config.distance_model,
    )


def load_sky(config: GenConfig) -> Sky:
    """Load the configured catalogue (raises catalogs.CatalogError) and build its Sky."""
    return sky_from_table(load_catalog(config.catalog, config.mag_limit), config)
