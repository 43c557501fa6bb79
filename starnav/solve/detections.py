"""The detectors' common result, :class:`Detections`: one entry per star found in an image."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Detections:
    """Detected stars, one entry per connected component, all arrays of equal length.

    ``col``, ``row``: intensity-weighted centroid (frames pixel convention);
    ``flux``: summed luminance above the background; ``peak``: brightest
    luminance; ``npix``: pixels above threshold; ``saturated``: any channel >= SATURATION.
    """

    col: np.ndarray
    row: np.ndarray
    flux: np.ndarray
    peak: np.ndarray
    npix: np.ndarray
    saturated: np.ndarray
    sigma: np.ndarray | None = None
    """Per-star centroid 1-sigma (px, per axis) where the detector estimates it (``detect_stars_robust(psf_fit=True)``)."""

    def __len__(self) -> int:
        return int(self.col.shape[0])

    def order(self) -> np.ndarray:
        """Indices from the brightest detection to the faintest."""
        return np.argsort(-self.flux, kind="stable")
