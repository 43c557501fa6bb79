"""The solver's detector for a dataset's sensor: calibrate a frame back to the renderer's linear unit, detect, reject non-stellar spots."""

from __future__ import annotations

import numpy as np

from starnav.config import GenConfig
from starnav.errors import ConfigError
from starnav.sensor.calibration import calibrated_linear, effective_psf_sigma, psf_centroid_offset
from starnav.sensor.render import base_sensor, camera_psf_sigma, electrons_per_unit_map, frame_camera, rig_of, sensor_active, simple_pinhole


def detect_for_config(config: GenConfig, image: np.ndarray, camera: str | None = None):
    """Stars in one camera's image as :func:`starnav.solve.solver.load_linear` returns it, for the dataset's sensor.

    Ideal sensor: the plain detector (``detect(image)``).  A sensor: the image is taken back to ADU
    (``--raw`` frames by inverting the sRGB decode of their uint16 codes), calibrated to the
    renderers' linear unit with the nominal sensor (bias, gain, electrons per unit,
    vignetting flat field of the frame's own rig camera) and searched by
    :func:`starnav.solve.robust.detect_stars_robust` (background mesh, matched filter with the
    camera's PSF, hot-pixel and cosmic-ray rejection by shape); the centroids are corrected by the optics'
    PSF kernel's own centroid offset (a kernel that is not exactly symmetric moves every star).  ``camera``: the rig camera's
    name (default: found by the image size, :func:`frame_camera`).
    """
    from starnav.solve.detect import detect

    if not sensor_active(config):
        return detect(image, "plain")
    sensor = base_sensor(config)
    img = np.asarray(image, dtype=np.float64)
    grey = img[..., 0] if img.ndim == 3 else img
    model = frame_camera(config, grey.shape, camera)
    if model is None and grey.shape[0] != grey.shape[1]:
        raise ConfigError(f"--sensor: a {grey.shape[1]}x{grey.shape[0]} px frame matches no camera of rig {rig_of(config).name}")
    if model is not None and simple_pinhole(model) and model.hfov_deg == config.fov_deg:
        model = None  # the seed's square cameras: the square-image calibration
    if config.raw:
        from starnav.io.imaging import srgb_encode

        adu = np.rint(srgb_encode(grey) * 65535.0)
    else:
        adu = grey * sensor.adc_max
    lin = calibrated_linear(adu, sensor, config.zero_point_mag, config.fov_deg, model)
    saturation = float((sensor.adc_max - 0.5 - sensor.bias_adu) * sensor.gain_e_per_adu / sensor.electrons_per_unit(config.zero_point_mag))
    saturation = min(saturation, sensor.full_well_e / sensor.electrons_per_unit(config.zero_point_mag))
    psf = effective_psf_sigma(sensor, config.psf_sigma if model is None else camera_psf_sigma(config, model))
    gain = electrons_per_unit_map(sensor, config.zero_point_mag, config.fov_deg, lin.shape[0], model)
    det = detect(lin, "robust", nsigma=5.0, psf_sigma=psf, max_code=1.0, saturation=saturation * 0.98,
                 psf_fit=True, gain=gain, columns=sensor.column_offset_adu > 0)
    det = reject_non_stellar(det, lin, psf, smeared=any(sensor.rate_deg_s))
    return unshift(det, *psf_centroid_offset(sensor))


def unshift(det, dcol: float, drow: float):
    """Detections with the optics' PSF centroid offset (:func:`starnav.sensor.calibration.psf_centroid_offset`) taken off."""
    if (dcol == 0.0 and drow == 0.0) or len(det) == 0:
        return det
    from dataclasses import replace

    return replace(det, col=det.col - dcol, row=det.row - drow)


SHAPE_NSIGMA = 2.5
"""Pixels below this many background sigmas are left out of the shape moments."""


MIN_SHAPE_RATIO = 0.35
"""A star's minor-axis second moment is at least this share of the PSF's (sigma^2 + 1/12); a cosmic-ray track's is less."""


MAX_ELONGATION = 3.0
"""...and its major axis at most this many times its minor (unless saturated or smeared by motion)."""


def reject_non_stellar(det, lin: np.ndarray, psf_sigma: float, smeared: bool = False):
    """Drop detections whose 5x5 second moments are narrower or more elongated than the PSF: cosmic-ray tracks, hot pairs.

    The moments are taken on the background-subtracted image (clipped at 0), flux-weighted,
    about the detection's own centroid, on pixels above SHAPE_NSIGMA background sigmas.  Saturated
    detections (bloomed columns) are kept; those within 2 px of the border (no full window) are dropped.
    """
    from starnav.solve.background import background_map
    from starnav.solve.detections import Detections

    if len(det) == 0:
        return det
    bg, noise = background_map(lin.astype(np.float32), 32, 0.0)
    resid = lin - bg
    resid = np.where(resid > SHAPE_NSIGMA * noise, resid, 0.0)  # noise pixels would round every track
    h, w = resid.shape
    offs = np.arange(-2, 3)
    r0 = np.floor(det.row).astype(np.int64)
    c0 = np.floor(det.col).astype(np.int64)
    rr = np.clip(r0[:, None, None] + offs[None, :, None], 0, h - 1)
    cc = np.clip(c0[:, None, None] + offs[None, None, :], 0, w - 1)
    win = resid[rr, cc].astype(np.float64)
    tot = np.maximum(win.sum(axis=(1, 2)), 1e-30)
    y, x = rr + 0.5, cc + 0.5
    my = (win * y).sum(axis=(1, 2)) / tot
    mx = (win * x).sum(axis=(1, 2)) / tot
    vyy = (win * (y - my[:, None, None]) ** 2).sum(axis=(1, 2)) / tot
    vxx = (win * (x - mx[:, None, None]) ** 2).sum(axis=(1, 2)) / tot
    vxy = (win * (y - my[:, None, None]) * (x - mx[:, None, None])).sum(axis=(1, 2)) / tot
    half, diff = 0.5 * (vxx + vyy), np.sqrt(0.25 * (vxx - vyy) ** 2 + vxy ** 2)
    minor, major = half - diff, half + diff
    ref = psf_sigma ** 2 + 1.0 / 12.0
    ok = (minor >= MIN_SHAPE_RATIO * ref) & (r0 >= 2) & (r0 < h - 2) & (c0 >= 2) & (c0 < w - 2)  # a cut window has no shape
    if not smeared:
        ok &= major <= MAX_ELONGATION * np.maximum(minor, 1e-9)
    ok |= det.saturated
    return Detections(col=det.col[ok], row=det.row[ok], flux=det.flux[ok], peak=det.peak[ok], npix=det.npix[ok],
                      saturated=det.saturated[ok], sigma=None if det.sigma is None else det.sigma[ok])
