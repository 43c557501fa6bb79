"""Star colour: B-V to temperature to linear Rec.709 RGB.  Pure numpy, no data files.

* ``bv_to_temperature``: Ballesteros (2012, EPL 97, 34008),
  ``T = 4600 K (1/(0.92 bv + 1.7) + 1/(0.92 bv + 0.62))``.
* ``temperature_to_linear_rgb``: a Planck blackbody integrated (360-830 nm, 1 nm)
  against the CIE 1931 2-degree colour matching functions in the multi-lobe
  analytic fit of Wyman, Sloan & Shirley (2013, JCGT 2(2)), then XYZ to linear
  Rec.709/sRGB primaries (D65), negative channels clipped to 0, and the result
  scaled to unit luminance ``0.2126 R + 0.7152 G + 0.0722 B = 1``.
"""

from __future__ import annotations

import numpy as np

LUMA = np.array([0.2126, 0.7152, 0.0722])
"""Rec.709 luminance weights of linear R, G, B."""

XYZ_TO_LINEAR_SRGB = np.array([
    [3.2404542, -1.5371385, -0.4985314],
    [-0.9692660, 1.8760108, 0.0415560],
    [0.0556434, -0.2040259, 1.0572252],
])
"""CIE XYZ to linear Rec.709/sRGB (D65 white)."""

_WAVELENGTH_NM = np.arange(360.0, 831.0, 1.0)

_H = 6.62607015e-34  # J s
_C = 2.99792458e8  # m / s
_K = 1.380649e-23  # J / K


def _lobe(lam: np.ndarray, mu: float, sigma_low: float, sigma_high: float) -> np.ndarray:
    """Piecewise Gaussian with different widths below and above ``mu``."""
    sigma = np.where(lam < mu, sigma_low, sigma_high)
    return np.exp(-0.5 * ((lam - mu) / sigma) ** 2)


def cie1931_cmf(wavelength_nm: np.ndarray) -> np.ndarray:
    """CIE 1931 2-degree xbar, ybar, zbar (N, 3) from the Wyman-Sloan-Shirley multi-lobe fit."""
    lam = np.asarray(wavelength_nm, dtype=np.float64)
    x = (1.056 * _lobe(lam, 599.8, 37.9, 31.0) + 0.362 * _lobe(lam, 442.0, 16.0, 26.7)
         - 0.065 * _lobe(lam, 501.1, 20.4, 26.2))
    y = 0.821 * _lobe(lam, 568.8, 46.9, 40.5) + 0.286 * _lobe(lam, 530.9, 16.3, 31.1)
    z = 1.217 * _lobe(lam, 437.0, 11.8, 36.0) + 0.681 * _lobe(lam, 459.0, 26.0, 13.8)
    return np.stack([x, y, z], axis=-1)


_CMF = cie1931_cmf(_WAVELENGTH_NM)


def bv_to_temperature(bv: np.ndarray | float) -> np.ndarray:
    """Effective temperature in kelvin from the B-V colour index (Ballesteros 2012)."""
    b = np.asarray(bv, dtype=np.float64)
    return 4600.0 * (1.0 / (0.92 * b + 1.7) + 1.0 / (0.92 * b + 0.62))


def temperature_to_linear_rgb(temperature_k: np.ndarray | float) -> np.ndarray:
    """Linear Rec.709 RGB (..., 3) of a blackbody at ``temperature_k``, scaled to unit luminance."""
    t = np.asarray(temperature_k, dtype=np.float64)
    if np.any(~np.isfinite(t)) or np.any(t <= 0):
        raise ValueError("temperatures must be finite and positive")
    lam_m = _WAVELENGTH_NM * 1e-9
    # Planck spectral radiance up to a constant factor (normalised away below).
    x = (_H * _C / _K) / (lam_m * t[..., None])
    spectrum = 1.0 / (lam_m ** 5 * np.expm1(x))
    xyz = spectrum @ _CMF
    rgb = np.clip(xyz @ XYZ_TO_LINEAR_SRGB.T, 0.0, None)
    return rgb / (rgb @ LUMA)[..., None]


def bv_to_linear_rgb(bv: np.ndarray | float) -> np.ndarray:
    """Linear Rec.709 RGB (..., 3) at unit luminance for a B-V colour index."""
    return temperature_to_linear_rgb(bv_to_temperature(bv))
