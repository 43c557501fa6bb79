"""A body's centre of figure in one image, with its covariance, as an optical-navigation tool measures it.

:func:`measure_body` fits :mod:`starnav.solve.body_model`'s image of the body (a Lambert disc with
its terminator, or below ``RESOLVED_RADIUS_PX`` a point at its centre of light, blurred by the
renderer's pixel-integrated Gaussian PSF) plus a constant background to a window around the
guess, by weighted Gauss-Newton; the centre parameter *is* the centre of figure, so the phase
offset between light and figure is corrected by the model itself.  One path, four cases:

* ``psf``: unresolved (radius below ``LIMB_RADIUS_PX``), no pixel clipped: a PSF fit;
* ``limb``: a resolved disc: the lit limb and terminator fitted;
* ``saturated``: clipped pixels (``>= saturation``) are left out and the unclipped wings fit;
* ``blend``: another body (``others``) closer than ``BLEND_GAP_FWHM`` PSF FWHM edge to edge:
  fitted jointly but reported with an infinite covariance (no usable centre);
  farther neighbours in the window are fitted jointly and the centre is usable;
* ``rejected``: no signal, off the image, too few pixels, or the fit diverged (a note says which).

The covariance is the fit's (inverse Fisher information, scaled by the reduced chi-square
when that exceeds 1) plus the centre's linear response to the assumed 1-sigma errors of the
radius, the phase angle and the bright limb's direction (:data:`RADIUS_SIGMA_FRAC`,
:data:`PHASE_SIGMA_RAD`, :data:`LIMB_SIGMA_RAD`).  Pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from starnav.sky.phase import centre_of_light_offset
from starnav.solve.body_model import DiscShape, RotatedShape, Subgrid, body_subgrid, scaled, window_model

LIMB_RADIUS_PX = 2.5
"""A body of at least this radius (5 px across) is a resolved disc (kind ``limb``); smaller ones kind ``psf``."""
WING_SIGMAS = 4.0
"""The fit's window reaches this many PSF sigmas beyond the disc (and beyond the saturated core)."""
SEARCH_PX = 3.0
"""How far (px) the body may lie from its guess: the first window's extra margin."""
BLEND_GAP_FWHM = 1.0
"""Two bodies whose discs come closer than this many PSF FWHM (edge to edge) are a blend (see the bench)."""
DETECT_SNR = 5.0
"""The fitted flux must exceed this many of its own sigmas, else ``rejected`` (no signal)."""
SATURATED_FLOOR_PX = 0.002
"""Per-axis 1-sigma (px) added to a saturated disc's covariance: the model's own error in the far wings (see the bench)."""
SATURATED_POINT_FLOOR = 0.04
"""A saturated body modelled as a point (radius below ``POINT_RADIUS_PX``): per-axis 1-sigma floor per px of radius.

The wings of a real disc that small differ from a point's by its extent (measured: 0.037 R RMS per axis at 1000x)."""
MAX_ITERATIONS = 30
"""Gauss-Newton steps at most; the fit converges in 3-8 from the centroid start."""
CONVERGED_PX = 1e-4
"""The fit has converged when no centre moves by more than this (px) in one step."""
RADIUS_SIGMA_FRAC = 0.01
"""Assumed 1-sigma of the apparent radius, as a fraction (the mean radius against an oblate figure, the focal length)."""
PHASE_SIGMA_RAD = 0.005
"""Assumed 1-sigma of the phase angle (rad): the prior position's error seen from the body."""
LIMB_SIGMA_RAD = 0.005
"""Assumed 1-sigma of the bright limb's direction in the image (rad)."""
_FD = 1e-3
"""Finite-difference step of the responses to radius (relative), phase and limb angle (rad)."""


@dataclass(frozen=True)
class Neighbour:
    """Another body near the one measured: its guessed centre (px), radius (px), phase (rad) and bright-limb direction."""

    col: float
    row: float
    radius_px: float
    phase_rad: float = 0.0
    limb_dir: tuple[float, float] = (1.0, 0.0)
    shape: DiscShape | None = None
    """Its disc's layout on the pixels (:func:`starnav.solve.body_geometry.project_body`); None: a circle lit towards ``limb_dir``."""


@dataclass(frozen=True)
class BodyCentre:
    """A measured centre of figure (image px, pixel (c, r) covering [c, c + 1) x [r, r + 1)) and its 2x2 covariance (px^2).

    ``kind``: ``psf``, ``limb``, ``saturated``, ``blend`` or ``rejected`` (the last two with an
    infinite covariance); ``note``: a short reason, for the solve CSV; ``flux``: the fitted
    total signal (image units); ``chi2``: the fit's reduced chi-square; ``npix``: pixels fitted;
    ``saturated``: clipped pixels left out.
    """

    col: float
    row: float
    cov: np.ndarray
    kind: str
    note: str
    flux: float = float("nan")
    chi2: float = float("nan")
    npix: int = 0
    saturated: int = 0
    neighbours: tuple[tuple[float, float], ...] = field(default=())

    @property
    def usable(self) -> bool:
        """True for a centre the solver may use (kinds ``psf``, ``limb``, ``saturated``)."""
        return self.kind in ("psf", "limb", "saturated")

    @property
    def sigma(self) -> float:
        """Per-axis 1-sigma (px): the root of the covariance's mean diagonal."""
        return math.sqrt(0.5 * (float(self.cov[0, 0]) + float(self.cov[1, 1])))


def _rejected(col: float, row: float, note: str, **kw) -> BodyCentre:
    return BodyCentre(col=float(col), row=float(row), cov=np.diag([np.inf, np.inf]), kind="rejected", note=note, **kw)


@dataclass
class _Body:
    col: float
    row: float
    radius: float
    phase: float
    shape: DiscShape
    grid: Subgrid
    flux: float = 0.0


def measure_body(image: np.ndarray, guess_col: float, guess_row: float, radius_px: float, phase_rad: float,
                 limb_dir: Sequence[float] | np.ndarray, psf_sigma: float, saturation: float, noise_sigma: float | np.ndarray,
                 others: Sequence[Neighbour] = (), *, shape: DiscShape | None = None, gain: float | None = None,
                 search_px: float = SEARCH_PX,
                 radius_sigma_frac: float = RADIUS_SIGMA_FRAC, phase_sigma_rad: float = PHASE_SIGMA_RAD,
                 limb_sigma_rad: float = LIMB_SIGMA_RAD, saturated_floor_px: float | None = None,
                 censored_at: float | None = None) -> BodyCentre:
    """Centre of figure of a body near (``guess_col``, ``guess_row``) in ``image``, with its covariance.

    ``image``: one linear plane (rows, cols), e.g. luminance; ``radius_px``: the body's apparent
    radius (px, from the ephemeris); ``phase_rad``: its phase angle (Sun-body-probe);
    ``limb_dir``: image (col, row) vector from the centre towards the bright limb;
    ``psf_sigma``: the Gaussian PSF's sigma (px); ``saturation``: the level at or above which a
    pixel is clipped (left out of the fit); ``noise_sigma``: the background noise per pixel
    (scalar or an array like ``image``); ``others``: nearby bodies (:class:`Neighbour`), fitted
    jointly when in the window; ``gain``: electrons per image unit for the body's own shot
    noise in the weights (None: background noise only); ``search_px``: how far from the guess
    the body may lie; the three ``*_sigma*``: assumed 1-sigma errors of the radius (relative),
    phase and limb direction, propagated into the covariance; ``saturated_floor_px``: the per-axis 1-sigma added to
    a clipped body's covariance for the model's error in the far wings (None: SATURATED_FLOOR_PX, and for a point
    SATURATED_POINT_FLOOR per px of radius, measured on independent images of true discs; images drawn with this
    model itself, as starnav's renderers draw bodies, need less).  Never raises for an image: a
    failure is a ``rejected`` :class:`BodyCentre` with a note; bad arguments raise ValueError.
    ``censored_at``: a quantised image's lowest code (0 for a PNG): a clipped body's pixels at or below it are left
    out of its fit, since their light was anywhere below half a code (taken as a measurement of 0, the faintest wing
    pixels of Venus at mag -8 all rounded down and its centre ended 0.003 px off, its flux 6% low).
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"measure_body: image must be one 2-D plane, got shape {img.shape}")
    for name, value in (("radius_px", radius_px), ("psf_sigma", psf_sigma), ("saturation", saturation),
                        ("guess_col", guess_col), ("guess_row", guess_row), ("phase_rad", phase_rad)):
        if not np.isfinite(value):
            raise ValueError(f"measure_body: {name} must be finite, got {value!r}")
    if radius_px < 0 or psf_sigma <= 0:
        raise ValueError(f"measure_body: radius_px must be >= 0 and psf_sigma > 0, got {radius_px!r}, {psf_sigma!r}")
    noise = np.asarray(noise_sigma, dtype=np.float64)
    if noise.shape not in ((), img.shape) or not np.all(noise > 0):
        raise ValueError("measure_body: noise_sigma must be > 0, a scalar or an array shaped like the image")
    height, width = img.shape
    r_main = float(radius_px)
    reach = r_main + WING_SIGMAS * psf_sigma
    if not (-reach <= guess_col <= width + reach and -reach <= guess_row <= height + reach):
        return _rejected(guess_col, guess_row, "off the image")
    shape = DiscShape(r_main, limb_dir) if shape is None else shape
    main = _Body(float(guess_col), float(guess_row), r_main, float(phase_rad), shape, body_subgrid(r_main, phase_rad, shape))
    nbs = []
    for o in others:
        o_shape = DiscShape(o.radius_px, o.limb_dir) if o.shape is None else o.shape
        nbs.append(_Body(float(o.col), float(o.row), float(o.radius_px), float(o.phase_rad), o_shape,
                         body_subgrid(o.radius_px, o.phase_rad, o_shape)))

    # Start: the background-subtracted centroid of the light near the guess (the centre of light), moved to the figure.
    start = _centroid_start(img, main, nbs, psf_sigma, saturation, noise, search_px)
    if start is None:
        return _rejected(guess_col, guess_row, "no signal near the guess")
    main.col, main.row, n_sat, r_sat = start
    # The window: the disc, the saturated core and WING_SIGMAS PSF sigmas around it; neighbours reaching it join the fit.
    half = max(_extent(main), r_sat) + WING_SIGMAS * psf_sigma + 2.0
    c0, c1 = int(math.floor(main.col - half)), int(math.ceil(main.col + half))
    r0, r1 = int(math.floor(main.row - half)), int(math.ceil(main.row + half))
    joint = [b for b in nbs if _reaches(b, psf_sigma, c0, c1, r0, r1)]
    for b in joint:
        hb = _extent(b) + WING_SIGMAS * psf_sigma + 1.0
        c0, c1 = min(c0, int(math.floor(b.col - hb))), max(c1, int(math.ceil(b.col + hb)))
        r0, r1 = min(r0, int(math.floor(b.row - hb))), max(r1, int(math.ceil(b.row + hb)))
    c0, c1, r0, r1 = max(c0, 0), min(c1, width), max(r0, 0), min(r1, height)
    if c1 - c0 < 3 or r1 - r0 < 3:
        return _rejected(main.col, main.row, "the window is off the image")
    data = img[r0:r1, c0:c1].astype(np.float64)
    var = (noise if noise.ndim == 0 else noise[r0:r1, c0:c1]) ** 2 * np.ones_like(data)
    clipped = data >= saturation
    valid = np.isfinite(data) & ~clipped
    if censored_at is not None and clipped.any():  # a quantised image's lowest code: light anywhere below it, not a value
        valid &= data > censored_at
    own_clipped = int((clipped & _nearest_is_main(main, joint, c0, r0, data.shape)).sum())  # a neighbour's are its own
    if own_clipped:  # the wings alone carry the centre: the model on a finer subgrid, the models' floor added below
        main.grid = body_subgrid(r_main, phase_rad, main.shape, fine=True)
    bodies = [main, *joint]
    n_params = 3 * len(bodies) + 1
    if int(valid.sum()) < n_params + 4:
        return _rejected(main.col, main.row, f"{int(valid.sum())} unclipped pixels to fit", saturated=int(clipped.sum()))
    fit = _gauss_newton(data, var, valid, bodies, c0, r0, psf_sigma, gain, search_px)
    if isinstance(fit, str):
        return _rejected(main.col, main.row, fit, saturated=int(clipped.sum()))
    ginv, jac, w, chi2, steps = fit
    cov = ginv[:2, :2] * max(1.0, chi2)
    kw = dict(flux=main.flux, chi2=chi2, npix=int(valid.sum()), saturated=int(clipped.sum()),
              neighbours=tuple((b.col, b.row) for b in joint))
    flux_sigma = math.sqrt(max(ginv[2, 2] * max(1.0, chi2), 0.0))
    if not main.flux > DETECT_SNR * flux_sigma:
        return _rejected(main.col, main.row, f"no signal (flux {main.flux:.3g} at {main.flux / max(flux_sigma, 1e-300):.1f} sigma)", **kw)
    cov = cov + _systematics(main, ginv, jac, w, valid, c0, r0, data.shape, psf_sigma,
                             radius_sigma_frac, phase_sigma_rad, limb_sigma_rad, fine=bool(own_clipped))
    if own_clipped:
        if saturated_floor_px is not None:
            floor = float(saturated_floor_px)
        else:
            floor = SATURATED_FLOOR_PX if main.grid.step > 0 else max(SATURATED_FLOOR_PX, SATURATED_POINT_FLOOR * r_main)
        cov = cov + np.eye(2) * floor ** 2
    fwhm = 2.0 * math.sqrt(2.0 * math.log(2.0)) * psf_sigma
    gaps = [math.hypot(b.col - main.col, b.row - main.row) - main.radius - b.radius for b in joint]
    if any(g < BLEND_GAP_FWHM * fwhm for g in gaps):
        return BodyCentre(col=main.col, row=main.row, cov=np.diag([np.inf, np.inf]), kind="blend",
                          note=f"blend: a body {min(gaps):.1f} px away edge to edge (< {BLEND_GAP_FWHM:g} FWHM)", **kw)
    kind = "saturated" if own_clipped else ("psf" if r_main < LIMB_RADIUS_PX else "limb")
    note = f"{kind} fit, {steps} steps, chi2 {chi2:.2f}"
    if clipped.any():
        note += f", {int(clipped.sum())} clipped px left out"
    if joint:
        note += f", fitted with {len(joint)} neighbour(s) {min(gaps):.1f} px away"
    return BodyCentre(col=main.col, row=main.row, cov=cov, kind=kind, note=note, **kw)


def _nearest_is_main(main: _Body, others: list[_Body], c0: int, r0: int, shape: tuple[int, int]) -> np.ndarray:
    """Window pixels nearer the main body's disc than any other's (distance to each disc's edge)."""
    cols, rows = np.meshgrid(c0 + np.arange(shape[1]) + 0.5, r0 + np.arange(shape[0]) + 0.5)
    d_main = np.hypot(cols - main.col, rows - main.row) - _extent(main)
    mine = np.ones(shape, dtype=bool)
    for b in others:
        mine &= d_main <= np.hypot(cols - b.col, rows - b.row) - _extent(b)
    return mine


def _extent(b: _Body) -> float:
    """Half the largest extent (px) of a body's disc on the pixels."""
    return max(b.radius, b.shape.half_col, b.shape.half_row)


def _reaches(b: _Body, sigma: float, c0: int, c1: int, r0: int, r1: int) -> bool:
    """Whether a neighbour's light (disc plus WING_SIGMAS PSF sigmas) reaches the window [c0, c1) x [r0, r1)."""
    hb = _extent(b) + WING_SIGMAS * sigma
    return b.col + hb > c0 and b.col - hb < c1 and b.row + hb > r0 and b.row - hb < r1


def _centroid_start(img: np.ndarray, main: _Body, nbs: list[_Body], sigma: float, saturation: float, noise: np.ndarray,
                    search_px: float) -> tuple[float, float, int, float] | None:
    """(col, row) start of the centre of figure, the clipped pixels near it and their radius; None without signal."""
    height, width = img.shape
    half = _extent(main) + WING_SIGMAS * sigma + search_px
    c0, c1 = max(int(math.floor(main.col - half)), 0), min(int(math.ceil(main.col + half)), width)
    r0, r1 = max(int(math.floor(main.row - half)), 0), min(int(math.ceil(main.row + half)), height)
    if c1 - c0 < 3 or r1 - r0 < 3:
        return None
    data = img[r0:r1, c0:c1].astype(np.float64)
    nz = noise if noise.ndim == 0 else noise[r0:r1, c0:c1]
    cols, rows = np.meshgrid(np.arange(c0, c1) + 0.5, np.arange(r0, r1) + 0.5)
    finite = np.isfinite(data)
    border = np.zeros_like(finite)
    border[[0, -1], :] = True
    border[:, [0, -1]] = True
    ring = border & finite & (data < saturation)
    bkg = float(np.median(data[ring])) if ring.any() else 0.0
    mine = finite & _nearest_is_main(main, nbs, c0, r0, data.shape)  # pixels nearer another body's disc are its own
    signal = np.where(mine, np.minimum(data, saturation) - bkg, 0.0)
    lit = signal > 3.0 * nz
    if not lit.any() or float(signal[lit].sum()) < DETECT_SNR * float(np.sqrt(np.sum((nz * np.ones_like(data))[lit] ** 2))):
        return None
    s = np.where(lit, signal, 0.0)
    total = float(s.sum())
    col_l, row_l = float((s * cols).sum() / total), float((s * rows).sum() / total)
    off = main.shape.from_disc(centre_of_light_offset(main.phase), 0.0)
    clipped = mine & finite & (data >= saturation)
    n_sat = int(clipped.sum())
    r_sat = math.sqrt(n_sat / math.pi) if n_sat else 0.0
    return col_l - float(off[0]), row_l - float(off[1]), n_sat, r_sat


def _models(bodies: list[_Body], c0: int, r0: int, shape: tuple[int, int], sigma: float, derivative: bool):
    out = []
    for b in bodies:
        out.append(window_model(b.grid, b.col, b.row, c0, r0, shape[1], shape[0], sigma, derivative))
    return out


def _gauss_newton(data: np.ndarray, var: np.ndarray, valid: np.ndarray, bodies: list[_Body], c0: int, r0: int, sigma: float,
                  gain: float | None, search_px: float):
    """Fit (col, row, flux) of every body and a common background; (cov, jac, weights, chi2, steps) or a failure note."""
    n_b = len(bodies)
    starts = [(b.col, b.row) for b in bodies]
    d = data[valid]
    # Fluxes and background first, linear at the start positions.
    models = _models(bodies, c0, r0, data.shape, sigma, False)
    lin = np.stack([m[0][valid] for m in models] + [np.ones(d.size)], axis=1)
    wl = 1.0 / var[valid]
    sol, *_ = np.linalg.lstsq(lin * np.sqrt(wl)[:, None], d * np.sqrt(wl), rcond=None)
    for b, f in zip(bodies, sol[:n_b]):
        b.flux = max(float(f), 1e-12)
    bkg = float(sol[-1])
    steps = 0
    ginv = jac = w = None
    limit = max(search_px, 1.0) + 1.0
    for it in range(MAX_ITERATIONS + 1):
        models = _models(bodies, c0, r0, data.shape, sigma, True)
        model = bkg + sum(b.flux * m[0] for b, m in zip(bodies, models))
        w = 1.0 / var[valid]
        if gain is not None and gain > 0:  # the bodies' own shot noise, from the model (unbiased weights)
            w = 1.0 / (var[valid] + np.maximum(model[valid] - bkg, 0.0) / gain)
        cols = []
        for b, (m, dc, dr) in zip(bodies, models):
            cols += [b.flux * dc[valid], b.flux * dr[valid], m[valid]]
        jac = np.stack(cols + [np.ones(d.size)], axis=1)
        a = jac.T @ (jac * w[:, None])
        a += np.eye(a.shape[0]) * 1e-12 * max(float(np.trace(a)), 1e-300)
        try:
            ginv = np.linalg.inv(a)
        except np.linalg.LinAlgError:
            return "singular fit"
        r = d - model[valid]
        chi2 = float(np.sum(w * r * r)) / max(d.size - a.shape[0], 1)
        if it == MAX_ITERATIONS:
            return f"did not converge in {MAX_ITERATIONS} steps"
        step = ginv @ (jac.T @ (w * r))
        if not np.all(np.isfinite(step)):
            return "fit diverged (non-finite step)"
        moved = 0.0
        for k, b in enumerate(bodies):
            dc, dr = (float(np.clip(s, -0.5, 0.5)) for s in step[3 * k:3 * k + 2])
            b.col += dc
            b.row += dr
            b.flux = max(b.flux + float(step[3 * k + 2]), 1e-3 * b.flux)
            moved = max(moved, abs(dc), abs(dr))
            if math.hypot(b.col - starts[k][0], b.row - starts[k][1]) > limit + b.radius:
                return f"fit diverged ({'the body' if k == 0 else 'a neighbour'} ran off its start)"
        bkg += float(step[-1])
        steps = it + 1
        if moved < CONVERGED_PX:
            break
    # The final covariance at the converged parameters.
    models = _models(bodies, c0, r0, data.shape, sigma, True)
    model = bkg + sum(b.flux * m[0] for b, m in zip(bodies, models))
    if gain is not None and gain > 0:
        w = 1.0 / (var[valid] + np.maximum(model[valid] - bkg, 0.0) / gain)
    cols = []
    for b, (m, dc, dr) in zip(bodies, models):
        cols += [b.flux * dc[valid], b.flux * dr[valid], m[valid]]
    jac = np.stack(cols + [np.ones(d.size)], axis=1)
    a = jac.T @ (jac * w[:, None]) + np.eye(jac.shape[1]) * 1e-12 * max(float(np.trace(jac.T @ (jac * w[:, None]))), 1e-300)
    ginv = np.linalg.inv(a)
    r = d - model[valid]
    chi2 = float(np.sum(w * r * r)) / max(d.size - a.shape[0], 1)
    return ginv, jac, w, chi2, steps


def _systematics(main: _Body, ginv: np.ndarray, jac: np.ndarray, w: np.ndarray, valid: np.ndarray, c0: int, r0: int,
                 shape: tuple[int, int], sigma: float, radius_frac: float, phase_sigma: float, limb_sigma: float,
                 fine: bool = False) -> np.ndarray:
    """Covariance (2x2) the centre inherits from 1-sigma errors of the radius, phase and limb direction (linear response)."""
    base = window_model(main.grid, main.col, main.row, c0, r0, shape[1], shape[0], sigma)[0]
    out = np.zeros((2, 2))
    perturbed = []
    if radius_frac > 0 and main.radius > 0:
        perturbed.append((scaled(main.grid, 1.0 + _FD), radius_frac / _FD))
    if phase_sigma > 0 and main.radius > 0:
        a = main.phase + _FD if main.phase + _FD <= math.pi else main.phase - _FD
        perturbed.append((body_subgrid(main.radius, a, main.shape, fine), phase_sigma / _FD))
    if limb_sigma > 0 and main.radius > 0 and main.phase > 0:
        perturbed.append((body_subgrid(main.radius, main.phase, RotatedShape(main.shape, _FD), fine), limb_sigma / _FD))
    for grid, scale in perturbed:
        dm = (window_model(grid, main.col, main.row, c0, r0, shape[1], shape[0], sigma)[0] - base)[valid] * main.flux
        shift = (ginv @ (jac.T @ (w * dm)))[:2] * scale  # the fitted centre's change for a 1-sigma error
        out += np.outer(shift, shift)
    return out
