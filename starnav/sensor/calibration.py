"""What a solver knows of the sensor: a frame back in the renderers' linear unit, the PSF's width, the saturation, and the
centroid's noise (its Cramer-Rao bound and the Thompson-Larson-Webb estimate)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from starnav.sensor.model import Sensor
from starnav.sensor.optics import psf_kernel, vignetting_for, vignetting_map


def calibrated_linear(adu: np.ndarray, sensor: Sensor, zero_point_mag: float, fov_deg: float, camera: Any = None) -> np.ndarray:
    """ADU back to the renderers' linear unit: bias off, times gain, over electrons per unit, flat-fielded by the vignetting.

    ``camera``: the rig camera of the frame (its own vignetting); default a square image of ``fov_deg``.
    """
    lin = (np.asarray(adu, dtype=np.float32) - np.float32(sensor.bias_adu)) * np.float32(
        sensor.gain_e_per_adu / sensor.electrons_per_unit(zero_point_mag))
    vig = vignetting_map(sensor, lin.shape[0], fov_deg) if camera is None else vignetting_for(sensor, camera)
    if vig is not None:
        lin /= np.maximum(vig, 1e-3)
    return lin


def effective_psf_sigma(sensor: Sensor, render_sigma: float) -> float:
    """Gaussian-equivalent PSF sigma in px of the renderer's PSF convolved with the optics' (second moments add)."""
    k = psf_kernel(sensor)
    if k is None:
        return float(render_sigma)
    r = k.shape[0] // 2
    g = np.arange(-r, r + 1, dtype=np.float64)
    var = float((k.sum(axis=0) * g * g).sum())  # per axis; pixel sampling adds 1/12
    return math.sqrt(render_sigma ** 2 + max(var - 1.0 / 12.0, 0.0))


def psf_centroid_offset(sensor: Sensor) -> tuple[float, float]:
    """(col, row) px by which the optics' PSF kernel moves a star's centroid: its first moment (0 for a symmetric kernel).

    The generator convolves with :func:`starnav.sensor.optics.psf_kernel` as it is, so a kernel whose
    sampled disc or ring is not exactly symmetric (a sample on its rim decided by rounding) shifts every
    star by the same sub-pixel amount; a solver subtracts it from its centroids.
    """
    k = psf_kernel(sensor)
    if k is None:
        return 0.0, 0.0
    r = k.shape[0] // 2
    g = np.arange(-r, r + 1, dtype=np.float64)
    total = float(k.sum())
    return float((k.sum(axis=0) * g).sum() / total), float((k.sum(axis=1) * g).sum() / total)


def saturation_e(sensor: Sensor) -> float:
    """Electrons at which a pixel stops responding: the full well or the ADC's top code, whichever comes first."""
    return float(min(sensor.full_well_e, (sensor.adc_max - 0.5 - sensor.bias_adu) * sensor.gain_e_per_adu))


def fixed_pattern_variance_e(sensor: Sensor) -> float:
    """Per-pixel variance (e^2) of the dark signal's fixed pattern (DSNU), which no solver subtracts."""
    return (sensor.dsnu * sensor.dark_e_s * sensor.exposure_s) ** 2


_CRB_TABLES: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
CRB_PHASES = 4
"""Sub-pixel phases per axis the centroid bound is averaged over (the star's position in its pixel is uniform)."""


def centroid_crb_table(sensor: Sensor, psf_sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(log10 electrons, per-axis centroid CRB in px, SNR) on a grid of star signals, cached per sensor and PSF.

    The Cramer-Rao bound of a star's (col, row) fitted with its flux and a constant
    background: the Fisher information of a pixel-integrated Gaussian of sigma
    ``psf_sigma`` under Poisson shot noise of the star plus a background variance
    ``b^2`` (dark shot noise, read noise, ADC rounding, DSNU) per pixel; pixels the star
    drives past the saturation level (:func:`saturation_e`) carry no information, nor does
    the rest of their column (blooming).  The per-axis variance is averaged over
    CRB_PHASES^2 sub-pixel phases.  SNR: the matched filter's, sqrt(sum mu^2 / (mu + b^2)).
    Exact where Thompson, Larson & Webb (2002) eq. 17 is an approximation for a
    least-squares fit (Mortensen et al. 2010, Nat. Methods 7, 377).
    """
    key = (sensor, round(float(psf_sigma), 6))
    if key in _CRB_TABLES:
        return _CRB_TABLES[key]
    from scipy.special import erf

    s = max(float(psf_sigma), 0.05)
    b2 = sensor.background_variance_e() + fixed_pattern_variance_e(sensor)
    dark = sensor.dark_e_s * sensor.exposure_s
    sat = saturation_e(sensor)
    logn = np.linspace(0.0, 9.0, 181)
    n = 10.0 ** logn
    k = int(math.ceil(4.0 * s)) + 8  # wide enough for a saturated core's wings
    edges = np.arange(-k, k + 2, dtype=np.float64)
    var = np.zeros(n.size)
    snr2 = np.zeros(n.size)
    phases = (np.arange(CRB_PHASES) + 0.5) / CRB_PHASES
    for fy in phases:
        for fx in phases:
            ty, tx = (edges - fy) / s, (edges - fx) / s
            py = np.diff(0.5 * erf(ty / math.sqrt(2.0)))
            px = np.diff(0.5 * erf(tx / math.sqrt(2.0)))
            gy = np.exp(-0.5 * ty * ty) / (s * math.sqrt(2.0 * math.pi))
            gx = np.exp(-0.5 * tx * tx) / (s * math.sqrt(2.0 * math.pi))
            dpy, dpx = gy[:-1] - gy[1:], gx[:-1] - gx[1:]
            prof = np.outer(py, px)
            mu = n[:, None, None] * prof  # (N, rows, cols)
            lost = (mu + dark) >= sat
            cols_lost = lost.any(axis=1, keepdims=True)
            use = ~(lost | cols_lost)
            wgt = np.where(use, 1.0 / (mu + b2), 0.0)
            d = np.stack([n[:, None, None] * np.outer(py, dpx), n[:, None, None] * np.outer(dpy, px),
                          np.broadcast_to(prof, mu.shape), np.ones_like(mu)], axis=-1)
            fisher = np.einsum("nrci,nrc,nrcj->nij", d, wgt, d)
            fisher += np.eye(4) * 1e-30
            with np.errstate(all="ignore"):
                cov = np.linalg.pinv(fisher)
            var += 0.5 * (cov[:, 0, 0] + cov[:, 1, 1])
            snr2 += np.sum(np.where(use, mu * mu, 0.0) * wgt, axis=(1, 2))
    m = CRB_PHASES * CRB_PHASES
    out = (logn, np.sqrt(var / m), np.sqrt(snr2 / m))
    _CRB_TABLES[key] = out
    return out


def centroid_crb_px(sensor: Sensor, electrons: np.ndarray, psf_sigma: float, min_snr: float = 5.0) -> np.ndarray:
    """Per-axis centroid Cramer-Rao bound (px) of stars of ``electrons`` signal e- (:func:`centroid_crb_table`); inf below ``min_snr``."""
    logn, sig, snr = centroid_crb_table(sensor, psf_sigma)
    x = np.log10(np.clip(np.asarray(electrons, dtype=np.float64), 1.0, 10.0 ** logn[-1]))
    out = 10.0 ** np.interp(x, logn, np.log10(sig))
    return np.where(np.interp(x, logn, snr) >= min_snr, out, np.inf)


def centroid_sigma_px(sensor: Sensor, mag: np.ndarray, psf_sigma: float, zero_point_mag: float = 3.0,
                      min_snr: float = 5.0) -> np.ndarray:
    """Per-axis centroid noise (px) of stars of magnitude ``mag``; inf below ``min_snr`` (not detected).

    Thompson, Larson & Webb (2002), Biophys. J. 82, 2775, eq. 17, for a Gaussian PSF of
    sigma s on pixels of size a = 1 with N signal electrons and background noise b per
    pixel: sigma^2 = (s^2 + a^2/12) / N + 8 pi s^4 b^2 / (a^2 N^2).  b^2 holds the dark
    shot noise, read noise and ADC rounding; SNR = N / sqrt(N + 4 pi s^2 b^2).
    """
    del zero_point_mag  # photo-electrons follow from the magnitude alone
    n = np.asarray(sensor.star_electrons(mag), dtype=np.float64)
    b2 = sensor.background_variance_e()
    s = float(psf_sigma)
    var = (s * s + 1.0 / 12.0) / n + 8.0 * math.pi * s ** 4 * b2 / (n * n)
    snr = n / np.sqrt(n + 4.0 * math.pi * s * s * b2)
    return np.where(snr >= min_snr, np.sqrt(var), np.inf)
