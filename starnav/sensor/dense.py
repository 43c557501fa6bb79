"""The sensor model pass by pass over the whole image: :func:`apply_sensor_dense`, what
:func:`starnav.sensor.pipeline.apply_sensor` computes on the pixels that need it, for scenes lit
on most pixels, motion smear, a large optics PSF (by FFT) and backgrounds above the full well.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from starnav.sensor.detector import bloom, cosmic_rays, dead_mask, shot_exact
from starnav.sensor.model import Sensor
from starnav.sensor.optics import SeparableStray, convolve, motion_smear, psf_kernel, vignetting_for, vignetting_map
from starnav.sensor.rng import normal_field


def apply_sensor_dense(signal: np.ndarray, sensor: Sensor, zero_point_mag: float, fov_deg: float, rng: np.random.Generator,
                       patterns: dict[str, np.ndarray] | None = None, stray: "np.ndarray | SeparableStray | None" = None,
                       cosmic: np.ndarray | None = None, camera: Any = None) -> np.ndarray:
    """:func:`starnav.sensor.pipeline.apply_sensor` pass by pass over the whole image (for dense scenes and backgrounds above the
    full well)."""
    if isinstance(stray, SeparableStray):
        stray = stray.dense()
    h, w = signal.shape
    if camera is not None and (camera.width, camera.height) != (w, h):
        raise ValueError(f"camera {camera.name} is {camera.width}x{camera.height} px, the image {w}x{h}")
    img = np.asarray(signal, dtype=np.float32)
    kernel = psf_kernel(sensor)
    if kernel is not None:
        img = convolve(img, kernel)
    if any(sensor.rate_deg_s):
        img = motion_smear(img, sensor.rate_deg_s, sensor.exposure_s, fov_deg, camera)
    lam = img * np.float32(sensor.electrons_per_unit(zero_point_mag))  # expected photo-electrons of the scene
    vig = vignetting_map(sensor, w, fov_deg) if camera is None else vignetting_for(sensor, camera)
    if vig is not None:
        lam *= vig
    gain_map = None
    if sensor.prnu > 0 and patterns is not None:
        gain_map = np.maximum(1.0 + np.float32(sensor.prnu) * patterns["prnu"], 0.0)
        lam *= gain_map
    # the smooth background: stray light (through the PRNU), dark current (DSNU, hot pixels)
    dark = np.float32(sensor.dark_e_s * sensor.exposure_s)
    if patterns is not None and sensor.dsnu > 0:
        bg = np.maximum(dark * (1.0 + np.float32(sensor.dsnu) * patterns["dsnu"]), 0.0)
    else:
        bg = np.full((h, w), dark, dtype=np.float32)
    if stray is not None:
        bg += stray * gain_map if gain_map is not None else stray
    if patterns is not None and sensor.hot_fraction > 0:
        hot = patterns["hot"] < sensor.hot_fraction
        bg[hot] += np.float32(sensor.hot_dark_e_s * sensor.exposure_s)
    np.clip(lam, 0.0, None, out=lam)
    dead = dead_mask(sensor, patterns, h, w)
    read2 = np.float32(sensor.read_noise_e) ** 2
    # shot noise: exact Poisson where a Gaussian would drop a skewness above SKEW_MAX (starnav.sensor.detector.shot_exact); elsewhere
    # the scene's shot noise is drawn with the background's and the read noise as one Gaussian of the same mean and
    # variance (Poisson(a + b) = Poisson(a) + Poisson(b))
    if dead is not None:  # a dead pixel collects nothing
        lam[dead] = 0.0
        bg[dead] = 0.0
    lit = shot_exact(lam.ravel(), (bg + read2).ravel(), float(read2))
    faint = lam.copy()
    faint.flat[lit] = 0.0
    bg += faint
    e = bg.copy()
    if lit.size:
        e.flat[lit] += rng.poisson(lam.flat[lit]).astype(np.float32)
    cr = cosmic_rays(rng, sensor, w, h) if cosmic is None else cosmic  # ``cosmic``: a given hit map (e-) instead of a draw
    if cr is not None:
        e += cr
    if sensor.blooming:
        e = bloom(e, sensor.full_well_e)
    else:
        np.minimum(e, np.float32(sensor.full_well_e), out=e)
    var = bg
    if sensor.read_noise_e > 0:
        var += read2
    var[e >= np.float32(sensor.full_well_e)] = read2  # at the full well: its shot noise went into the spill, only the read noise left
    if dead is not None:
        e[dead] = 0.0
        var[dead] = read2  # a dead pixel collects nothing: read noise only
    if sensor.read_noise_e > 0 or np.any(var > 0):
        e += normal_field(rng, h * w)[0].reshape(h, w) * np.sqrt(var)
    adu = e * np.float32(1.0 / sensor.gain_e_per_adu)
    adu += np.float32(sensor.bias_adu)
    if patterns is not None and sensor.column_offset_adu > 0:
        adu += np.float32(sensor.column_offset_adu) * patterns["column"][None, :]
    np.rint(adu, out=adu)
    np.clip(adu, 0, sensor.adc_max, out=adu)
    return adu.astype(np.uint16)
