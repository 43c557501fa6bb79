"""Star centroids by fitting a pixel-integrated Gaussian PSF (weighted least squares, Gauss-Newton), with their 1-sigma.

:func:`psf_fit_centroids` refines the windowed centroids of
:func:`starnav.solve.robust.detect_stars_robust` (``psf_fit=True``).  numpy, and scipy's ``erf``.
"""

from __future__ import annotations

import math

import numpy as np

PSF_FIT_ITERATIONS = 6
"""Gauss-Newton steps of the PSF fit (it converges in 3-4 from the windowed centroid)."""


def _pixel_profile(edges: np.ndarray, centre: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Share of a unit 1-D Gaussian (centre, sigma) on each pixel [e, e + 1) and its derivative in the centre."""
    from scipy.special import erf

    t = (edges - centre) / sigma
    cdf = 0.5 * erf(t / math.sqrt(2.0))
    pdf = np.exp(-0.5 * t * t) / (sigma * math.sqrt(2.0 * math.pi))
    return cdf[..., 1:] - cdf[..., :-1], pdf[..., :-1] - pdf[..., 1:]


def _fit_batch(resid: np.ndarray, noise: np.ndarray, xc: np.ndarray, yc: np.ndarray, sigma: float,
               gain: np.ndarray | float | None, sat_pix: np.ndarray | None, hw: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(col, row, 1-sigma) of a batch of stars fitted in (2 hw + 1)^2 windows; unchanged (sigma inf) where the fit fails."""
    h, w = resid.shape
    n = xc.size
    r0 = np.floor(yc).astype(np.int64)
    c0 = np.floor(xc).astype(np.int64)
    offs = np.arange(-hw, hw + 1)
    ri, ci = r0[:, None] + offs, c0[:, None] + offs  # (n, k) pixel rows and columns
    rc, cc = np.clip(ri, 0, h - 1), np.clip(ci, 0, w - 1)
    valid = (ri == rc)[:, :, None] & (ci == cc)[:, None, :]
    data = resid[rc[:, :, None], cc[:, None, :]].astype(np.float64)
    var_bg = noise[rc[:, :, None], cc[:, None, :]].astype(np.float64) ** 2
    if sat_pix is not None:
        sat = sat_pix[rc[:, :, None], cc[:, None, :]] & valid
        valid &= ~sat.any(axis=1, keepdims=True)  # a saturated pixel's column holds its bloom: left out whole
    if gain is None:
        g = None
    elif np.ndim(gain) == 0:
        g = float(gain)
    else:
        g = np.asarray(gain, dtype=np.float64)[rc[:, :, None], cc[:, None, :]]
    edges_r = np.concatenate([ri, ri[:, -1:] + 1], axis=1).astype(np.float64)
    edges_c = np.concatenate([ci, ci[:, -1:] + 1], axis=1).astype(np.float64)
    x, y = xc.astype(np.float64).copy(), yc.astype(np.float64).copy()
    amp = np.maximum(np.where(valid, data, 0.0).sum(axis=(1, 2)), 1e-12)
    bkg = np.zeros(n)
    wt = np.where(valid, 1.0 / np.maximum(var_bg, 1e-30), 0.0)
    cov = None
    for it in range(PSF_FIT_ITERATIONS + 1):
        py, dpy = _pixel_profile(edges_r, y[:, None], sigma)
        px, dpx = _pixel_profile(edges_c, x[:, None], sigma)
        prof = py[:, :, None] * px[:, None, :]
        model = amp[:, None, None] * prof + bkg[:, None, None]
        if g is not None:  # the star's own shot noise (the model's, not the data's: unbiased weights)
            wt = np.where(valid, 1.0 / (np.maximum(var_bg, 1e-30) + np.maximum(amp[:, None, None] * prof, 0.0) / g), 0.0)
        jac = np.stack([amp[:, None, None] * py[:, :, None] * dpx[:, None, :], amp[:, None, None] * dpy[:, :, None] * px[:, None, :],
                        prof, np.ones_like(prof)], axis=-1).reshape(n, -1, 4)
        wv = wt.reshape(n, -1)
        a = np.einsum("npi,np,npj->nij", jac, wv, jac)
        a += np.eye(4) * 1e-12 * np.maximum(np.trace(a, axis1=1, axis2=2), 1e-300)[:, None, None]
        try:
            cov = np.linalg.inv(a)
        except np.linalg.LinAlgError:
            cov = np.linalg.pinv(a)
        if it == PSF_FIT_ITERATIONS:
            break
        r = (data - model).reshape(n, -1)
        step = np.einsum("nij,npj,np,np->ni", cov, jac, wv, r)
        x += np.clip(step[:, 0], -0.5, 0.5)
        y += np.clip(step[:, 1], -0.5, 0.5)
        amp = np.maximum(amp + step[:, 2], 1e-3 * amp)
        bkg += step[:, 3]
    sig = np.sqrt(np.clip(0.5 * (cov[:, 0, 0] + cov[:, 1, 1]), 0.0, None))
    bad = (~np.isfinite(x) | ~np.isfinite(y) | ~np.isfinite(sig) | (np.hypot(x - xc, y - yc) > 1.5)
           | (valid.sum(axis=(1, 2)) < 6))
    return np.where(bad, xc, x), np.where(bad, yc, y), np.where(bad, np.inf, sig)


def psf_fit_centroids(resid: np.ndarray, noise: np.ndarray, xc: np.ndarray, yc: np.ndarray, psf_sigma: float,
                      gain: float | np.ndarray | None = None, sat_pix: np.ndarray | None = None,
                      sat_radius: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids by a weighted least-squares fit of a pixel-integrated Gaussian (sigma ``psf_sigma``) plus a constant.

    ``resid``: the background-subtracted image; ``noise``: its per-pixel background sigma;
    ``(xc, yc)``: starting centroids (frames convention).  Each pixel is weighted by the
    inverse of its variance, background plus the model's shot noise (``gain``: electrons
    per image unit; None: background only), which makes the fit the maximum-likelihood one
    for Gaussian-approximated Poisson counts.  Windows are ``ceil(3 psf_sigma)`` px in
    half-width (saturated stars: wide enough to reach past the plateau); saturated
    pixels and their columns are left out.  Returns (col, row, sigma), sigma the fit's
    per-axis 1-sigma from its Fisher information (inf where the fit failed, the
    starting centroid kept).
    """
    xc = np.asarray(xc, dtype=np.float64)
    yc = np.asarray(yc, dtype=np.float64)
    col, row, sig = xc.copy(), yc.copy(), np.full(xc.size, np.inf)
    if xc.size == 0:
        return col, row, sig
    hw = max(2, int(math.ceil(3.0 * psf_sigma)))
    sat_radius = np.zeros(xc.size) if sat_radius is None else np.asarray(sat_radius, dtype=np.float64)
    plain = sat_radius <= 0
    if plain.any():
        col[plain], row[plain], sig[plain] = _fit_batch(resid, noise, xc[plain], yc[plain], psf_sigma, gain, sat_pix, hw)
    for i in np.flatnonzero(~plain):  # few: one at a time, each in its own window
        k = int(min(20, math.ceil(sat_radius[i] * 1.5) + hw + 1))
        c, r, s = _fit_batch(resid, noise, xc[i:i + 1], yc[i:i + 1], psf_sigma, gain, sat_pix, k)
        col[i], row[i], sig[i] = c[0], r[0], s[0]
    return col, row, sig
