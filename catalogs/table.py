"""The star table every catalogue reader produces and every renderer consumes.

Pure numpy: Blender's bundled Python must be able to import it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FAR_DISTANCE_PC = 1.0e4
"""Distance given to stars with no usable parallax (parallax <= 0 or unknown): 10 kpc."""

DEFAULT_BV = 0.65
"""B-V assumed for stars without a colour index (a solar-type colour)."""


@dataclass(frozen=True)
class StarTable:
    """Columns of a star catalogue, one row per star, all numpy arrays of equal length.

    Coordinates are ICRS/J2000 equatorial at epoch J2000.0 in radians.
    ``distance_pc`` is always finite; ``distance_flagged`` marks stars whose
    parallax was missing or <= 0 and which were placed at ``FAR_DISTANCE_PC``.
    ``rgb`` is linear-light Rec.709 colour scaled to unit luminance
    (0.2126 R + 0.7152 G + 0.0722 B = 1).
    """

    ident: np.ndarray
    ra_rad: np.ndarray
    dec_rad: np.ndarray
    parallax_mas: np.ndarray
    distance_pc: np.ndarray
    distance_flagged: np.ndarray
    mag: np.ndarray
    bv: np.ndarray
    rgb: np.ndarray
    name: str = "unnamed"
    mag_system: str = "V"
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.ra_rad.shape[0])

    def select(self, mask: np.ndarray) -> "StarTable":
        """A new table holding only the rows where ``mask`` is true."""
        m = np.asarray(mask)
        return StarTable(
            ident=self.ident[m], ra_rad=self.ra_rad[m], dec_rad=self.dec_rad[m],
            parallax_mas=self.parallax_mas[m], distance_pc=self.distance_pc[m],
            distance_flagged=self.distance_flagged[m], mag=self.mag[m], bv=self.bv[m],
            rgb=self.rgb[m], name=self.name, mag_system=self.mag_system, meta=dict(self.meta),
        )

    def brighter_than(self, mag_limit: float) -> "StarTable":
        """Stars with magnitude <= ``mag_limit``."""
        return self.select(self.mag <= mag_limit)
