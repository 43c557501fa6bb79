"""Sensor realism, one frame at a time: :func:`apply_sensor` and its passes (the same model pass by pass over the whole
image is :mod:`starnav.sensor.dense`'s).

One implementation for every engine: :func:`apply_sensor` takes the *linear* luminance
image a renderer produced (the reference renderer's float planes or its lit pixels as a
:class:`starnav.sensor.sparse.SparseImage`, or Blender's linear EXR), in the renderers' unit
where a star of magnitude ``zero_point_mag`` deposits a total signal of 1.0
(:mod:`starnav.sensor.model`'s photometry), and returns the frame a real camera would read
out, in ADU (or its 8-bit codes).

Detector (Janesick, *Photon Transfer*, SPIE 2007, ch. 2-5, for the model's terms):
signal x vignetting + stray light, times PRNU (1 + prnu N(0,1), a fixed map); plus
dark current (``dark_e_s`` x (1 + dsnu N(0,1)), a fixed map, with a fixed hot-pixel map
at ``hot_dark_e_s``); Poisson shot noise of the sum; cosmic-ray tracks; full well with
blooming along columns; Gaussian read noise; gain (e-/ADU), bias and fixed per-column
offsets; dead pixels and columns (no photo-response); rounding and clipping to
``bits``.  Fixed-pattern maps depend on (dataset seed, camera) only; the per-frame
noise on (dataset seed, index, camera): a sample renders the same on any machine or shard.

Approximations (each with a test in tests/test_sensor.py or tests/test_sensor_speed_equivalence.py):

* Shot noise of the background (dark current, stray light) and read noise are one
  Gaussian of their summed variance, one draw per pixel (the dark-frame mean and
  variance match theory within 3%).
* The scene's shot noise joins that Gaussian (same mean and variance) where this drops a
  skewness of at most SKEW_MAX = 1/sqrt(50), that of a Poisson of mean 50: the rounded
  Gaussian's CDF is then within 0.0094 of the exact pixel's.  Elsewhere it is an exact
  Poisson count; a sensor with read^2 >= 7.41 e^2 (both built-in ones) never needs one.
* The standard normal draw on frames of >= 65,536 pixels: 16 random bits a pixel pick
  one of 65,536 equal-probability bins, whose mean is the value (within 0.0034 sigma of
  an exact draw at 3 sigma); the two outer bins (|z| > 4.17) are drawn exactly.

Everything else (stray light as separable x and y terms, the sparse convolution, the
cached maps) is the arithmetic of :func:`starnav.sensor.dense.apply_sensor_dense`, equal up to float32 rounding.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from starnav import jit
from starnav.sensor import kernels, kernels_exact
from starnav.sensor.background import (
    _NO_LIT,
    _NO_STRAY,
    _background_adu,
    _background_codes,
    _background_plan,
    _code_steps,
    _compiled_background,
    _developed_background,
    _gather_rows,
    _response,
    _response_map,
    compiled_table,
)
from starnav.sensor.dense import apply_sensor_dense
from starnav.sensor.detector import SHOT_EXACT_MIN_VAR, bloom_windows, cosmic_tracks, shot_exact, sorted_distinct
from starnav.sensor.model import Sensor
from starnav.sensor.optics import DIRECT_CONVOLVE_TAPS, SeparableStray, psf_kernel
from starnav.sensor.rng import (
    NORMAL_TABLE_MIN,
    clamped_normal_table,
    normal_at,
    normal_bits,
    normal_body_max,
    normal_field,
    outer_bin_values,
)
from starnav.sensor.scratch import IMAGE_SCRATCH, _buffer, _marks, _scratch
from starnav.sensor.sparse import SparseImage, convolve_electrons, convolve_lit, tap_arrays

_NO_DEAD = np.zeros(0, dtype=bool)
_NO_FACTORS = (_NO_STRAY,) * 4
_NO_PSF = (_NO_STRAY, _NO_LIT, _NO_LIT, _NO_STRAY, _NO_STRAY)
"""No image for the exact pass's optics-PSF look-up (:func:`starnav.sensor.kernels_exact._scene_lookup`): the lit pixels' list serves."""

_Lookup = Callable[[np.ndarray], np.ndarray]
"""A per-pixel look-up: float32 values at sorted, distinct flat pixel indices."""


@dataclass(slots=True, eq=False)
class _Frame:
    """One frame's way through :func:`apply_sensor`: what each pass finds and leaves for the next ones."""

    # the frame and its sensor (:func:`_plan_frame`)
    sensor: Sensor
    develop: np.ndarray | None
    h: int
    w: int
    n: int
    signal: Any  # the linear image: an (H, W) array, or a SparseImage kept sparse for the compiled passes
    sparse: bool
    support: Any  # flat indices outside which the signal is zero, or (those indices, the values there), or None
    img: np.ndarray | None  # the dense linear image, float32 (None for a sparse one)
    kernel: np.ndarray | None  # the optics PSF
    dense_scene: bool  # the scene takes apply_sensor_dense
    plan: dict[str, Any]  # the sensor and camera's fixed maps (:func:`starnav.sensor.background._background_plan`)
    stray: Any  # the stray light: None, an (H, W) map in e-, or its SeparableStray factors (then a buffer the pass fills)
    stray_max: float  # a bound of the stray light through the PRNU
    packed: np.ndarray  # :func:`starnav.sensor.background._response`'s per-pixel maps
    full: np.float32  # the full well
    may_fill: np.float32  # scene e- above which a pixel may reach the full well
    compiled_lit: bool  # the compiled kernels read the scene pixels' electrons
    psf_in_pass: bool  # the optics PSF is convolved inside the background pass (no list of lit pixels)
    psf_compiled: bool  # ... and that pass is the compiled one
    # the scene's lit pixels (:func:`_lit_pixels`, :func:`_scene_electrons`)
    q: np.ndarray | None = None  # their flat indices
    sig: np.ndarray | None = None  # their linear signal
    lam: np.ndarray | None = None  # their expected photo-electrons
    over: np.ndarray | None = None  # those that may reach the full well (from the compiled convolution)
    lit_sorted: bool = False  # q in increasing order (the convolution's): coded by the background pass then
    flat: np.ndarray | None = None  # the dense image, flat (no optics PSF)
    rows: np.ndarray | None = None  # :func:`starnav.sensor.background._response`'s maps at q (numpy)
    exact_parts: list[np.ndarray] = field(default_factory=list)  # the pixels that take the exact model
    bright: np.ndarray | None = None  # positions in q of the pixels whose shot noise is an exact Poisson count
    # the background with the stray light (:func:`_frame_background`)
    factors: SeparableStray | None = None  # the stray light's factors, where the compiled background pass makes its map
    stray_flat: np.ndarray | None = None
    stray_gain: np.ndarray | None = None
    mean: np.ndarray | None = None  # the background's ADU mean and sd this frame (None: made in the background pass)
    sd: np.ndarray | None = None
    safe: bool = False  # no background pixel can leave 0..adc_max within the normal table's inner bins
    bg_at: _Lookup | None = None  # the background's e- at flat pixels
    # scratch maps written this frame, zeroed again by :func:`_clear_scratch`
    signal_e: np.ndarray | None = None  # the scene's e- (Poisson counts drawn)
    var_e: np.ndarray | None = None  # the scene's share of the Gaussian variance
    cosmic_e: np.ndarray | None = None  # the cosmic rays' e-
    cos_idx: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    psf_on_scratch: bool = False  # the sparse image put on the image scratch
    # the scene's e- at any pixel (:func:`_scene_lookups`)
    scene_at: _Lookup | None = None
    var_at: _Lookup | None = None
    # the normal draw and the background's codes (:func:`_background_pass`)
    steps: tuple[np.ndarray, list[np.ndarray], np.ndarray] | None = None  # the background's codes as steps of its bins
    compiled: np.ndarray | None = None  # the frame, background pixels done, from the compiled kernel
    lit_in_pass: bool = False  # the lit pixels coded by that kernel too
    psf: tuple | None = None  # the compiled pass's PSF inputs (the linear image, flat; taps; e- per unit; threshold; 1 / gain)
    raw: np.ndarray | None = None  # the normal bins
    tail: np.ndarray | None = None  # the outer-bin pixels
    tail_values: np.ndarray | None = None  # their exact normal values
    z: np.ndarray | None = None  # every pixel's normal value (numpy's dense pass)
    z_at: _Lookup | None = None  # the normal values at flat pixels

    @property
    def inv_gain(self) -> np.float32:
        """1 / gain (ADU per e-), float32."""
        return self.plan["inv_gain"]

    @property
    def read2(self) -> np.float32:
        """The read noise's variance (e^2), float32."""
        return self.plan["read2"]


def apply_sensor(signal: np.ndarray, sensor: Sensor, zero_point_mag: float, fov_deg: float, rng: np.random.Generator,
                 patterns: dict[str, np.ndarray] | None = None, stray: "np.ndarray | SeparableStray | None" = None,
                 cosmic: np.ndarray | None = None, camera: Any = None, support: np.ndarray | None = None,
                 develop: np.ndarray | None = None) -> np.ndarray:
    """ADU frame (H, W) uint16 of a linear luminance image (H, W) in the renderers' unit (zero-point star = 1.0 total).

    ``develop``: an 8-bit development table (uint8, one code per uint16 ADU value); the
    frame is then returned as its codes (H, W) uint8, ``develop[adu]`` bit for bit (the
    background's codes straight from the normal draw's bins where the camera allows,
    :func:`starnav.sensor.background._code_steps`; with the compiled kernels, a view of PNG
    scanlines whose filter bytes are 0, :func:`starnav.sensor.render.png_from_codes`' input as it is).

    ``camera``: the rig camera (:class:`starnav.geometry.frames.CameraModel`) the image is from; its
    size, focal lengths and lens give the vignetting and the motion smear (default: a
    square pinhole image of ``fov_deg``, as the seed's cameras).  ``support``: flat indices
    outside which ``signal`` is zero, or (those indices, ``signal``'s float32 values there)
    (a hint; default found from the image).  ``signal`` may be a :class:`starnav.sensor.sparse.SparseImage` (the
    generator's lit pixels, with the sensor's missing and false stars as lists), read as
    it is by the compiled passes; ``stray`` the stray light's map (H, W) in e- or its
    :class:`starnav.sensor.optics.SeparableStray` factors, which the compiled background pass reads row by row.

    Order: optics PSF, motion smear, vignetting, stray light, PRNU, dark current
    (DSNU, hot pixels), Poisson shot noise, cosmic rays, full well and blooming, dead
    pixels/columns, read noise, gain, bias and column offsets, rounding and clipping.
    The background's shot noise (dark, stray light) is drawn together with the read
    noise as one Gaussian of the same mean and variance (:func:`starnav.sensor.rng.normal_field`), after the
    full well (a background pixel is far below it): the same first two moments, a
    fraction of the cost.  The scene's shot noise joins that Gaussian where it would
    skew the pixel by at most SKEW_MAX (0.141, a Poisson of mean 50's; every pixel of
    a sensor with read^2 >= 7.41 e^2) and is an exact Poisson count elsewhere.

    The model is computed where it differs from pixel to pixel within a frame: the
    background's mean and noise in ADU are fixed maps of the sensor and camera (cached;
    stray light, separable in x and y, joins them row by row), so a frame is one dense pass
    (mean + sd x normal draw, truncated), the scene's pixels by the same Gaussian with
    their light added (a small optics PSF convolved on them alone,
    :func:`starnav.sensor.sparse.convolve_sparse`, :func:`starnav.sensor.sparse.convolve_electrons`),
    and the exact model (cosmic rays, Poisson counts, the full well, blooming along the
    columns (on windows of rows its spill reaches), dead pixels, clipping) on the pixels that
    may need it: those whose light may reach the full well, cosmic-ray samples, the normal
    draw's outer bins, Poisson-drawn pixels.  With a small optics PSF, where no pixel needs
    an exact Poisson count and every pixel goes through the background pass (a noisy sensor,
    or stray light from its factors), the compiled kernels convolve the scene inside that
    pass, row by row (:func:`starnav.sensor.kernels._psf_background_codes`: no list of lit pixels;
    the same codes), and such a frame stays on this path however many pixels are lit.
    Otherwise a scene lit on more than half of the pixels, and always motion smear, an
    optics PSF of more than DIRECT_CONVOLVE_TAPS taps (FFT) or a background above the full
    well, takes :func:`starnav.sensor.dense.apply_sensor_dense`, the same model pass by pass (the same random
    draws in the same order: equal up to float rounding).

    The passes, in order, each reading and filling the frame's :class:`_Frame`:
    :func:`_plan_frame` (the maps, the path each pass takes), :func:`_lit_pixels` (the scene
    through the optics PSF), :func:`_frame_background` (with the stray light),
    :func:`_scene_electrons`, :func:`_shot_noise` (the Poisson draws), :func:`_scene_lookups`,
    :func:`_cosmic_rays` (their draws), :func:`_background_pass` (the normal draw and the
    background's codes), then the exact pixels: all compiled (:func:`_compiled_exact_frame`),
    or :func:`_exact_charge` (the full well, blooming) and :func:`_exact_adu`, with the scene's
    pixels (:func:`_compiled_frame` or :func:`_numpy_frame`).
    """
    f = _plan_frame(signal, sensor, zero_point_mag, fov_deg, patterns, stray, camera, support, develop)
    if not f.dense_scene and not f.psf_compiled:
        _lit_pixels(f)
    if f.dense_scene or f.plan["bg_max"] + f.stray_max > sensor.full_well_e:
        image = f.signal.dense() if f.sparse else np.asarray(f.signal, dtype=np.float32)
        adu = apply_sensor_dense(image, sensor, zero_point_mag, fov_deg, rng, patterns, f.stray, cosmic, camera)
        return adu if develop is None else develop.take(adu, mode="wrap")
    _frame_background(f)
    _scene_electrons(f)
    try:
        _shot_noise(f, rng)
        _scene_lookups(f)
        _cosmic_rays(f, rng, cosmic)  # the cosmic-ray samples and the normal draw's outer bins also take the exact model
        _background_pass(f, rng)
        uq = sorted_distinct(f.exact_parts)
        if f.compiled is not None and (f.sparse or f.psf_compiled) and f.signal_e is None:
            return _compiled_exact_frame(f, uq)
        uq, e, var = _exact_charge(f, uq)
    finally:  # the scratch maps go back all zero
        _clear_scratch(f)
    exact = _exact_adu(f, uq, e, var)
    if f.compiled is not None:
        return _compiled_frame(f, uq, exact)
    return _numpy_frame(f, uq, exact)


def _plan_frame(signal: Any, sensor: Sensor, zero_point_mag: float, fov_deg: float, patterns: dict[str, np.ndarray] | None,
                stray: Any, camera: Any, support: Any, develop: np.ndarray | None) -> _Frame:
    """The frame's plan: its size checked, the optics PSF, the sensor and camera's maps, and the path each pass takes.

    A :class:`starnav.sensor.sparse.SparseImage` is kept sparse only where the compiled passes read the lit
    pixels from its lists; a frame whose scene needs no list of its lit pixels (no exact
    Poisson counts, a background pass that codes every pixel) convolves its optics PSF inside
    the compiled background pass (``psf_compiled``).
    """
    h, w = signal.shape
    if camera is not None and (camera.width, camera.height) != (w, h):
        raise ValueError(f"camera {camera.name} is {camera.width}x{camera.height} px, the image {w}x{h}")
    kernel = psf_kernel(sensor)
    dense_scene = any(sensor.rate_deg_s) or (kernel is not None and np.count_nonzero(kernel) > DIRECT_CONVOLVE_TAPS)
    n = h * w
    sparse = isinstance(signal, SparseImage)
    if sparse:  # kept sparse only where the compiled passes read the lit pixels from their list
        if dense_scene or n < NORMAL_TABLE_MIN or not jit.enabled():
            support = None if signal.changed() else (signal.index, signal.values)
            signal, sparse = signal.dense(), False
        elif kernel is None:
            support = signal.lit()
    img = None if sparse else np.asarray(signal, dtype=np.float32)
    plan = _background_plan(sensor, patterns, h, w)
    if stray is None:
        stray_max = 0.0
    elif isinstance(stray, SeparableStray):  # its bound, from the factors
        if stray.shape != (h, w):
            raise ValueError(f"stray light is {stray.shape[1]}x{stray.shape[0]} px, the image {w}x{h}")
        stray_max = stray.bound() * plan["gain_max"]
    else:
        stray_max = float(stray.max()) * plan["gain_max"]
    # the scene, on its support: expected photo-electrons (through the vignetting and the PRNU; none on dead pixels)
    packed = _response(plan, sensor, zero_point_mag, fov_deg, camera, h, w)
    full = np.float32(sensor.full_well_e)
    may_fill = full - np.float32(plan["bg_max"] + stray_max)  # scene e- above which a pixel may reach the full well
    compiled_lit = jit.enabled() and n >= NORMAL_TABLE_MIN  # the kernels read the scene pixels' electrons
    # a frame whose scene needs no list of its lit pixels (no exact Poisson counts, a background pass that codes every pixel):
    # compiled, its optics PSF is convolved inside the background pass; any path then codes it without the dense model's switch
    psf_in_pass = (kernel is not None and not dense_scene and n >= NORMAL_TABLE_MIN and plan["read2"] >= SHOT_EXACT_MIN_VAR
                   and (plan["noisy"] or stray is not None) and (stray is None or isinstance(stray, SeparableStray)))
    return _Frame(sensor=sensor, develop=develop, h=h, w=w, n=n, signal=signal, sparse=sparse, support=support, img=img,
                  kernel=kernel, dense_scene=dense_scene, plan=plan, stray=stray, stray_max=stray_max, packed=packed, full=full,
                  may_fill=may_fill, compiled_lit=compiled_lit, psf_in_pass=psf_in_pass, psf_compiled=psf_in_pass and compiled_lit)


def _lit_pixels(f: _Frame) -> None:
    """The scene's lit pixels ``q`` and their signal: through a small optics PSF, its sparse convolution (compiled: with the
    pixels' electrons and those that may reach the full well); else the image's non-zero pixels.  A scene lit on more than
    half of the pixels takes the dense model (unless its PSF is convolved in the background pass)."""
    image = f.signal if f.sparse else f.img
    if f.kernel is not None and f.compiled_lit:  # a small optics PSF on the scene's support, with the electrons there
        # views of the scratch buffers: no other convolution runs before this frame is done
        f.q, f.lam, f.over = convolve_electrons(image, f.kernel, _response_map(f.packed), f.may_fill, views=True)
        f.lit_sorted = True
    elif f.kernel is not None:  # the same sums as convolve()'s
        f.q, f.sig = convolve_lit(image, f.kernel)
    else:
        f.flat = None if f.sparse else f.img.ravel()
        support = f.support
        if isinstance(support, tuple):  # the indices and the values there
            f.q, f.sig = np.asarray(support[0], dtype=np.int64), np.asarray(support[1], dtype=np.float32)
        else:
            f.q = np.flatnonzero(f.flat != 0) if support is None else np.asarray(support, dtype=np.int64)
            f.sig = f.flat[f.q]
    f.dense_scene = f.q.size > f.n // 2 and not f.psf_in_pass


def _frame_background(f: _Frame) -> None:
    """The background's e- at any pixel and its ADU mean and sd this frame: the plan's, or with the stray light joined (through
    the PRNU, none on dead pixels), and whether every pixel stays inside 0..adc_max within the normal table's inner bins.

    Stray light given as its factors stays so where the compiled background pass makes its map
    (into a scratch buffer) and its maps with it; else its map is made here.
    """
    plan, n = f.plan, f.n
    if isinstance(f.stray, SeparableStray):
        if f.compiled_lit:
            f.factors, f.stray = f.stray, _buffer("stray", n)  # the map: filled by the background pass
        else:
            f.stray = f.stray.dense()
    if f.stray is None:
        f.bg_at = plan["bg"].take  # the background's e- at flat indices
        f.mean, f.sd, f.safe = plan["mean"], plan["sd"], plan["safe"]
        return
    inv_gain = f.inv_gain
    stray_flat = f.stray_flat = np.asarray(f.stray, dtype=np.float32).ravel()
    stray_gain = f.stray_gain = plan["stray_gain"]
    plan_bg = plan["bg"]
    stray_at = stray_flat.take if f.factors is None else f.factors.at  # the map is made after the first look-ups

    def bg_at(idx: np.ndarray) -> np.ndarray:
        v = stray_at(idx)
        if stray_gain is not None:
            v *= stray_gain[idx]
        v += plan_bg[idx]
        return v

    f.bg_at = bg_at
    if f.factors is not None:  # made in the background pass
        f.mean = f.sd = None
    elif jit.enabled():  # the passes below in one
        f.mean, f.sd = np.empty(n, dtype=np.float32), np.empty(n, dtype=np.float32)
        kernels.kernel("stray_background")(stray_flat, _NO_STRAY if stray_gain is None else plan["stray_adu"], inv_gain,
                                           plan["var_adu"], plan["mean"], f.mean, f.sd)
    else:
        mean = stray_flat * (inv_gain if stray_gain is None else plan["stray_adu"])  # the stray light in ADU
        sd = mean * inv_gain
        sd += plan["var_adu"]
        np.sqrt(sd, out=sd)
        mean += plan["mean"]
        f.mean, f.sd = mean, sd
    stray_adu = f.stray_max * float(inv_gain)
    sd_max = math.sqrt(plan["var_adu_max"] + stray_adu * float(inv_gain))
    zb = float(normal_body_max())
    f.safe = plan["mean_min"] - zb * sd_max >= 0.0 and plan["mean_max"] + stray_adu + zb * sd_max < f.sensor.adc_max + 1.0


def _scene_electrons(f: _Frame) -> None:
    """The lit pixels' expected photo-electrons ``lam``, those that may reach the full well (the first exact pixels), and
    ``bright``: those whose shot noise the Gaussian would skew by more than SKEW_MAX (exact Poisson counts)."""
    if f.psf_compiled:  # those that may reach the full well come from the background pass
        f.exact_parts = []
    elif f.lam is not None:  # from the convolution
        f.exact_parts = [f.over]
    elif f.compiled_lit:  # per scene pixel: its electrons
        f.lam, f.over = np.empty(f.q.size, dtype=np.float32), np.empty(f.q.size, dtype=np.int64)
        f.exact_parts = [f.over[:kernels.kernel("lit_electrons")(f.q, f.sig, _response_map(f.packed), f.may_fill, f.lam, f.over)]]
    else:  # electrons per unit, the background's ADU mean and variance, the stray gain: one gather
        f.rows = _gather_rows(f.packed, f.q)
        lam = f.lam = f.sig * f.rows[:, 0]
        np.maximum(lam, 0.0, out=lam)
        f.exact_parts = [f.q[np.flatnonzero(lam > f.may_fill)]]
    read2 = f.read2
    f.bright = shot_exact(f.lam, f.bg_at(f.q) + read2, float(read2)) if read2 < SHOT_EXACT_MIN_VAR else _NO_LIT


def _shot_noise(f: _Frame, rng: np.random.Generator) -> None:
    """Exact Poisson counts where the Gaussian would drop a skewness above SKEW_MAX: the scene's e- and its share of the
    Gaussian variance on scratch maps (the counts' pixels none), those pixels exact.  No draw where none is needed."""
    if not f.bright.size:
        return
    f.signal_e = f.var_e = _scratch("signal", f.n)
    f.signal_e[f.q] = f.lam
    f.var_e = _scratch("variance", f.n)
    f.var_e[f.q] = f.lam
    qb = f.q[f.bright]
    f.signal_e[qb] = rng.poisson(f.lam[f.bright]).astype(np.float32)
    f.var_e[qb] = 0.0
    f.exact_parts.append(qb)


def _scene_lookups(f: _Frame) -> None:
    """The scene's e- and its share of the Gaussian variance at any pixel (``scene_at``, ``var_at``): from the lit pixels' list
    (compiled, a sparse image), from the image (no optics PSF), looked up in the sorted support (an optics PSF's), or from
    the scratch maps (Poisson counts drawn)."""
    q, lam = f.q, f.lam
    if f.signal_e is None and f.kernel is None and f.sparse:  # lam where idx is lit, 0 elsewhere
        n = f.n

        def scene_at(idx: np.ndarray) -> np.ndarray:
            v = np.empty(idx.size, dtype=np.float32)
            kernels_exact.kernel("sparse_lookup")(q, lam, idx, _marks(n), v)
            return v

        f.scene_at = f.var_at = scene_at
    elif f.signal_e is None and f.kernel is None:
        flat, resp = f.flat, f.packed[:, 0]

        def scene_at(idx: np.ndarray) -> np.ndarray:
            v = flat[idx] * resp[idx]
            return np.maximum(v, 0.0, out=v)

        f.scene_at = f.var_at = scene_at
    elif f.signal_e is None:  # q: the convolution's sorted indices

        def scene_at(idx: np.ndarray) -> np.ndarray:
            pos = np.minimum(np.searchsorted(q, idx), max(q.size - 1, 0))
            return np.where(q[pos] == idx, lam[pos], np.float32(0.0)) if q.size else np.zeros(idx.size, np.float32)

        f.scene_at = f.var_at = scene_at
    else:
        f.scene_at, f.var_at = f.signal_e.take, f.var_e.take


def _cosmic_rays(f: _Frame, rng: np.random.Generator, cosmic: np.ndarray | None) -> None:
    """The cosmic-ray hits of the exposure (drawn, or ``cosmic``: a given hit map in e-) on a scratch map; their samples take
    the exact model."""
    if cosmic is None:
        tracks = cosmic_tracks(rng, f.sensor, f.w, f.h)
    else:
        cidx = np.flatnonzero(np.asarray(cosmic).ravel())
        tracks = [(cidx, np.asarray(cosmic, dtype=np.float32).ravel()[cidx])]
    if tracks:
        f.cosmic_e = _scratch("cosmic", f.n)
        for cidx, value in tracks:
            np.add.at(f.cosmic_e, cidx, value)  # as cosmic_rays() sums them
        f.cos_idx = np.concatenate([t[0] for t in tracks]).astype(np.int64, copy=False)
        f.exact_parts.append(f.cos_idx)


def _background_pass(f: _Frame, rng: np.random.Generator) -> None:
    """The frame's normal draw, and its background's codes where they come from the bins: in one compiled pass (every pixel,
    the lit ones too where it codes them), or as steps of the bins (a developed frame, :func:`starnav.sensor.background._code_steps`);
    else every pixel's normal value for numpy's dense pass.  The outer bins' pixels take the exact model.  No draw for a
    frame with no noise at all."""
    plan, n = f.plan, f.n
    gauss_lam = np.delete(f.lam, f.bright) if f.bright.size else f.lam  # the scene's shot noise in the Gaussian
    if not (plan["noisy"] or f.stray is not None or bool(gauss_lam.max(initial=0.0) > 0)):
        f.z = np.zeros(n, dtype=np.float32)
        f.z_at = f.z.take
        return
    if n >= NORMAL_TABLE_MIN and jit.enabled():  # the same bins and values, the background's codes in one pass
        _compiled_background_pass(f, rng)
    elif f.develop is not None and f.stray is None:
        f.steps = _code_steps(plan, f.sensor, f.develop)
    if f.compiled is None and f.steps is None:
        f.z, f.tail = normal_field(rng, n)
        f.z_at = f.z.take
    else:  # the normal values only where needed, from the bins (the background is coded from them)
        if f.compiled is None:
            f.raw, f.tail, f.tail_values = normal_bits(rng, n)
        raw, tail, tail_values = f.raw, f.tail, f.tail_values

        def z_at(idx: np.ndarray) -> np.ndarray:
            return normal_at(raw, tail, tail_values, idx)

        f.z_at = z_at
    f.exact_parts.append(f.tail)


def _compiled_background_pass(f: _Frame, rng: np.random.Generator) -> None:
    """:func:`starnav.sensor.background._compiled_background` on this frame: the normal bins and every pixel's background code, with the
    stray light from its factors, the lit pixels (from the sorted convolution) or the optics PSF convolved in the same pass
    where the frame allows; then the outer bins' exact values."""
    plan = f.plan
    f.lit_in_pass = f.lit_sorted and (f.stray is None or f.factors is not None)  # else the scene pass below codes them
    # the stray light's map is kept where the scene pass reads it; else the exact pass computes it from the factors
    with_stray = None if f.factors is None else (f.factors, _NO_STRAY if f.stray_gain is None else plan["stray_adu"], f.inv_gain,
                                                 plan["var_adu"], plan["mean"],
                                                 _NO_STRAY if f.lit_in_pass or f.psf_compiled else f.stray_flat)
    if f.psf_compiled:  # the linear image, flat, for the pass's convolution and the exact pass's look-ups
        f.psf = (_psf_image(f), *tap_arrays(f.kernel), _response_map(f.packed), f.may_fill, f.inv_gain)
    f.raw, f.compiled, f.tail, psf_over = _compiled_background(rng, f.h, f.w, f.mean, f.sd, f.safe, f.sensor.adc_max, f.develop,
                                                               with_stray, (f.q, f.lam, f.inv_gain) if f.lit_in_pass else None,
                                                               f.psf)
    if f.psf_compiled:
        f.exact_parts.append(psf_over)
    f.tail_values = outer_bin_values(rng, f.raw, f.tail)


def _psf_image(f: _Frame) -> np.ndarray:
    """The linear image, flat float32, that the compiled pass convolves: a sparse image put on the image scratch (cleared by
    :func:`_clear_scratch`), a dense one as it is."""
    if not f.sparse:
        return np.ascontiguousarray(f.img).reshape(-1)
    image = _scratch(IMAGE_SCRATCH, f.n)
    f.psf_on_scratch = True
    s = f.signal
    kernels.kernel("scatter_image")(np.asarray(s.index, dtype=np.int64), np.asarray(s.values, dtype=np.float32), *s.removed,
                                    *s.added, image)
    return image


def _charge(f: _Frame, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean charge (e-) and its Gaussian variance (with the read noise) at flat pixel indices."""
    b = f.bg_at(idx)
    scene = f.scene_at(idx)
    mean = b + scene
    if f.cosmic_e is not None:
        mean += f.cosmic_e[idx]
    v = b + (scene if f.var_at is f.scene_at else f.var_at(idx))
    v += f.read2
    return mean, v


def _compiled_exact_frame(f: _Frame, uq: np.ndarray) -> np.ndarray:
    """The frame from the compiled background pass on, all compiled: the lit pixels' codes (unless that pass coded them), then
    the exact pixels ``uq``' with the full well and blooming (:func:`starnav.sensor.kernels_exact._exact_codes`)."""
    plan, sensor, compiled, factors = f.plan, f.sensor, f.compiled, f.factors
    table_out = compiled_table(f.develop)
    flat_out = compiled.reshape(-1)
    if not f.lit_in_pass and not f.psf_compiled:
        _compiled_scene_codes(f, table_out)
    from_factors = factors is not None and (f.lit_in_pass or f.psf_compiled)  # no map was made
    kernels_exact.kernel("exact_codes")(
        uq, plan["bg"], _NO_STRAY if f.stray is None or from_factors else f.stray_flat,
        _NO_STRAY if f.stray is None or f.stray_gain is None else f.stray_gain,
        (factors.grad_x, factors.grad_y, factors.glow_x, factors.glow_y) if from_factors else _NO_FACTORS,
        _NO_LIT if f.psf_compiled else f.q, _NO_STRAY if f.psf_compiled else f.lam, _marks(f.n), f.psf[:5] if f.psf_compiled else _NO_PSF,
        _NO_STRAY if f.cosmic_e is None else f.cosmic_e, f.read2, f.full, float(sensor.full_well_e), bool(sensor.blooming), f.h, f.w,
        _NO_DEAD if plan["dead_mask"] is None else plan["dead_mask"], f.raw, clamped_normal_table(), f.tail, f.tail_values,
        f.inv_gain, plan["offset_map"], sensor.adc_max, table_out, compiled.shape[1], flat_out)
    return compiled[:, compiled.shape[1] - f.w:]


def _compiled_scene_codes(f: _Frame, table_out: np.ndarray) -> None:
    """The lit pixels' codes into the compiled frame (:func:`starnav.sensor.kernels._scene_codes`): the background's ADU mean and
    variance there with the scene's mean and shot noise."""
    plan = f.plan
    kernels.kernel("scene_codes")(f.q, f.lam, plan["mean"], plan["sd"], _NO_STRAY if f.stray is None else f.stray_flat,
                                  _NO_STRAY if plan["stray_adu"] is None else plan["stray_adu"], f.inv_gain, f.sensor.adc_max,
                                  f.raw, clamped_normal_table(), table_out, f.w, f.compiled.shape[1], f.compiled.reshape(-1))


def _exact_charge(f: _Frame, uq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exact model's charge (numpy) on the pixels ``uq``: (pixels, charge, variance), capped at the full well or, with
    blooming, the over-full columns' rows that their spill reaches bloomed (:func:`starnav.sensor.detector.bloom_windows`),
    which join the exact pixels."""
    charge = functools.partial(_charge, f)
    e, var = charge(uq)
    over = e > f.full
    if f.sensor.blooming and over.any():
        uq, e, var = bloom_windows(uq, e, var, charge, f.h, f.w, float(f.sensor.full_well_e))
    else:
        np.minimum(e, f.full, out=e)
    return uq, e, var


def _clear_scratch(f: _Frame) -> None:
    """The scratch maps this frame wrote, all zero again."""
    if f.psf_on_scratch:
        s = f.signal
        kernels.kernel("clear_image")(np.asarray(s.index, dtype=np.int64), s.removed[0], s.added[0], _scratch(IMAGE_SCRATCH, f.n))
    if f.signal_e is not None:
        f.signal_e[f.q] = 0.0
    if f.var_e is not f.signal_e:
        f.var_e[f.q] = 0.0
    if f.cosmic_e is not None:
        f.cosmic_e[f.cos_idx] = 0.0


def _exact_adu(f: _Frame, uq: np.ndarray, e: np.ndarray, var: np.ndarray) -> np.ndarray:
    """The exact pixels' ADU before truncation: pixels at the full well and dead pixels hold read noise only, then
    (sqrt(var) x z + e) / gain + offset, clipped to 0..adc_max."""
    var[e >= f.full] = f.read2  # at the full well: its shot noise went into the spill (or was cut off), only the read noise left
    if f.plan["dead"] is not None:
        is_dead = f.plan["dead_mask"][uq]
        e[is_dead] = 0.0
        var[is_dead] = f.read2
    exact = np.sqrt(var)
    exact *= f.z_at(uq)
    exact += e
    exact *= f.inv_gain
    exact += f.plan["offset_map"][uq]
    np.clip(exact, 0.0, np.float32(f.sensor.adc_max), out=exact)
    return exact


def _compiled_frame(f: _Frame, uq: np.ndarray, exact: np.ndarray) -> np.ndarray:
    """The compiled background pass's frame with the scene's pixels (:func:`_compiled_scene_codes`, unless that pass coded
    them), then the exact ones."""
    table_out = compiled_table(f.develop)
    if not f.lit_in_pass:
        _compiled_scene_codes(f, table_out)
    compiled = f.compiled
    pad = compiled.shape[1] - f.w  # 1 for scanlines, 0 for ADU
    compiled.reshape(-1)[uq + (uq // f.w + 1) * pad] = table_out.take(exact.astype(np.uint16), mode="wrap")
    return compiled[:, pad:]


def _lit_adu(f: _Frame) -> np.ndarray:
    """The scene's pixels' ADU before truncation (numpy): the background's ADU mean and variance there (with this frame's
    stray light) with the scene's mean and shot noise, one Gaussian, clipped to 0..adc_max."""
    q, lam, inv_gain = f.q, f.lam, f.inv_gain
    rows = _gather_rows(f.packed, q) if f.rows is None else f.rows
    mq, vq = rows[:, 1], rows[:, 2]
    if f.stray is not None:  # this frame's mean and variance maps at q, as computed for every pixel
        sa = f.stray_flat[q]
        if f.stray_gain is None:
            sa *= inv_gain
        else:
            sa *= rows[:, 3]
        vq = sa * inv_gain
        vq += rows[:, 2]
        mq = sa
        mq += rows[:, 1]
    sq = lam * np.float32(inv_gain * inv_gain)
    sq += vq
    np.sqrt(sq, out=sq)
    sq *= f.z_at(q)
    sq += lam * inv_gain
    sq += mq
    np.clip(sq, 0.0, np.float32(f.sensor.adc_max), out=sq)
    return sq


def _numpy_frame(f: _Frame, uq: np.ndarray, exact: np.ndarray) -> np.ndarray:
    """The frame by numpy: every pixel's background (its codes from the bins' steps, or mean + sd x the normal draw, + 0.5,
    truncated, i.e. rounded), then the scene's pixels (:func:`_lit_adu`) and the exact ones."""
    sq = _lit_adu(f)
    h, w, develop = f.h, f.w, f.develop
    if f.steps is not None:  # developed: the background's codes from the bins, then the scene's and the exact pixels'
        codes = _developed_background(f.steps, f.raw)
        wide = f.steps[2]
        if wide.size:
            codes[wide] = _background_codes(f.plan, f.sensor, develop, f.z_at(wide), wide)
        codes[f.q] = develop.take(sq.astype(np.uint16), mode="wrap")
        codes[uq] = develop.take(exact.astype(np.uint16), mode="wrap")
        return codes.reshape(h, w)
    adu = _background_adu(f.z, f.sd, f.mean, f.safe, f.sensor.adc_max)
    adu[f.q] = sq.astype(np.uint16)
    adu[uq] = exact.astype(np.uint16)
    return adu.reshape(h, w) if develop is None else develop.take(adu, mode="wrap").reshape(h, w)
