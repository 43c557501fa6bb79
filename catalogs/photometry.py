"""Magnitudes to fluxes.  Pure numpy."""

from __future__ import annotations

import numpy as np


def relative_flux(mag: np.ndarray | float) -> np.ndarray:
    """Flux relative to a magnitude-0 star: ``10 ** (-0.4 * mag)``."""
    return np.power(10.0, -0.4 * np.asarray(mag, dtype=np.float64))
