"""The sensor model's glue to the generator, the solver and the observability report.

* :func:`render_pair_with_sensor`: the dense branch of every engine.  The reference
  renderer hands over its unclipped linear planes; a Blender engine renders linear
  EXRs to temporary files that are read back.  Then :func:`starnav.sensor.apply_sensor`
  makes the ADU frame, written as a grey PNG of the sRGB encoding of ADU / (2^bits - 1)
  (8 or 16 bits, ``--png16``), or with ``--raw`` the ADU themselves as a uint16 grey PNG;
  ``--exr`` adds the same values as float32 (linear ADU / full scale, or ADU with --raw).
* :func:`check_config`, :func:`sensor_manifest`, :func:`write_sidecar`: options, the
  shard JSON's record, the per-shard CSV of the randomised draws
  (``labels/sensor_{offset:07d}.csv``; the ``sensor_`` prefix keeps it out of the label
  CSV glob ``[0-9]*.csv``).
* :func:`detect_for_config`: the solver's detector for a dataset's sensor.
* :func:`star_sigma_for`: per-star centroid noise for ``starnav observe --sensor``.

Pure numpy (OpenEXR only when an EXR is touched).
"""

from __future__ import annotations

import csv
import io
import math
import tempfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from starnav.config import ConfigError, GenConfig
from starnav.sensor import (BUILTIN, Randomization, Sensor, apply_sensor, calibrated_linear, draw_sensor, effective_psf_sigma,
                            fixed_patterns, frame_rng, list_sensors, load_randomization, load_sensor, stray_light, centroid_crb_px,
                            vignetting_map,
                            MISSING_STREAM)

LUMA = np.array([0.2126, 0.7152, 0.0722])


def sensor_active(config: GenConfig) -> bool:
    """True when the configuration asks for a sensor model (anything but the ideal sensor without randomisation)."""
    return getattr(config, "sensor", "ideal") != "ideal" or getattr(config, "randomize", None) is not None


def base_sensor(config: GenConfig) -> Sensor:
    """The configured (nominal) sensor; ConfigError in one line."""
    return load_sensor(getattr(config, "sensor", "ideal"))


_RAND: dict[tuple[str, str], Randomization] = {}


def randomization_for(config: GenConfig) -> Randomization | None:
    """The configured randomisation, or None."""
    path = getattr(config, "randomize", None)
    if path is None:
        return None
    key = (path, getattr(config, "sensor", "ideal"))
    if key not in _RAND:
        _RAND[key] = load_randomization(path, base_sensor(config))
    return _RAND[key]


def check_config(config: GenConfig) -> None:
    """Validate --sensor, --randomize and --raw together; ConfigError in one line."""
    sensor = base_sensor(config)
    rand = randomization_for(config)
    if rand is not None and sensor.ideal:
        raise ConfigError("--randomize needs a physical --sensor to draw around (e.g. --sensor startracker), not ideal")
    if getattr(config, "raw", False) and sensor.ideal:
        raise ConfigError("--raw needs a --sensor other than ideal (the ideal sensor has no counts)")


def maybe_list_sensors(argv: Sequence[str], out=print) -> bool:
    """Print the built-in sensors (one a line, name first) when argv asks for ``--sensor list``; True if it did."""
    args = list(argv)
    for k, a in enumerate(args):
        if (a == "--sensor" and k + 1 < len(args) and args[k + 1] == "list") or a == "--sensor=list":
            for line in list_sensors():
                out(line)
            return True
    return False


def sensor_manifest(config: GenConfig) -> dict[str, Any]:
    """What the shard JSON records: the sensor's name, its resolved parameters, the randomisation ranges, the output mode."""
    sensor = base_sensor(config)
    rand = randomization_for(config)
    return {
        "name": sensor.name,
        "parameters": sensor.params(),
        "electrons_per_unit": None if sensor.ideal else sensor.electrons_per_unit(config.zero_point_mag),
        "randomize": None if rand is None else {"file": rand.path, "ranges": rand.table()},
        "raw": bool(getattr(config, "raw", False)),
    }


def sidecar_path(out: Path, offset: int) -> Path:
    """The per-shard CSV of the drawn sensor parameters."""
    return Path(out) / "labels" / f"sensor_{offset:07d}.csv"


def write_sidecar(config: GenConfig) -> Path | None:
    """Write the drawn sensor parameters of every sample of the shard (the draws depend on (seed, index) only)."""
    rand = randomization_for(config)
    if rand is None:
        return None
    from starnav.dataset import write_text_atomic

    base = base_sensor(config)
    keys = sorted(rand.ranges)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["index"] + keys)
    for index in range(config.offset, config.offset + config.n):
        _, drawn = draw_sensor(base, rand, config.seed, index)
        w.writerow([index] + [repr(drawn[k]) if isinstance(drawn[k], float) else drawn[k] for k in keys])
    path = sidecar_path(Path(config.out), config.offset)
    write_text_atomic(path, buf.getvalue())
    return path


def sample_sensor(config: GenConfig, index: int) -> Sensor:
    """The sensor of one sample: the nominal one, with the randomised keys drawn for (seed, index)."""
    return draw_sensor(base_sensor(config), randomization_for(config), config.seed, index)[0]


# ---------------------------------------------------------------- sky-side effects: missing and false stars

_MISSING: dict[tuple[int, int, float], np.ndarray] = {}


def missing_stars(sky: Any, seed: int, fraction: float) -> np.ndarray:
    """Indices of the catalogue stars this sensor never records (the same stars in every frame of a dataset)."""
    key = (int(seed), len(sky), float(fraction))
    if key not in _MISSING:
        u = np.random.default_rng([MISSING_STREAM, int(seed)]).random(len(sky))
        _MISSING[key] = np.flatnonzero(u < fraction)
    return _MISSING[key]


def sky_effects(lum: np.ndarray, sensor: Sensor, config: GenConfig, sky: Any, pose: Any, camera: str,
                rng: np.random.Generator) -> np.ndarray:
    """Remove the missing stars' light and add false stars (debris glints) to a linear luminance image (W, W)."""
    from starnav.reference import splat

    w = lum.shape[0]
    if sensor.missing_star_fraction > 0 and sky is not None:
        from starnav.frames import apparent_directions, project

        idx = missing_stars(sky, config.seed, sensor.missing_star_fraction)
        if idx.size:
            try:
                dirs = apparent_directions(sky.unit[idx], sky.distance[idx], pose.position)
                col, row, inside = project(dirs, pose.yaw_deg, camera, w, config.fov_deg, margin=4 * config.psf_sigma + 2)
            except (ValueError, KeyError, TypeError):  # a rig camera the seed projection does not know
                inside = np.zeros(0, dtype=bool)
            if inside.any():
                sel = idx[inside]
                planes = splat(col[inside], row[inside], sky.flux[sel], sky.rgb[sel], w, config.psf_sigma)
                lum = np.clip(lum - (LUMA @ planes).reshape(w, w).astype(np.float32), 0.0, None)
    if sensor.false_stars > 0:
        n = int(rng.poisson(sensor.false_stars))
        if n:
            col, row = rng.uniform(0, w, n), rng.uniform(0, w, n)
            mag = rng.uniform(sensor.false_star_mag[0], sensor.false_star_mag[1], n)
            flux = 10.0 ** (-0.4 * (mag - config.zero_point_mag))
            planes = splat(col, row, flux, np.ones((n, 3)), w, config.psf_sigma)
            lum = lum + planes[0].reshape(w, w).astype(np.float32)
    return lum


def sun_in_image(pose: Any, camera: str) -> tuple[tuple[float, float] | None, float]:
    """Unit image direction (d col, d row) toward the Sun and the Sun's angle from the boresight in degrees."""
    from starnav.frames import camera_axes

    p = np.asarray(pose.position, dtype=np.float64)
    r = float(np.linalg.norm(p))
    if r == 0.0:
        return None, 0.0
    s = -p / r
    try:
        right, up, fwd = camera_axes(pose.yaw_deg, camera)
    except (ValueError, KeyError, TypeError):
        return None, 90.0
    dc, dr = float(s @ right), float(-(s @ up))
    norm = math.hypot(dc, dr)
    off = math.degrees(math.acos(max(-1.0, min(1.0, float(s @ fwd)))))
    return ((dc / norm, dr / norm) if norm > 0 else None), off


def sensor_frame(lum: np.ndarray, config: GenConfig, sensor: Sensor, pose: Any, camera: str, sky: Any = None) -> np.ndarray:
    """The ADU frame (W, W) uint16 of one camera's linear luminance image, seeded by (seed, index, camera)."""
    rng = frame_rng(config.seed, pose.index, camera)
    w = lum.shape[0]
    lum = sky_effects(np.asarray(lum, dtype=np.float32), sensor, config, sky, pose, camera, rng)
    direction, off = sun_in_image(pose, camera)
    stray = stray_light(sensor, w, direction, off, config.fov_deg)
    return apply_sensor(lum, sensor, config.zero_point_mag, config.fov_deg, rng, fixed_patterns(config.seed, camera, w), stray)


_TABLES: dict[tuple[int, int], np.ndarray] = {}


def _encode_table(adc_max: int, depth: int) -> np.ndarray:
    """The sRGB code (8 or 16 bits) of every ADU value 0..adc_max as linear ADU / adc_max."""
    from starnav.imaging import quantise, srgb_encode

    key = (adc_max, depth)
    if key not in _TABLES:
        _TABLES[key] = quantise(srgb_encode(np.arange(adc_max + 1, dtype=np.float64) / adc_max), depth)
    return _TABLES[key]


def encode_frame(adu: np.ndarray, sensor: Sensor, config: GenConfig) -> tuple[bytes, np.ndarray]:
    """(PNG bytes, EXR float image (W, W, 3)) of an ADU frame, as the configuration asks (developed or --raw)."""
    from starnav.pngio import png_from_scanlines

    h, w = adu.shape
    if getattr(config, "raw", False):
        pixels = adu.astype(np.uint16)
        depth = 16
        exr = np.repeat(adu.astype(np.float32)[..., None], 3, axis=2) if config.exr else None
    else:
        depth = 16 if config.png16 else 8
        pixels = _encode_table(sensor.adc_max, depth)[adu]  # sRGB codes of ADU / full scale, by table
        exr = np.repeat((adu.astype(np.float32) / np.float32(sensor.adc_max))[..., None], 3, axis=2) if config.exr else None
    if depth == 16:
        body = pixels.astype(">u2").view(np.uint8).reshape(h, 2 * w)
    else:
        body = pixels.reshape(h, w)
    scan = np.zeros((h, 1 + body.shape[1]), dtype=np.uint8)
    scan[:, 1:] = body
    return png_from_scanlines(scan, w, depth, colour_type=0), exr


def linear_luminance(renderer: Any, pose: Any, camera: str, config: GenConfig, tmpdir: Path | None) -> np.ndarray:
    """One camera's unclipped linear luminance (W, W): the reference renderer's planes, or a Blender engine's EXR."""
    w = config.resolution
    if hasattr(renderer, "render_lit"):  # the sparse pixels the stars reach, straight to luminance
        lit, values = renderer.render_lit(pose, camera)
        lum = np.zeros(w * w, dtype=np.float32)
        lum[lit] = LUMA @ values
        return lum.reshape(w, w)
    if hasattr(renderer, "render_planes"):
        planes = renderer.render_planes(pose, camera)
        return (LUMA @ planes.reshape(3, -1)).reshape(w, w).astype(np.float32)
    raise RuntimeError("engine without render_planes")  # Blender engines: see render_pair_with_sensor


def render_pair_with_sensor(renderer: Any, config: GenConfig, pose: Any, paths: dict[tuple[str, str], Path]) -> None:
    """Render every requested camera through the sample's sensor and write its files atomically."""
    from starnav.dataset import atomic_file
    from starnav.imaging import read_exr, write_exr

    sensor = sample_sensor(config, pose.index)
    cameras = list(dict.fromkeys(cam for cam, _ in paths))
    sky = getattr(renderer, "sky", None)
    lums: dict[str, np.ndarray] = {}
    if hasattr(renderer, "render_planes"):
        for camera in cameras:
            lums[camera] = linear_luminance(renderer, pose, camera, config, None)
    else:  # a Blender engine: its linear output via temporary EXRs (Blender clips nothing in EXR)
        with tempfile.TemporaryDirectory(prefix="starnav-sensor-") as tmp:
            tmp_paths = {(camera, "exr"): Path(tmp) / f"{camera}.exr" for camera in cameras}
            renderer.render_pair(pose, tmp_paths)
            for camera in cameras:
                lums[camera] = (read_exr(tmp_paths[(camera, "exr")]).astype(np.float64) @ LUMA).astype(np.float32)
    for camera in cameras:
        adu = sensor_frame(lums[camera], config, sensor, pose, camera, sky)
        png, exr = encode_frame(adu, sensor, config)
        with atomic_file(paths[(camera, "png")]) as tmp_file:
            tmp_file.write_bytes(png)
        if (camera, "exr") in paths:
            with atomic_file(paths[(camera, "exr")]) as tmp_file:
                write_exr(tmp_file, exr)


# ---------------------------------------------------------------- solver and observability

def detect_for_config(config: GenConfig, image: np.ndarray):
    """Stars in one camera's image as :func:`starnav.solve.load_linear` returns it, for the dataset's sensor.

    Ideal sensor: the plain detector (today's).  A sensor: the image is taken back to ADU
    (``--raw`` frames by inverting the sRGB decode of their uint16 codes), calibrated to the
    renderers' linear unit with the nominal sensor (bias, gain, electrons per unit,
    vignetting flat field) and searched by :func:`starnav.detect.detect_stars_robust`
    (background mesh, matched filter, hot-pixel and cosmic-ray rejection by shape).
    """
    from starnav.detect import detect_stars, detect_stars_robust

    if not sensor_active(config):
        return detect_stars(image)
    sensor = base_sensor(config)
    img = np.asarray(image, dtype=np.float64)
    grey = img[..., 0] if img.ndim == 3 else img
    if getattr(config, "raw", False):
        from starnav.imaging import srgb_encode

        adu = np.rint(srgb_encode(grey) * 65535.0)
    else:
        adu = grey * sensor.adc_max
    lin = calibrated_linear(adu, sensor, config.zero_point_mag, config.fov_deg)
    saturation = float((sensor.adc_max - 0.5 - sensor.bias_adu) * sensor.gain_e_per_adu / sensor.electrons_per_unit(config.zero_point_mag))
    saturation = min(saturation, sensor.full_well_e / sensor.electrons_per_unit(config.zero_point_mag))
    psf = effective_psf_sigma(sensor, config.psf_sigma)
    gain = electrons_per_unit_map(sensor, config.zero_point_mag, config.fov_deg, lin.shape[0])
    det = detect_stars_robust(lin, nsigma=5.0, psf_sigma=psf, max_code=1.0, saturation=saturation * 0.98,
                              psf_fit=True, gain=gain, columns=sensor.column_offset_adu > 0)
    return reject_non_stellar(det, lin, psf, smeared=any(sensor.rate_deg_s))


def electrons_per_unit_map(sensor: Sensor, zero_point_mag: float, fov_deg: float, width: int) -> float | np.ndarray:
    """Signal electrons per unit of the calibrated linear image at each pixel (vignetting lowers it off axis)."""
    epu = sensor.electrons_per_unit(zero_point_mag)
    vig = vignetting_map(sensor, width, fov_deg)
    return epu if vig is None else epu * np.maximum(vig, 1e-3)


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
    from starnav.detect import Detections, background_map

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


class StarSigma(np.ndarray):
    """Per-catalogue-star centroid bound (px, per axis) on the optical axis, with :meth:`at` for a star's place in the image.

    An ndarray (one value per catalogue star, inf where undetectable) so callers that
    only want a typical figure keep working; :func:`starnav.observe.pose_observability`
    calls :meth:`at` with each visible star's pixel position, where vignetting has cut
    its signal.
    """

    def __new__(cls, values: np.ndarray, electrons: np.ndarray, sensor: Sensor, psf_sigma: float, width: int, fov_deg: float):
        obj = np.asarray(values, dtype=np.float64).view(cls)
        obj.electrons, obj.sensor, obj.psf_sigma, obj.width, obj.fov_deg = electrons, sensor, psf_sigma, width, fov_deg
        return obj

    def __array_finalize__(self, obj):
        for k in ("electrons", "sensor", "psf_sigma", "width", "fov_deg"):
            setattr(self, k, getattr(obj, k, None))

    def at(self, pixels: np.ndarray, stars: np.ndarray) -> np.ndarray:
        """Bounds (px) of the catalogue stars ``stars`` (a mask or indices) at pixels (n, 2) of (col, row)."""
        e = np.asarray(self.electrons)[stars]
        vig = vignetting_map(self.sensor, self.width, self.fov_deg)
        if vig is not None and len(e):
            c = np.clip(np.asarray(pixels[:, 0]).astype(np.int64), 0, self.width - 1)
            r = np.clip(np.asarray(pixels[:, 1]).astype(np.int64), 0, self.width - 1)
            e = e * vig[r, c]
        return centroid_crb_px(self.sensor, e, self.psf_sigma)


def star_sigma_for(config: GenConfig, sky: Any) -> np.ndarray | None:
    """Per-star centroid bound (px, per axis) of every catalogue star under the configured sensor; None for ideal.

    The Cramer-Rao bound of a fitted star (:func:`starnav.sensor.centroid_crb_px`: shot,
    dark, read, ADC and DSNU noise, saturation), a :class:`StarSigma` whose ``at`` method
    also applies the vignetting at each star's place in the image.
    """
    if not sensor_active(config):
        return None
    sensor = base_sensor(config)
    psf = effective_psf_sigma(sensor, config.psf_sigma)
    electrons = np.asarray(sensor.star_electrons(np.asarray(sky.mag, dtype=np.float64)), dtype=np.float64)
    return StarSigma(centroid_crb_px(sensor, electrons, psf), electrons, sensor, psf, config.resolution, config.fov_deg)


__all__ = ["BUILTIN", "check_config", "detect_for_config", "maybe_list_sensors", "render_pair_with_sensor",
           "sensor_active", "sensor_manifest", "star_sigma_for", "write_sidecar"]
