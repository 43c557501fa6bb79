"""The sensor model's glue to the generator, the solver and the observability report.

* :func:`render_pair_with_sensor`: the dense branch of every engine.  The reference
  renderer hands over its unclipped linear planes; a Blender engine renders linear
  EXRs to temporary files that are read back.  Then :func:`starnav.sensor.pipeline.apply_sensor`
  makes the ADU frame, written as a grey PNG of the sRGB encoding of ADU / (2^bits - 1)
  (8 or 16 bits, ``--png16``), or with ``--raw`` the ADU themselves as a uint16 grey PNG;
  ``--exr`` adds the same values as float32 (linear ADU / full scale, or ADU with --raw).
* :func:`check_config`, :func:`sensor_manifest`, :func:`write_sidecar`: options, the
  shard JSON's record, the per-shard CSV of the randomised draws
  (``labels/sensor_{offset:07d}.csv``; the ``sensor_`` prefix keeps it out of the label
  CSV glob ``[0-9]*.csv``).
* :func:`detect_for_config`: the solver's detector for a dataset's sensor.
* :func:`star_sigma_for`: per-star centroid noise for ``starnav observe --sensor``.

Any rig (reference engine): each camera of the rig (:class:`starnav.geometry.frames.CameraModel`)
has its own size, field of view, lens and PSF sigma, which set its vignetting (cos^4 of the
true off-axis angle through the lens), motion smear, stray light, the Sun's side (its axes
under the pose's attitude), missing and false stars, fixed-pattern maps (keyed by seed and
camera name, in its size) and, on the solver's side, its flat field, matched filter and
centroid bound.  The seed rig under a yaw attitude keeps the square-image code path, so
its frames are those of the seed's square cameras, pixel for pixel.  The electrons per unit of signal are the
sensor's (aperture, transmission, QE, band, exposure) behind every camera alike.

Pure numpy (OpenEXR only when an EXR is touched; a renderer with its own ``read_exr`` and
``write_exr``, as the Blender engines have, reads and writes its EXRs itself: Blender's Python has no OpenEXR).
"""

from __future__ import annotations

import csv
import io
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from starnav.config import GenConfig
from starnav.errors import ConfigError
from starnav.io.imaging import LUMA
from starnav.render.engines import InMemoryRenderer
from starnav.sensor.calibration import centroid_crb_px, effective_psf_sigma
from starnav.sensor.model import BUILTIN, Sensor, load_sensor
from starnav.sensor.optics import stray_factors, stray_factors_for, vignetting_for, vignetting_map
from starnav.sensor.pipeline import apply_sensor
from starnav.sensor.randomize import Randomization, draw_sensor, load_randomization
from starnav.sensor.rng import MISSING_STREAM, fixed_patterns, frame_rng
from starnav.sensor.sparse import NO_PIXELS, PixelValues, SparseImage, apply_pixel_changes

NOISY_DEFLATE = "huffman"
"""The deflate strategy of sensor frames (:func:`starnav.io.png.deflate`): noise in every pixel leaves no runs to match."""


def sensor_active(config: GenConfig) -> bool:
    """True when the configuration asks for a sensor model (anything but the ideal sensor without randomisation)."""
    return config.sensor != "ideal" or config.randomize is not None


def base_sensor(config: GenConfig) -> Sensor:
    """The configured (nominal) sensor; ConfigError in one line."""
    return load_sensor(config.sensor)


_RAND: dict[tuple[str, str], Randomization] = {}


def randomization_for(config: GenConfig) -> Randomization | None:
    """The configured randomisation, or None."""
    path = config.randomize
    if path is None:
        return None
    key = (path, config.sensor)
    if key not in _RAND:
        _RAND[key] = load_randomization(path, base_sensor(config))
    return _RAND[key]


_RIGS: dict[tuple[str, int, float], Any] = {}


def rig_of(config: GenConfig) -> Any:
    """The configuration's rig (:class:`starnav.geometry.rigs.Rig`), cached."""
    from starnav.geometry.rigs import load_rig

    key = (config.rig, int(config.resolution), float(config.fov_deg))
    if key not in _RIGS:
        if len(_RIGS) > 16:
            _RIGS.clear()
        _RIGS[key] = load_rig(key[0], config.resolution, config.fov_deg)
    return _RIGS[key]


def camera_model(config: GenConfig, camera: str) -> Any:
    """The rig camera called ``camera`` (:class:`starnav.geometry.frames.CameraModel`)."""
    return rig_of(config).camera(camera)


def camera_psf_sigma(config: GenConfig, model: Any) -> float:
    """The renderer's PSF sigma (px) of one rig camera: its own, or --psf-sigma."""
    return float(config.psf_sigma if model.psf_sigma is None else model.psf_sigma)



def sensor_manifest(config: GenConfig) -> dict[str, Any]:
    """What the shard JSON records: the sensor's name, its resolved parameters, the randomisation ranges, the output mode."""
    sensor = base_sensor(config)
    rand = randomization_for(config)
    return {
        "name": sensor.name,
        "parameters": sensor.params(),
        "electrons_per_unit": None if sensor.ideal else sensor.electrons_per_unit(config.zero_point_mag),
        "randomize": None if rand is None else {"file": rand.path, "ranges": rand.table()},
        "raw": config.raw,
    }


def sidecar_path(out: Path, offset: int) -> Path:
    """The per-shard CSV of the drawn sensor parameters."""
    return Path(out) / "labels" / f"sensor_{offset:07d}.csv"


def write_sidecar(config: GenConfig) -> Path | None:
    """Write the drawn sensor parameters of every sample of the shard (the draws depend on (seed, index) only)."""
    rand = randomization_for(config)
    if rand is None:
        return None
    from starnav.io.atomic import write_text_atomic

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


def sky_changes(sensor: Sensor, config: GenConfig, sky: Any, pose: Any, camera: str, h: int, w: int,
                rng: np.random.Generator) -> tuple[PixelValues, PixelValues]:
    """The missing stars' light to remove and the false stars' (debris glints') to add: (pixels, luminance there) each.

    The missing stars' luminance is removed from a frame and the result floored at 0; then
    the glints' is added (:func:`starnav.sensor.sparse.apply_pixel_changes`).  The seed rig under a
    yaw attitude projects the missing stars with starnav.geometry.frames' seed functions (as
    before); any other rig or attitude through the rig camera's own model (attitude, size,
    lens, PSF sigma and, when on, aberration: the reference renderer's projection).  Both
    splatted as the reference renderer's stars (:func:`starnav.render.psf.splat_sparse`), in
    one luminance plane (Rec.709 of a star's RGB, as the sensor frames' render).  Draws the
    glints from ``rng`` (nothing when the sensor has none).
    """
    from starnav.render.psf import splat_sparse, stamp_radius

    removed = added = NO_PIXELS
    seed_rig = config.seed_geometry
    model = None if seed_rig else camera_model(config, camera)
    sigma = config.psf_sigma if seed_rig else camera_psf_sigma(config, model)
    if sensor.missing_star_fraction > 0 and sky is not None:
        idx = missing_stars(sky, config.seed, sensor.missing_star_fraction)
        if idx.size:
            from starnav.geometry.frames import aberrate, apparent_directions, project

            dirs = apparent_directions(sky.unit[idx], sky.distance[idx], pose.position)
            if seed_rig:
                try:
                    col, row, inside = project(dirs, pose.yaw_deg, camera, w, config.fov_deg, margin=4 * config.psf_sigma + 2)
                except (ValueError, KeyError, TypeError):  # a rig camera the seed projection does not know
                    inside = np.zeros(0, dtype=bool)
            else:
                if config.aberration and pose.velocity is not None:
                    dirs = aberrate(dirs, pose.velocity_kms)
                col, row, inside = model.project(dirs, pose.attitude, margin=stamp_radius(sigma) + 1.0)
            if inside.any():
                sel = idx[inside]
                luminance = (sky.rgb[sel] @ LUMA)[:, None]  # one plane, as the sensor frames' render
                lit, values = splat_sparse(col[inside], row[inside], sky.flux[sel], luminance, w, sigma, height=h)
                removed = (np.asarray(lit, dtype=np.int64), values[0].astype(np.float32))
    glints = false_star_draw(sensor, config, rng, w, h)
    if glints is not None:
        col, row, flux = glints
        lit, values = splat_sparse(col, row, flux, np.ones((flux.size, 1)), w, sigma, height=h)
        added = (np.asarray(lit, dtype=np.int64), values[0].astype(np.float32))
    return removed, added


def false_star_draw(sensor: Sensor, config: GenConfig, rng: np.random.Generator, w: int,
                    h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Debris glints of one frame (W x H): columns, rows and linear fluxes, or None when it draws none."""
    if sensor.false_stars <= 0:
        return None
    n = int(rng.poisson(sensor.false_stars))
    if not n:
        return None
    col, row = rng.uniform(0, w, n), rng.uniform(0, h, n)
    mag = rng.uniform(sensor.false_star_mag[0], sensor.false_star_mag[1], n)
    return col, row, 10.0 ** (-0.4 * (mag - config.zero_point_mag))


def sun_in_image(pose: Any, camera: str, model: Any = None) -> tuple[tuple[float, float] | None, float]:
    """Unit image direction (d col, d row) toward the Sun and the Sun's angle from the boresight in degrees.

    ``model``: the rig camera (:class:`starnav.geometry.frames.CameraModel`), whose axes under the
    pose's attitude are used; default the seed camera ``camera`` under the pose's yaw.
    """
    from starnav.geometry.frames import camera_axes

    px, py, pz = (float(v) for v in np.asarray(pose.position, dtype=np.float64).reshape(3))  # Python floats: a few
    r = math.sqrt(px * px + py * py + pz * pz)  # operations, not a dozen numpy calls a frame
    if r == 0.0:
        return None, 0.0
    sx, sy, sz = -px / r, -py / r, -pz / r
    if model is not None:
        right, up, fwd = model.axes(pose.attitude).tolist()
    else:
        try:
            right, up, fwd = (a.tolist() for a in camera_axes(pose.yaw_deg, camera))
        except (ValueError, KeyError, TypeError):
            return None, 90.0
    dc = sx * right[0] + sy * right[1] + sz * right[2]
    dr = -(sx * up[0] + sy * up[1] + sz * up[2])
    norm = math.hypot(dc, dr)
    off = math.degrees(math.acos(max(-1.0, min(1.0, sx * fwd[0] + sy * fwd[1] + sz * fwd[2]))))
    return ((dc / norm, dr / norm) if norm > 0 else None), off


def sensor_frame(lum: np.ndarray, config: GenConfig, sensor: Sensor, pose: Any, camera: str, sky: Any = None,
                 support: np.ndarray | None = None, develop: np.ndarray | None = None) -> np.ndarray:
    """The ADU frame (H, W) uint16 of one rig camera's linear luminance image, seeded by (seed, index, camera).

    ``develop``: an 8-bit development table (:func:`develop_table`); the frame's codes
    (H, W) uint8 are returned instead, ``develop[adu]`` bit for bit.

    ``sky``: the catalogue whose missing stars' light is removed from ``lum`` (:func:`sky_changes`);
    None where ``lum`` holds none of it (rendered without them, as the generator's reference
    engine does: :func:`render_pair_with_sensor`).

    ``support``: flat indices outside which ``lum`` is zero (the renderer's lit pixels), or
    (those indices, ``lum``'s float32 values there), a hint that spares
    :func:`starnav.sensor.pipeline.apply_sensor` a search; dropped when missing or false stars change the image.

    The seed rig under a yaw attitude: the seed's geometry (square images of --resolution and --fov,
    the seed's camera axes).  Any other rig or attitude: the rig camera's own size, field
    of view, lens and PSF sigma (vignetting, smear, stray light, missing and false stars),
    its axes under the pose's attitude (the Sun's side), fixed patterns of its own size.
    """
    rng = frame_rng(config.seed, pose.index, camera)
    h, w = lum.shape
    removed, added = sky_changes(sensor, config, sky, pose, camera, h, w, rng)
    if removed[0].size or added[0].size:  # the image changes: its lit pixels too
        support = None
        if isinstance(lum, SparseImage):  # the changes go with it, as lists
            lum = SparseImage(lum.shape, lum.index, lum.values, removed, added)
        else:
            lum = apply_pixel_changes(np.array(lum, dtype=np.float32).reshape(-1), removed, added).reshape(h, w)
    has_stray = sensor.stray_gradient_e_s > 0 or sensor.stray_glow_e_s > 0  # else no Sun direction to find (no draws)
    if config.seed_geometry:
        direction, off = sun_in_image(pose, camera) if has_stray else (None, 0.0)
        stray = stray_factors(sensor, w, direction, off, config.fov_deg)
        return apply_sensor(lum, sensor, config.zero_point_mag, config.fov_deg, rng, fixed_patterns(config.seed, camera, w), stray,
                            support=support, develop=develop)
    model = camera_model(config, camera)
    direction, off = sun_in_image(pose, camera, model) if has_stray else (None, 0.0)
    stray = stray_factors_for(sensor, model, direction, off)
    return apply_sensor(lum, sensor, config.zero_point_mag, model.hfov_deg, rng, fixed_patterns(config.seed, camera, w, h), stray,
                        camera=model, support=support, develop=develop)


_TABLES: dict[tuple[int, int], np.ndarray] = {}


def _encode_table(adc_max: int, depth: int) -> np.ndarray:
    """The sRGB code (8 or 16 bits) of every ADU value 0..adc_max as linear ADU / adc_max, then adc_max's to 65535.

    Every uint16 indexes it (codes above adc_max as adc_max's, what clipping gave), so the
    look-up takes ``mode="wrap"`` (no bounds work).
    """
    from starnav.io.imaging import quantise, srgb_encode

    key = (adc_max, depth)
    if key not in _TABLES:
        codes = quantise(srgb_encode(np.arange(adc_max + 1, dtype=np.float64) / adc_max), depth)
        _TABLES[key] = np.concatenate([codes, np.full(65535 - adc_max, codes[-1], dtype=codes.dtype)])
    return _TABLES[key]


def develop_table(sensor: Sensor, config: GenConfig) -> np.ndarray | None:
    """The 8-bit sRGB table of :func:`encode_frame` when an 8-bit developed PNG is all a frame is written as
    (no --raw, --png16 or EXR), else None."""
    if config.raw or config.png16 or config.exr:
        return None
    return _encode_table(sensor.adc_max, 8)


def png_from_codes(codes: np.ndarray) -> bytes:
    """The grey 8-bit PNG of a developed frame's codes (H, W) uint8 (what :func:`encode_frame` writes for its ADU)."""
    from starnav.io.png import png_from_scanlines

    h, w = codes.shape
    scan = codes.base
    if not (isinstance(scan, np.ndarray) and scan.shape == (h, 1 + w) and scan.dtype == np.uint8 and scan.flags.c_contiguous
            and codes.ctypes.data == scan.ctypes.data + 1 and not scan[:, 0].any()):  # not scanlines already (sensor.apply_sensor)
        scan = np.empty((h, 1 + w), dtype=np.uint8)
        scan[:, 0] = 0
        scan[:, 1:] = codes
    return png_from_scanlines(scan, w, 8, colour_type=0, strategy=NOISY_DEFLATE)


def encode_frame(adu: np.ndarray, sensor: Sensor, config: GenConfig) -> tuple[bytes, np.ndarray]:
    """(PNG bytes, EXR float image (W, W, 3)) of an ADU frame, as the configuration asks (developed or --raw)."""
    from starnav.io.png import png_from_scanlines

    h, w = adu.shape
    if config.raw:
        pixels = adu.astype(np.uint16)
        depth = 16
        exr = np.repeat(adu.astype(np.float32)[..., None], 3, axis=2) if config.exr else None
    else:
        depth = 16 if config.png16 else 8
        exr = np.repeat((adu.astype(np.float32) / np.float32(sensor.adc_max))[..., None], 3, axis=2) if config.exr else None
        if depth == 8:  # sRGB codes of ADU / full scale, by table, straight into the scanlines
            scan = np.empty((h, 1 + w), dtype=np.uint8)
            scan[:, 0] = 0
            np.take(_encode_table(sensor.adc_max, 8), adu.astype(np.uint16, copy=False), out=scan[:, 1:], mode="wrap")
            return png_from_scanlines(scan, w, depth, colour_type=0, strategy=NOISY_DEFLATE), exr
        pixels = np.take(_encode_table(sensor.adc_max, depth), adu.astype(np.uint16, copy=False), mode="wrap")
    body = pixels.astype(">u2").view(np.uint8).reshape(h, 2 * w)
    scan = np.empty((h, 1 + body.shape[1]), dtype=np.uint8)
    scan[:, 0] = 0
    scan[:, 1:] = body
    return png_from_scanlines(scan, w, depth, colour_type=0, strategy=NOISY_DEFLATE), exr


def linear_luminance(renderer: Any, pose: Any, camera: str, config: GenConfig, tmpdir: Path | None) -> np.ndarray:
    """One camera's unclipped linear luminance (H, W): the reference renderer's planes, or a Blender engine's EXR."""
    return _luminance_and_support(renderer, pose, camera, config)[0]


def _luminance_and_support(renderer: Any, pose: Any, camera: str, config: GenConfig, sparse: bool = False,
                           leave_out: np.ndarray | None = None, sensor: Sensor | None = None) -> tuple[Any, Any]:
    """:func:`linear_luminance` and (the flat indices of its lit pixels, its values there) (None when the renderer gives planes).

    ``sparse``: the image as a :class:`starnav.sensor.sparse.SparseImage` where the renderer gives lit pixels.
    ``leave_out``: sky stars the renderer leaves out (a sensor's missing stars; renderers with lit pixels only).
    ``sensor``: the sensor the image is for; bodies' PSF wings are then drawn down to its 1 DN (:meth:`Sensor.dn_signal`)
    instead of the ideal outputs' floor.
    """
    w, h = renderer.size(camera)
    if isinstance(renderer, InMemoryRenderer):  # the sparse pixels the stars reach, rendered as luminance (one plane)
        floor = None if sensor is None or sensor.ideal else sensor.dn_signal(config.zero_point_mag)  # bodies' stamps: to 1 DN
        lit, values = renderer.render_lit(pose, camera, luminance=True, leave_out=leave_out, body_floor=floor)
        at = values[0].astype(np.float32)
        if sparse:
            return SparseImage((h, w), np.asarray(lit, dtype=np.int64), at), (np.asarray(lit), at)
        lum = np.zeros(w * h, dtype=np.float32)
        lum[lit] = at
        return lum.reshape(h, w), (np.asarray(lit), at)
    raise TypeError(f"{type(renderer).__name__} hands over no linear image in memory")  # Blender engines: see render_pair_with_sensor


def render_pair_with_sensor(renderer: Any, config: GenConfig, pose: Any, paths: dict[tuple[str, str], Path]) -> None:
    """Render every requested camera through the sample's sensor and write its files atomically."""
    from starnav.io import imaging
    from starnav.io.atomic import atomic_file

    read_exr = getattr(renderer, "read_exr", imaging.read_exr)
    write_exr = getattr(renderer, "write_exr", imaging.write_exr)
    sensor = sample_sensor(config, pose.index)
    cameras = list(dict.fromkeys(cam for cam, _ in paths))
    sky = renderer.sky
    in_memory = isinstance(renderer, InMemoryRenderer)
    lums: dict[str, np.ndarray] = {}
    supports: dict[str, Any] = {}
    missing = None  # the sensor's missing stars, left out by a renderer of lit pixels (not rendered, then nothing to remove)
    if sensor.missing_star_fraction > 0 and in_memory:
        missing = missing_stars(sky, config.seed, sensor.missing_star_fraction)
    if in_memory:
        for camera in cameras:
            lums[camera], supports[camera] = _luminance_and_support(renderer, pose, camera, config, sparse=True, leave_out=missing,
                                                                        sensor=sensor)
    else:  # a Blender engine: its linear output via temporary EXRs (Blender clips nothing in EXR)
        with tempfile.TemporaryDirectory(prefix="starnav-sensor-") as tmp:
            tmp_paths = {(camera, "exr"): Path(tmp) / f"{camera}.exr" for camera in cameras}
            renderer.render_pair(pose, tmp_paths)
            for camera in cameras:
                lums[camera] = (read_exr(tmp_paths[(camera, "exr")]).astype(np.float64) @ LUMA).astype(np.float32)
    develop = develop_table(sensor, config)
    for camera in cameras:
        frame = sensor_frame(lums[camera], config, sensor, pose, camera, None if missing is not None else sky, supports.get(camera),
                             develop)
        png, exr = (png_from_codes(frame), None) if develop is not None else encode_frame(frame, sensor, config)
        with atomic_file(paths[(camera, "png")]) as tmp_file:
            tmp_file.write_bytes(png)
        if (camera, "exr") in paths:
            with atomic_file(paths[(camera, "exr")]) as tmp_file:
                write_exr(tmp_file, exr)


# ---------------------------------------------------------------- solver and observability

def frame_camera(config: GenConfig, shape: tuple[int, ...], camera: str | None = None) -> Any:
    """The rig camera a frame of ``shape`` (H, W[, 3]) comes from, for the sensor's per-camera calibration.

    ``camera`` names it; without a name it is found by the image size among the rig's
    cameras: every camera of that size must share the calibration (field of view, lens and
    PSF), else ConfigError in one line.  None: no rig camera has that size (a square frame is
    then taken as a square pinhole image of --fov).
    """
    rig = rig_of(config)
    if camera is not None:
        try:
            return rig.camera(camera)
        except KeyError:
            raise ConfigError(f"camera {camera!r} is not in rig {rig.name} ({', '.join(rig.names)})") from None
    h, w = int(shape[0]), int(shape[1])
    same = [c for c in rig.cameras if (c.width, c.height) == (w, h)]
    if not same:
        return None

    def calibration(c: Any) -> tuple:
        return (c.hfov_deg, c.vfov_deg, c.k1, c.k2, c.p1, c.p2, camera_psf_sigma(config, c))

    if len({calibration(c) for c in same}) > 1:
        raise ConfigError(f"--sensor: rig {rig.name} has {w}x{h} px cameras with different fields of view, lenses or PSFs "
                          f"({', '.join(c.name for c in same)}); the frame's camera must be named to calibrate it")
    return same[0]


def simple_pinhole(model: Any) -> bool:
    """A square, undistorted rig camera with hfov = vfov (the seed's kind)."""
    return model.width == model.height and model.hfov_deg == model.vfov_deg and not model.distorted


def electrons_per_unit_map(sensor: Sensor, zero_point_mag: float, fov_deg: float, width: int,
                           camera: Any = None) -> float | np.ndarray:
    """Signal electrons per unit of the calibrated linear image at each pixel (vignetting lowers it off axis).

    The electrons per unit follow from the sensor's aperture, transmission, QE and exposure
    alone (the same for every camera the sensor sits behind); the camera (a rig
    :class:`starnav.geometry.frames.CameraModel`; default a square image of ``width`` and ``fov_deg``)
    gives the vignetting map.
    """
    epu = sensor.electrons_per_unit(zero_point_mag)
    vig = vignetting_map(sensor, width, fov_deg) if camera is None else vignetting_for(sensor, camera)
    return epu if vig is None else epu * np.maximum(vig, 1e-3)


class StarSigma(np.ndarray):
    """Per-catalogue-star centroid bound (px, per axis) on the optical axis, with :meth:`at` for a star's place in the image.

    An ndarray (one value per catalogue star, inf where undetectable) so callers that
    only want a typical figure keep working; :func:`starnav.observe.pose_observability`
    calls :meth:`at` with each visible star's pixel position, where vignetting has cut
    its signal.
    """

    _KEYS = ("electrons", "sensor", "psf_sigma", "width", "fov_deg", "model", "config", "cameras")

    def __new__(cls, values: np.ndarray, electrons: np.ndarray, sensor: Sensor, psf_sigma: float, width: int, fov_deg: float,
                model: Any = None, config: GenConfig | None = None):
        obj = np.asarray(values, dtype=np.float64).view(cls)
        obj.electrons, obj.sensor, obj.psf_sigma, obj.width, obj.fov_deg = electrons, sensor, psf_sigma, width, fov_deg
        obj.model, obj.config, obj.cameras = model, config, {}
        return obj

    def __array_finalize__(self, obj):
        for k in self._KEYS:
            setattr(self, k, getattr(obj, k, None))

    def for_camera(self, name: str) -> "StarSigma":
        """The bounds of the catalogue stars in one rig camera: its own PSF sigma, size, field of view and vignetting."""
        if self.config is None:
            return self
        if self.cameras is None:
            self.cameras = {}
        if name not in self.cameras:
            model = camera_model(self.config, name)
            psf = effective_psf_sigma(self.sensor, camera_psf_sigma(self.config, model))
            values = centroid_crb_px(self.sensor, self.electrons, psf)
            self.cameras[name] = StarSigma(values, self.electrons, self.sensor, psf, model.width, model.hfov_deg, model, None)
        return self.cameras[name]

    def at(self, pixels: np.ndarray, stars: np.ndarray, camera: str | None = None) -> np.ndarray:
        """Bounds (px) of the catalogue stars ``stars`` (a mask or indices) at pixels (n, 2) of (col, row).

        ``camera``: the rig camera the pixels are in (its PSF and vignetting); default the
        square image of --resolution and --fov (the seed's cameras).
        """
        if camera is not None and self.config is not None:
            return self.for_camera(camera).at(pixels, stars)
        e = np.asarray(self.electrons)[stars]
        if self.model is not None:
            vig = vignetting_for(self.sensor, self.model)
            w, h = self.model.width, self.model.height
        else:
            vig = vignetting_map(self.sensor, self.width, self.fov_deg)
            w = h = self.width
        if vig is not None and len(e):
            c = np.clip(np.asarray(pixels[:, 0]).astype(np.int64), 0, w - 1)
            r = np.clip(np.asarray(pixels[:, 1]).astype(np.int64), 0, h - 1)
            e = e * vig[r, c]
        return centroid_crb_px(self.sensor, e, self.psf_sigma)


def star_sigma_for(config: GenConfig, sky: Any) -> np.ndarray | None:
    """Per-star centroid bound (px, per axis) of every catalogue star under the configured sensor; None for ideal.

    The Cramer-Rao bound of a fitted star (:func:`starnav.sensor.calibration.centroid_crb_px`: shot,
    dark, read, ADC and DSNU noise, saturation), a :class:`StarSigma` whose ``at`` method
    also applies the vignetting at each star's place in the image; its values are those of a
    square image of --resolution and --fov with --psf-sigma (the seed's cameras), and
    ``for_camera(name)`` / ``at(pixels, stars, camera)`` give any rig camera's (its own PSF
    sigma, size, field of view and lens).
    """
    if not sensor_active(config):
        return None
    sensor = base_sensor(config)
    psf = effective_psf_sigma(sensor, config.psf_sigma)
    electrons = np.asarray(sensor.star_electrons(np.asarray(sky.mag, dtype=np.float64)), dtype=np.float64)
    return StarSigma(centroid_crb_px(sensor, electrons, psf), electrons, sensor, psf, config.resolution, config.fov_deg,
                     None, config)


__all__ = ["BUILTIN", "render_pair_with_sensor", "sensor_active", "sensor_manifest", "star_sigma_for", "write_sidecar"]
