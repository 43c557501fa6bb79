"""Star detection in real photographs (star trackers, cheap cameras): :func:`detect_stars_robust`.

Grey or RGB data of any depth: background and noise maps (:mod:`starnav.solve.background`),
a matched Gaussian filter (:mod:`starnav.solve.gaussian`), its local maxima above a number of
noise sigmas, non-maximum suppression (:func:`~starnav.solve.suppress.suppress`), hot-pixel and cosmic-ray rejection
by shape, Gaussian-windowed centroids and optionally a PSF fit (:mod:`starnav.solve.psffit`).
Where it applies, a 2x2-binned screen (:func:`_screened_peaks`) confines the filter to the
blocks where a star can be.  Pure numpy.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from starnav.io.imaging import LUMA
from starnav.solve.background import _Bilinear, background_grids, background_map, maps_from_grids
from starnav.solve.components import _NEIGHBOURS_8
from starnav.solve.detections import Detections
from starnav.solve.gaussian import _gauss_folded, _gauss_kernel, gaussian_filter, kernel_noise_gain
from starnav.solve.psffit import psf_fit_centroids
from starnav.solve.suppress import suppress

HOT_PIXEL_SHARPNESS = 0.6
"""A peak holding more than this fraction of its 3x3 sum is a hot pixel or a cosmic ray, not a star."""

SPIKE_RATIO = 3.0
SPIKE_NSIGMA = 8.0
"""A centroid-window pixel at least this many times its largest neighbour (more for narrow PSFs) and this many
noise sigmas above it is a spike: a hot or warm pixel or a cosmic-ray hit beside a star, not starlight."""

MIN_MINOR_VARIANCE = 0.12
"""Smallest second moment (px^2) of a star's minor axis; a one-pixel-wide streak has ~0."""

SCREEN_MIN_PSF_SIGMA = 1.0
"""Narrower matched filters (undersampled stars) are run over the whole frame: the 2x2 screen loses too much SNR."""

SCREEN_MIN_SIZE = 64
"""Frames smaller than this (px, either side) are filtered whole."""

SCREEN_FRACTION = 0.55
"""The 2x2-binned screen keeps blocks above this fraction of ``nsigma`` of its own noise.

A star's binned SNR at the block holding its full-resolution peak is at least 0.55
of the full SNR (a 1.2 px filter; 0.7 for a star as wide as the filter), so every
peak above ``nsigma`` passes with a margin; noise passes in 0.4% of blocks.
"""

SCREEN_MAX_BLOCKS = 1 / 16
"""Above this fraction of the blocks passing the screen (a frame of texture, not stars) the whole frame is filtered."""


FLOAT32_MAX = float(np.finfo(np.float32).max)
"""Float pixels beyond this magnitude count as non-finite: the detector works in float32."""


def unusable_pixels(img: np.ndarray) -> np.ndarray:
    """Mask of float pixels no detector can use: NaN, +-inf and values float32 would make inf (a FITS reader's
    nan_to_num); all False for integer data."""
    if not np.issubdtype(img.dtype, np.floating):
        return np.zeros(img.shape, dtype=bool)
    return ~(np.abs(img) <= FLOAT32_MAX)


def _finite(img: np.ndarray) -> np.ndarray:
    """Float data with its non-finite values (NaN, +-inf: dead, flagged or overflowed pixels) set to the median of the rest.

    A non-finite pixel would poison its background cell and every filtered pixel within the kernel's reach;
    as sky it is simply no star.  Integer data and all-finite float data are returned as they are.
    """
    bad = unusable_pixels(img)
    if not bad.any():
        return img
    good = img[~bad]
    out = img.copy()
    out[bad] = np.median(good) if good.size else 0.0
    return out


def _as_luminance(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float32 (H, W) luminance of grey or RGB(A) data of any numeric type, and the (H, W) channel maximum.

    Non-finite float values are replaced first (:func:`_finite`)."""
    img = _finite(np.asarray(image))
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 2:
        lum = img.astype(np.float32)
        return lum, lum
    if img.ndim != 3:
        raise ValueError(f"expected an (H, W) or (H, W, C) image, got shape {img.shape}")
    rgb = img[..., :3].astype(np.float32)
    if rgb.shape[2] < 3:
        lum = rgb[..., 0]
        return lum, lum
    return rgb @ LUMA.astype(np.float32), rgb.max(axis=2)


def detect_stars_robust(
    image: np.ndarray,
    nsigma: float = 6.0,
    psf_sigma: float = 1.2,
    mesh: int = 32,
    max_code: float | None = None,
    saturation: float | None = None,
    max_stars: int = 400,
    min_separation: float = 2.5,
    psf_fit: bool = False,
    gain: float | np.ndarray | None = None,
    columns: bool = False,
) -> Detections:
    """Stars in a real photograph: grey or RGB, any integer depth or float, any size (non-finite float pixels are sky).

    Steps: luminance; background and noise maps
    (:func:`~starnav.solve.background.background_map`);
    a matched Gaussian filter of ``psf_sigma`` px; peaks of the filtered image
    above ``nsigma`` times its local noise; the brightest peak wins within
    ``min_separation`` px (or within a saturated blob).  A peak is dropped as a
    hot pixel or cosmic ray when its brightest pixel holds more than
    ``HOT_PIXEL_SHARPNESS`` of its 3x3 sum or its minor-axis second moment is below
    ``MIN_MINOR_VARIANCE``.  Without ``psf_fit``, a single-pixel spike in a star's centroid window
    (a hot or warm pixel beside it, :func:`_repair_spikes`) is replaced by its neighbours' mean
    first.  Centroids are Gaussian-windowed (iterated), in the
    frames pixel convention (centre of the top-left pixel at (0.5, 0.5)); a
    saturated star takes the plain centroid of a window covering its plateau.
    ``flux`` is the background-subtracted window sum in units of ``max_code``
    (the file's largest code: 255 for 8-bit, 65535 for 16-bit, 4095 for 12-bit
    data, default from the dtype), ``peak`` the matched-filter SNR.  ``saturation``
    is the level (same units as the data) at or above which a pixel is clipped;
    default: the image maximum when at least 3 pixels reach it.  At most
    ``max_stars`` detections, brightest first.

    ``psf_fit``: refine every centroid by a weighted least-squares fit of a
    pixel-integrated Gaussian of ``psf_sigma`` (:func:`~starnav.solve.psffit.psf_fit_centroids`: no
    pixel-phase bias, near the Cramer-Rao bound at any SNR; saturated pixels and the
    columns they bloom along are left out, so a saturated star is fitted on its
    wings) and return each star's centroid 1-sigma in ``sigma``.  ``gain``: signal
    electrons per image unit (a number or an (H, W) map) for the stars' shot noise in
    the weights and sigmas; None: background noise only.  ``columns``: remove a
    per-column offset pattern (each column's median residual) before detecting.

    Speed: with ``psf_fit`` and ``columns`` off, ``psf_sigma >= SCREEN_MIN_PSF_SIGMA`` and
    both sides at least ``SCREEN_MIN_SIZE`` px, the matched filter and the background
    are evaluated only where a 2x2-binned screen of the frame lets a peak be
    (:func:`_screened_peaks`; 2.3x faster on 1024 px 12-bit frames).  The peaks are those of
    the whole-frame filter but for faint stars near the threshold that the screen misses and
    ties between neighbouring pixels: 9 of 20,565 detections differ on the 100 frames of
    ``bench/bench_solve_image.py``, none among any frame's brightest 60.
    Otherwise (and on frames of texture, where the screen passes too much) the whole
    frame is filtered: the results are those with the screen switched off, bit for bit.
    """
    raw = np.asarray(image)
    lum, chan_max = _as_luminance(raw)
    h, w = lum.shape
    if max_code is None:
        max_code = float(np.iinfo(raw.dtype).max) if np.issubdtype(raw.dtype, np.integer) else 1.0
    quantum = 1.0 if np.issubdtype(raw.dtype, np.integer) else 0.0
    at_top = None
    if saturation is None:
        top = float(chan_max.max()) if chan_max.size else 0.0
        at_top = chan_max >= top
        saturation = top if np.count_nonzero(at_top) >= 3 else math.inf
    empty = np.zeros(0)
    none = Detections(empty, empty, empty, empty, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
    if h < 8 or w < 8:
        return none
    gn = kernel_noise_gain(psf_sigma)
    codes = raw if raw.ndim == 2 else None
    found = grids = None
    if not (psf_fit or columns) and psf_sigma >= SCREEN_MIN_PSF_SIGMA and min(h, w) >= SCREEN_MIN_SIZE:
        grids = background_grids(lum, mesh, quantum, codes)
        bg_grid, noise_grid = _Bilinear(grids[0], grids[2]), _Bilinear(grids[1], grids[2])
        found = _screened_peaks(lum, bg_grid, noise_grid, psf_sigma, nsigma)
    if found is not None:  # the matched filter evaluated near the screened blocks only
        cand, strength_all = found
        resid = noise = None

        def resid_at(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
            return lum[rr, cc] - bg_grid.at(rr, cc).astype(np.float32)

        def noise_at(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
            return np.maximum(noise_grid.at(rr, cc).astype(np.float32), np.float32(1e-12))

        r0, c0 = np.divmod(cand, w)
        strength = strength_all
    else:  # the whole frame: full background, noise and filtered images
        bg, noise = maps_from_grids(*grids, lum.shape) if grids is not None else background_map(lum, mesh, quantum, codes)
        if columns:  # fixed column offsets (a CMOS readout's): each column's median residual, stars being few
            lum = lum - np.median(lum - bg, axis=0)[None, :].astype(np.float32)
            bg, noise = background_map(lum, mesh, quantum)
        resid = lum - bg
        filt = gaussian_filter(resid, psf_sigma)
        snr = filt / (noise * np.float32(gn))
        cand = np.flatnonzero(snr.ravel() > nsigma)
        if cand.size == 0:
            return none
        r0, c0 = np.divmod(cand, w)
        fv = filt.ravel()
        is_max = np.ones(cand.size, dtype=bool)
        for dr, dc in _NEIGHBOURS_8:
            rr, cc = np.clip(r0 + dr, 0, h - 1), np.clip(c0 + dc, 0, w - 1)
            is_max &= fv[cand] >= fv[rr * w + cc]
        is_max &= (r0 >= 2) & (r0 < h - 2) & (c0 >= 2) & (c0 < w - 2)  # the filter's edge padding is correlated noise
        r0, c0 = r0[is_max], c0[is_max]
        strength = fv[r0 * w + c0]

        def resid_at(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
            return resid[rr, cc]

        def noise_at(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
            return noise[rr, cc]

    if r0.size == 0:
        return none
    order = np.argsort(-strength, kind="stable")[: 4 * max_stars]
    r0, c0, strength = r0[order], c0[order], strength[order]
    sat_pix = at_top if at_top is not None and saturation != math.inf else chan_max >= saturation
    # per peak: saturated blob size in a 21x21 box (few pixels in general)
    sat_r = np.zeros(r0.size)
    if sat_pix.any():
        near = np.zeros(r0.size, dtype=bool)  # only a plateau under the peak itself counts (not a clipped hot pixel nearby)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                near |= sat_pix[np.clip(r0 + dr, 0, h - 1), np.clip(c0 + dc, 0, w - 1)]
        for i in np.flatnonzero(near):
            box = sat_pix[max(0, r0[i] - 10):r0[i] + 11, max(0, c0[i] - 10):c0[i] + 11]
            sat_r[i] = math.sqrt(int(box.sum()) / math.pi)
    # non-maximum suppression, brightest first (greedy: a kept peak removes the fainter ones within its radius)
    radius = np.maximum(min_separation, sat_r * 1.5 + 1.0)
    keep = suppress(r0, c0, radius)
    r0, c0, sat_r, strength = r0[keep], c0[keep], sat_r[keep], strength[keep]
    # hot pixels and cosmic rays: shape tests on the raw residual around the brightest pixel
    hw = 2
    offs = np.arange(-hw, hw + 1)
    rr = np.clip(r0[:, None, None] + offs[None, :, None], 0, h - 1)
    cc = np.clip(c0[:, None, None] + offs[None, None, :], 0, w - 1)
    win = resid_at(rr, cc).astype(np.float64)
    inner = win[:, 1:4, 1:4]
    top = inner.reshape(len(r0), -1).max(axis=1)
    s3 = np.clip(inner, 0, None).reshape(len(r0), -1).sum(axis=1)
    sharp = np.where(s3 > 0, top / np.maximum(s3, 1e-30), 1.0)
    wpos = np.clip(win, 0, None)
    tot = np.maximum(wpos.sum(axis=(1, 2)), 1e-30)
    yy, xx = offs[None, :, None].astype(np.float64), offs[None, None, :].astype(np.float64)
    my = (wpos * yy).sum(axis=(1, 2)) / tot
    mx = (wpos * xx).sum(axis=(1, 2)) / tot
    vyy = (wpos * (yy - my[:, None, None]) ** 2).sum(axis=(1, 2)) / tot
    vxx = (wpos * (xx - mx[:, None, None]) ** 2).sum(axis=(1, 2)) / tot
    vxy = (wpos * (yy - my[:, None, None]) * (xx - mx[:, None, None])).sum(axis=(1, 2)) / tot
    minor = 0.5 * (vxx + vyy) - np.sqrt(0.25 * (vxx - vyy) ** 2 + vxy ** 2)
    saturated = sat_r > 0
    star = (sharp <= HOT_PIXEL_SHARPNESS) & (minor >= MIN_MINOR_VARIANCE)
    r0, c0, sat_r, strength, saturated = r0[star], c0[star], sat_r[star], strength[star], saturated[star]
    r0, c0, sat_r, strength, saturated = (a[:max_stars] for a in (r0, c0, sat_r, strength, saturated))
    n = r0.size
    if n == 0:
        return none
    # Gaussian-windowed centroids (XWIN-style, converges in a few steps for a Gaussian PSF)
    hw = max(2, int(math.ceil(2.5 * psf_sigma)))
    offs = np.arange(-hw, hw + 1)
    rr = np.clip(r0[:, None, None] + offs[None, :, None], 0, h - 1)
    cc = np.clip(c0[:, None, None] + offs[None, None, :], 0, w - 1)
    inside = ((r0[:, None, None] + offs[None, :, None]) == rr) & ((c0[:, None, None] + offs[None, None, :]) == cc)
    win = np.where(inside, resid_at(rr, cc), 0.0).astype(np.float64)
    noise_pk = noise_at(np.clip(r0, 0, h - 1), np.clip(c0, 0, w - 1))
    if not psf_fit:  # (the PSF fit weighs every pixel of the residual itself; its starting points stay as they were)
        win = _repair_spikes(win, noise_pk, max(SPIKE_RATIO, 2.0 * math.exp(0.5 / psf_sigma ** 2)))
    py, px = rr + 0.5, cc + 0.5
    yc, xc = r0 + 0.5, c0 + 0.5
    s2 = 2.0 * psf_sigma ** 2
    for _ in range(4):
        wgt = np.exp(-((py - yc[:, None, None]) ** 2 + (px - xc[:, None, None]) ** 2) / s2) * win
        sw = wgt.sum(axis=(1, 2))
        ok = sw > 0
        dy = np.where(ok, (wgt * (py - yc[:, None, None])).sum(axis=(1, 2)) / np.where(ok, sw, 1.0), 0.0)
        dx = np.where(ok, (wgt * (px - xc[:, None, None])).sum(axis=(1, 2)) / np.where(ok, sw, 1.0), 0.0)
        yc = yc + np.clip(2.0 * dy, -1.0, 1.0)
        xc = xc + np.clip(2.0 * dx, -1.0, 1.0)
    flux = win.sum(axis=(1, 2))
    npix = (win > nsigma * noise_pk[:, None, None]).sum(axis=(1, 2))
    for i in np.flatnonzero(saturated):
        rad = int(min(15, math.ceil(sat_r[i] * 1.5) + hw))
        ra, rb = max(0, r0[i] - rad), min(h, r0[i] + rad + 1)
        ca, cb = max(0, c0[i] - rad), min(w, c0[i] + rad + 1)
        gy, gx = np.mgrid[ra:rb, ca:cb]
        box = np.clip(resid_at(gy, gx).astype(np.float64), 0, None)
        s = box.sum()
        if s > 0:
            yc[i] = float((box * (gy + 0.5)).sum() / s)
            xc[i] = float((box * (gx + 0.5)).sum() / s)
            flux[i] = s
            npix[i] = int((box > 0).sum())
    sigma = None
    if psf_fit:
        sat_r_fit = np.where(saturated, sat_r, 0.0)
        xc, yc, sigma = psf_fit_centroids(resid, noise, xc, yc, psf_sigma, gain, sat_pix, sat_r_fit)
    snr_peak = strength / (noise_pk * gn)
    rank = np.argsort(-np.where(saturated, np.inf, 0.0) - flux, kind="stable")
    # brightest first: saturated stars, then by flux
    return Detections(col=xc[rank], row=yc[rank], flux=flux[rank] / max_code, peak=snr_peak[rank],
                      npix=npix[rank].astype(np.int64), saturated=saturated[rank],
                      sigma=None if sigma is None else sigma[rank])


def _repair_spikes(win: np.ndarray, noise: np.ndarray, ratio: float) -> np.ndarray:
    """Centroid windows with single-pixel spikes (hot or warm pixels, cosmic-ray hits beside a star) replaced.

    A pixel more than ``ratio`` times the largest of its 8 neighbours and more than
    ``SPIKE_NSIGMA`` noise sigmas above it cannot be part of the PSF (the caller passes twice a
    Gaussian's peak-to-neighbour ratio ``exp(1 / (2 sigma^2))``, at least ``SPIKE_RATIO``); it takes
    the mean of its 4 neighbours.  ``win`` is (N, K, K) residuals, ``noise`` the N windows' noise.
    Windows without spikes are returned unchanged.
    """
    n, k, _ = win.shape
    pad = np.pad(win, ((0, 0), (1, 1), (1, 1)), constant_values=-np.inf)
    near = np.full(win.shape, -np.inf)
    for dr, dc in _NEIGHBOURS_8:
        np.maximum(near, pad[:, 1 + dr:1 + dr + k, 1 + dc:1 + dc + k], out=near)
    spike = (win > ratio * np.maximum(near, 0.0)) & (win - near > SPIKE_NSIGMA * noise[:, None, None])
    if not spike.any():
        return win
    cross = np.where(np.isfinite(pad), pad, 0.0)
    mean4 = (cross[:, :-2, 1:-1] + cross[:, 2:, 1:-1] + cross[:, 1:-1, :-2] + cross[:, 1:-1, 2:]) / 4.0
    return np.where(spike, mean4, win)


def _screened_peaks(lum: np.ndarray, bg: _Bilinear, noise: _Bilinear, psf_sigma: float,
                    nsigma: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The matched-filter peaks of :func:`detect_stars_robust` found through a 2x2-binned screen.

    The frame is binned 2x2 and filtered at 0.6 of the PSF width (binned px, kernel cut at
    2.5 sigma); the
    blocks that are local maxima of that response (ties kept) with an SNR above
    ``SCREEN_FRACTION * nsigma`` (of the binned noise, white noise assumed: correlated
    noise only lets more blocks through) are then filtered at full resolution over
    the block and its 8 neighbours, with the kernel and the edge replication of
    :func:`~starnav.solve.gaussian.gaussian_filter`.  The filter acts on the luminance; the background (bilinear
    in the cells, so a symmetric filter leaves it unchanged) is subtracted after, as a
    plane through each patch for the peak test and exactly at the peaks.  A pixel is a
    peak when its response is at least that of its 8 neighbours, its SNR above
    ``nsigma`` and it lies 2 px from the edge or more, as on the whole frame.  Returns
    (flat indices in raster order, background-subtracted responses), or None when too
    many blocks pass (the caller filters the whole frame).
    """
    h, w = lum.shape
    hb, wb = h // 2, w // 2
    pairs = lum[0:2 * hb:2] + lum[1:2 * hb:2]  # whole rows first: contiguous reads
    binned = pairs[:, 0:2 * wb:2] + pairs[:, 1:2 * wb:2]
    kb, rb = _gauss_kernel(0.6 * psf_sigma, 2.5)  # the screen's kernel need not be the filter's
    fb = _gauss_folded(binned, kb, rb)
    # threshold at the block centres (pixel 2I + 0.5): 4 background levels + the screen's SNR in noise units
    # (the binned noise: 2 sigma, times the kernel's gain); both grids interpolate alike, so one combined grid
    k_noise = SCREEN_FRACTION * nsigma * 2.0 * float((kb.astype(np.float64) ** 2).sum())
    combined = _Bilinear(4.0 * bg.g[:-1, :-1] + k_noise * noise.g[:-1, :-1], bg.mesh)
    centre = 2.0 * np.arange(max(hb, wb)) + 0.5
    thr = combined.rows_cols(centre[:hb], centre[:wb])
    blocks = np.flatnonzero(fb > thr)
    if blocks.size > SCREEN_MAX_BLOCKS * hb * wb:
        return None
    if blocks.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
    # each passing block at full resolution: its 2x2 pixels and their neighbours (pixels 2I - 1 .. 2I + 2),
    # laid out (row, column, block) so that every step runs over all blocks at once
    bi, bj = np.divmod(blocks, wb)
    k, rad = _gauss_kernel(psf_sigma)
    span = 4 + 2 * rad  # pixels 2I - 1 - R .. 2I + 2 + R, edges replicated: the edge-padded frame from 2I
    runs = sliding_window_view(np.pad(lum, 1 + rad, mode="edge"), span, axis=1)  # every row's runs of span pixels
    patch = np.empty((span, span, bi.size), dtype=np.float32)  # (4 + 2R, 4 + 2R, M)
    for t in range(span):
        patch[t] = runs[2 * bi + t, 2 * bj].T
    vert = k[0] * patch[0:4]
    for t in range(1, 2 * rad + 1):
        vert += k[t] * patch[t:t + 4]
    filt = k[0] * vert[:, 0:4]
    for t in range(1, 2 * rad + 1):
        filt += k[t] * vert[:, t:t + 4]  # (4, 4, M), the tap order of gaussian_filter
    # the background as a plane through each patch (value at the block centre, slopes over 8 px)
    rc, cc = 2.0 * bi + 0.5, 2.0 * bj + 0.5
    n = bi.size
    at = bg.at(np.concatenate([rc, rc + 4.0, rc - 4.0, rc, rc]), np.concatenate([cc, cc, cc, cc + 4.0, cc - 4.0]))
    b0, gr, gc = at[:n], (at[n:2 * n] - at[2 * n:3 * n]) / 8.0, (at[3 * n:4 * n] - at[4 * n:]) / 8.0
    d = np.arange(4, dtype=np.float64) - 1.5
    plane = b0 + gr * d[:, None, None] + gc * d[None, :, None]
    resp = filt - plane.astype(np.float32)
    mid = resp[1:3, 1:3]
    peak = mid > -np.inf
    for dr, dc in _NEIGHBOURS_8:
        peak &= mid >= resp[1 + dr:3 + dr, 1 + dc:3 + dc]
    ii, jj, m = np.nonzero(peak)
    pr, pc = 2 * bi[m] + ii, 2 * bj[m] + jj
    inside = (pr >= 2) & (pr < h - 2) & (pc >= 2) & (pc < w - 2)
    pr, pc, m, ii, jj = pr[inside], pc[inside], m[inside], ii[inside], jj[inside]
    val = filt[ii + 1, jj + 1, m] - bg.at(pr, pc).astype(np.float32)
    nz = np.maximum(noise.at(pr, pc).astype(np.float32), np.float32(1e-12))
    ok = val / (nz * np.float32(kernel_noise_gain(psf_sigma))) > nsigma
    flat = pr[ok] * w + pc[ok]
    o = np.argsort(flat, kind="stable")  # raster order, as on the whole frame
    return flat[o], val[ok][o]
