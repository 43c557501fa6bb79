"""The probe pose fitted to matched star centroids: robust Levenberg-Marquardt on pixel residuals.

The pose is a parameter vector ``(x, z, y, yaw_deg)`` (label units: 1e6 km and
degrees); any of them can be held fixed.  Predicted pixels come from
:mod:`starnav.geometry.frames` alone (:func:`starnav.geometry.frames.apparent_directions` and
:func:`starnav.geometry.frames.project`), so the fit uses the renderers' own geometry for
every camera the frames module knows.  Jacobians are central differences.
Outliers are down-weighted by Huber's loss (iteratively reweighted least
squares, scale from the median absolute residual).  The covariance is
the sandwich ``A^-1 B A^-1`` of the weighted normal matrix and the residuals: the
fit's own 1-sigma, which for white Gaussian centroid noise equals the Cramer-Rao
bound of :mod:`starnav.observe`.  Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from starnav.config import uses_seed_geometry
from starnav.geometry.frames import (
    aberrate,
    apparent_directions,
    camera_axes,
    focal_length_px,
    label_to_world,
    project,
    rotation_vector_matrix,
    yaw_rotation,
)

PARAMS = ("x", "z", "y", "yaw_deg")
STEPS = np.array([0.5, 0.5, 0.5, 0.01])
"""Central-difference half-steps per parameter (1e6 km, 1e6 km, degrees): pixel motion is linear far beyond them."""
HUBER_K = 2.0
"""Huber threshold in robust sigmas: residuals beyond it get weight k/|r|."""


@dataclass(frozen=True)
class CameraMatches:
    """Detections of one camera paired with catalogue stars: detected pixel (col, row) and the Sky index."""

    col: np.ndarray
    row: np.ndarray
    star: np.ndarray
    eligible: int = 0
    """How many catalogue stars could have been matched (projected inside, uncrowded)."""
    sigma: np.ndarray | None = None
    """Per-star centroid 1-sigma (px) from the detector, when it estimates one: the fit then weights each star by 1/sigma^2."""
    camera: str | None = None
    """The camera, when the matches' key is not its name (body matches are keyed ``camera:bodies``)."""
    saturated: np.ndarray | None = None
    """Per star, whether its detection is saturated (its ``sigma`` then is at least SATURATED_SIGMA_PX in a calibrated fit)."""
    bodies: bool = False
    """True: ``star`` indexes the model's :class:`Beacons` (solar-system bodies), and ``sigma`` is each one's
    absolute centroid 1-sigma in px (required): the fit weights them by it and its covariance uses it."""

    def __len__(self) -> int:
        return int(self.star.shape[0])


@dataclass(frozen=True)
class Beacons:
    """Solar-system bodies as beacons: light-time vectors from a probe at ``origin`` (world, 1e6 km).

    From a probe at ``position`` a body is seen along ``vectors - (position - origin)``
    (the light time held at the origin's: a few metres per km of displacement).
    """

    vectors: np.ndarray
    origin: np.ndarray

    def directions(self, index: np.ndarray, position: np.ndarray) -> np.ndarray:
        """Unit directions (unaberrated) of bodies ``index`` from ``position``."""
        v = self.vectors[np.asarray(index, dtype=np.int64)] - (np.asarray(position) - self.origin)[None, :]
        return v / np.linalg.norm(v, axis=1, keepdims=True)


@dataclass(frozen=True)
class PoseFit:
    """A fitted pose: parameters, their covariance, residual statistics and per-star weights."""

    theta: np.ndarray
    cov: np.ndarray
    rms_px: float
    sigma_px: float
    matched: dict[str, int]
    residuals: dict[str, np.ndarray]
    free: tuple[bool, ...]
    iterations: int

    @property
    def std(self) -> np.ndarray:
        """1-sigma of each parameter (inf where the data do not constrain it)."""
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))


class PoseModel:
    """Pixel positions of catalogue stars in each camera as a function of the pose parameters.

    Yaw-only attitudes: ``theta = (x, z, y, yaw_deg)``.  Any attitude:
    ``theta = (x, z, y, r1, r2, r3)``, the attitude being ``reference @ R(r)`` with ``r`` a
    rotation vector (radians) in the body frame about the model's reference attitude.
    ``velocity`` (km/s, world) aberrates the apparent directions when set.
    """

    def __init__(self, sky, resolution: int, fov_deg: float, rig=None, yaw_only: bool = True, fit_velocity: bool = False):
        from starnav.geometry.rigs import builtin_rig

        self.sky = sky
        self.resolution = int(resolution)
        self.fov_deg = float(fov_deg)
        self.rig = rig if rig is not None else builtin_rig("seed", self.resolution, self.fov_deg)
        self.yaw_only = bool(yaw_only)
        self.seed_geometry = uses_seed_geometry(self.rig.name, self.yaw_only)
        self.reference = np.eye(3)
        self.velocity: np.ndarray | None = None
        self.beacons: Beacons | None = None
        """Bodies that matches with ``bodies=True`` refer to (set by the solver per sample)."""
        self.fit_velocity = bool(fit_velocity)
        """With it, ``theta`` gains (vx, vy, vz) in km/s: the velocity seen through stellar aberration
        (after yaw for yaw-only attitudes: the solver asks for it there only with bodies in the sky)."""
        self.velocity_at = 4 if self.yaw_only else 6
        if self.yaw_only:
            self.steps = STEPS if not self.fit_velocity else np.r_[STEPS, [0.5] * 3]
        else:
            self.steps = np.array([0.5, 0.5, 0.5, 1e-5, 1e-5, 1e-5] + [0.5] * (3 * self.fit_velocity))

    @staticmethod
    def position(theta: np.ndarray) -> np.ndarray:
        """World position of the probe for parameters ``theta``."""
        return label_to_world(float(theta[0]), float(theta[1]), float(theta[2]))

    def attitude(self, theta: np.ndarray) -> np.ndarray:
        """Body-to-world rotation for parameters ``theta``."""
        if self.yaw_only:
            return yaw_rotation(float(theta[3]))
        return self.reference @ rotation_vector_matrix(theta[3:6])

    def size(self, camera: str) -> tuple[int, int]:
        """(width, height) of a camera's images."""
        cam = self.rig.camera(camera)
        return cam.width, cam.height

    def pixels(self, theta: np.ndarray, camera: str, star: np.ndarray, margin: float = 0.0,
               bodies: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(col, row, inside) of the Sky stars ``star`` (or, with ``bodies``, the Beacons) in ``camera`` for ``theta``."""
        star = np.asarray(star, dtype=np.int64)
        if bodies:
            dirs = self.beacons.directions(star, self.position(theta))
        else:
            dirs = apparent_directions(self.sky.unit[star], self.sky.distance[star], self.position(theta))
        velocity = theta[self.velocity_at:self.velocity_at + 3] if self.fit_velocity else self.velocity
        if velocity is not None:
            dirs = aberrate(dirs, velocity)
        if self.seed_geometry:
            return project(dirs, float(theta[3]), camera, self.resolution, self.fov_deg, margin)
        return self.rig.camera(camera).project(dirs, self.attitude(theta), margin)

    def predict(self, theta: np.ndarray, matches: Mapping[str, CameraMatches]) -> np.ndarray:
        """Stacked (col, row) predictions, camera after camera, of all matched stars: shape (2 n,)."""
        parts = []
        for camera, m in matches.items():
            col, row, _ = self.pixels(theta, m.camera or camera, m.star, bodies=m.bodies)
            parts.append(np.stack([col, row], axis=1).ravel())
        return np.concatenate(parts) if parts else np.zeros(0)

    def jacobian(self, theta: np.ndarray, matches: Mapping[str, CameraMatches]) -> np.ndarray:
        """d predictions / d theta: shape (2 n, len(theta)).

        Analytic for the seed's geometry without aberration (the pinhole's quotient rule,
        checked against central differences of frames.project in a test); central
        differences otherwise.
        """
        if self.seed_geometry and self.velocity is None and not self.fit_velocity and not any(m.bodies for m in matches.values()):
            return self._seed_jacobian(theta, matches)
        cols = []
        for k, h in enumerate(self.steps):
            plus, minus = theta.copy(), theta.copy()
            plus[k] += h
            minus[k] -= h
            cols.append((self.predict(plus, matches) - self.predict(minus, matches)) / (2 * h))
        return np.stack(cols, axis=1)


    def _seed_jacobian(self, theta: np.ndarray, matches: Mapping[str, CameraMatches]) -> np.ndarray:
        """Exact derivatives of (col, row) with respect to (x, z, y, yaw_deg) for yaw-only seed cameras."""
        f = focal_length_px(self.resolution, self.fov_deg)
        p = self.position(theta)
        z_hat = np.array([0.0, 0.0, 1.0])
        parts = []
        for camera, m in matches.items():
            right, up, fwd = camera_axes(float(theta[3]), camera)
            star = np.asarray(m.star, dtype=np.int64)
            v = self.sky.distance[star, None] * self.sky.unit[star] - p[None, :]  # the pinhole ignores |v|
            a, b, c = v @ right, v @ up, v @ fwd
            c2 = c * c
            jac = np.empty((len(star), 2, 4))
            # position: dv/dp = -I; label (x, z, y) = world (X, Y, Z)
            jac[:, 0, :3] = f * (-right[None, :] * c[:, None] + a[:, None] * fwd[None, :]) / c2[:, None]
            jac[:, 1, :3] = -f * (-up[None, :] * c[:, None] + b[:, None] * fwd[None, :]) / c2[:, None]
            # yaw: every axis turns about world Z, d(axis)/d(yaw) = z x axis per radian
            da, db, dc = v @ np.cross(z_hat, right), v @ np.cross(z_hat, up), v @ np.cross(z_hat, fwd)
            k = np.pi / 180.0
            jac[:, 0, 3] = k * f * (da * c - a * dc) / c2
            jac[:, 1, 3] = -k * f * (db * c - b * dc) / c2
            parts.append(jac.reshape(-1, 4))
        return np.concatenate(parts) if parts else np.zeros((0, 4))


def observed(matches: Mapping[str, CameraMatches]) -> np.ndarray:
    """Stacked detected (col, row) of all matches, in the order of :meth:`PoseModel.predict`."""
    parts = [np.stack([m.col, m.row], axis=1).ravel() for m in matches.values()]
    return np.concatenate(parts) if parts else np.zeros(0)


MIN_STAR_SIGMA_PX = 0.002
"""No star's centroid 1-sigma is taken below this (px per axis): the detector now and then reports a sigma a million
times below the others' (3e-7 px for a faint star near the border; one such star pinned a 512 px fit 1.2e6 km from
the truth), where the brightest unsaturated stars' honest sigmas are 0.005-0.01 px (docs/results/solve_sigmas.md)."""


def star_scales(matches: Mapping[str, CameraMatches]) -> np.ndarray | None:
    """Per-star relative centroid sigmas (mean 1/s^2 = 1) when every camera's matches carry ``sigma``, else None.

    Non-finite sigmas take the largest finite one, none is below MIN_STAR_SIGMA_PX; the normalisation keeps ``sigma_px``
    in px (the uniform-weight equivalent).
    """
    s = _detector_sigmas(matches)
    return None if s is None else s * math.sqrt(float(np.mean(1.0 / s**2)))


def _detector_sigmas(matches: Mapping[str, CameraMatches]) -> np.ndarray | None:
    """The matches' centroid sigmas in camera order (px), when every camera carries them: non-finite or non-positive
    ones take the largest finite one, none is below MIN_STAR_SIGMA_PX; None when any camera has none."""
    parts = [m.sigma for m in matches.values()]
    if not parts or any(p is None for p in parts):
        return None
    s = np.concatenate([np.asarray(p, dtype=np.float64) for p in parts])
    ok = np.isfinite(s) & (s > 0)
    if not ok.any():
        return None
    return np.maximum(np.where(ok, s, s[ok].max()), MIN_STAR_SIGMA_PX)


SATURATED_SIGMA_PX = 0.04
"""Centroid 1-sigma per axis (px) of a saturated star at least: its clipped, bloomed profile is fitted with the
unsaturated PSF's, and the detector's own sigma for it (0.003-0.008 px) is 6-10x below the scatter of its
residuals at the true pose (0.017-0.052 px per axis at 128 px, 0.002-0.012 px at 512 px, `startracker` and
`cheap` frames, seed 0: docs/results/solve_sigmas.md).  The same bright stars are in view pose after pose,
so their error is a bias the fit would otherwise trust (a mean yaw error of -11" at 128 px)."""


def star_sigmas(matches: Mapping[str, CameraMatches]) -> np.ndarray | None:
    """Per-star centroid 1-sigma (px per axis) when every camera's matches carry one (else None): the detector's, and
    at least SATURATED_SIGMA_PX for a saturated star.

    Non-finite or non-positive sigmas take the largest finite one; none is below MIN_STAR_SIGMA_PX.
    """
    s = _detector_sigmas(matches)
    if s is None:
        return None
    sat = np.concatenate([np.zeros(len(m), dtype=bool) if m.saturated is None else np.asarray(m.saturated, dtype=bool)
                          for m in matches.values()])
    return np.where(sat, np.maximum(s, SATURATED_SIGMA_PX), s)


FLOOR_TRIM = 25.0
"""Stars whose squared residual length is beyond this many per-axis variances (5 sigma) do not set the floor."""


def centroid_floor_variance(resid: np.ndarray, jac: np.ndarray, var: np.ndarray, rounds: int = 8) -> float:
    """The variance (px^2 per axis) added to every star's so that the fit's residuals are those of the noise.

    The detector's per-star sigma is its photon-noise bound; flat-field and pixel-phase errors, a PSF unlike
    the fitted one or saturation add a scatter it does not know of, which matters most for the bright stars
    that would otherwise carry the fit.  ``resid``: the (col, row) residuals after the fit (2n), ``jac``: the
    fit's Jacobian in its free parameters (2n x p), ``var``: the detector's per-axis variances (n).  Each
    squared residual length is divided by ``1 - h`` (``h`` its leverage in the weighted fit: a star that
    pulls the fit to itself leaves a small residual) and ``f2 >= 0`` is the maximum-likelihood floor of
    ``var + f2`` for those residuals, with stars beyond FLOOR_TRIM variances (wrong matches) left out.
    0 when the detector's sigmas already explain the residuals.
    """
    n = var.size
    if n == 0 or jac.shape[0] != 2 * n:
        return 0.0
    norm2 = resid[0::2] ** 2 + resid[1::2] ** 2
    f2 = max(0.0, float(np.median(0.5 * norm2 - var)))  # a robust start: the trim then keeps the bright stars
    for _ in range(rounds):
        w = np.repeat(1.0 / (var + f2), 2)
        a = jac.T @ (jac * w[:, None])
        try:
            a_inv = np.linalg.pinv(a)
        except np.linalg.LinAlgError:
            return f2
        h = np.einsum("ij,jk,ik->i", jac, a_inv, jac) * w  # leverage of each coordinate
        lev = np.clip(0.5 * (h[0::2] + h[1::2]), 0.0, 0.95)
        t = norm2 / (1.0 - lev)
        keep = t <= FLOOR_TRIM * (var + f2)
        if keep.sum() < 3:
            return f2
        new = _ml_floor(t[keep], var[keep])
        if abs(new - f2) <= 1e-3 * max(new, 1e-30):
            return new
        f2 = new
    return f2


def _ml_floor(t: np.ndarray, v: np.ndarray) -> float:
    """The f2 >= 0 where the log-likelihood of squared lengths ``t`` (2 dof each) of per-axis variance ``v + f2`` peaks."""
    def score(f: float) -> float:  # 2 d log L / d f2
        return float(np.sum(t / (v + f) ** 2 - 2.0 / (v + f)))

    if score(0.0) <= 0.0:
        return 0.0
    lo, hi = 0.0, float(np.max(t)) + 1e-30
    for _ in range(60):  # bisection on the score's sign
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if score(mid) > 0.0 else (lo, mid)
    return 0.5 * (lo + hi)


def _information_inverse(jac: np.ndarray, w2: np.ndarray) -> np.ndarray:
    """``(J^T W J)^-1`` with Jacobi scaling; parameters the data cannot fix come back with huge variances, never NaN."""
    a = jac.T @ (jac * w2[:, None])
    d = np.sqrt(np.clip(np.diag(a), 1e-300, None))
    try:
        inv = np.linalg.inv(a / np.outer(d, d) + 1e-15 * np.eye(len(d)))
    except np.linalg.LinAlgError:
        inv = np.linalg.pinv(a / np.outer(d, d))
    return inv / np.outer(d, d)


def huber_weights(residual_norm: np.ndarray, scale: float, k: float = HUBER_K) -> np.ndarray:
    """Huber IRLS weights of per-star residual lengths for a robust scale."""
    t = residual_norm / max(scale, 1e-12)
    return np.where(t <= k, 1.0, k / np.maximum(t, 1e-12))


def robust_scale(residual_norm: np.ndarray) -> float:
    """Per-coordinate robust sigma from per-star residual lengths (Rayleigh median: 1.1774 sigma)."""
    if residual_norm.size == 0:
        return math.inf
    return float(np.median(residual_norm) / 1.1774)


def _covariance(jac: np.ndarray, w2: np.ndarray, resid: np.ndarray, known_var: np.ndarray | None = None) -> np.ndarray:
    """Sandwich covariance ``A^-1 B A^-1``, ``A = J^T W J``, ``B = J^T W^2 diag(r^2) J``, with Jacobi scaling.

    For unit weights and white noise this is ``s^2 (J^T J)^-1`` (the Cramer-Rao bound);
    for down-weighted outliers and star-to-star differences in centroid noise it stays
    honest where ``s^2 (J^T W J)^-1`` would not.  Parameters the data cannot fix come
    back with huge variances, never NaN.  ``known_var``: per row, a known noise variance (px^2) used
    in ``B`` instead of ``r^2`` where finite (the bodies: too few residuals to estimate their own noise,
    and the fit pulls them towards zero).
    """
    a = jac.T @ (jac * w2[:, None])
    if known_var is None:
        b = jac.T @ (jac * ((w2 * resid) ** 2)[:, None])
    else:
        r2 = np.where(np.isfinite(known_var), known_var, resid**2)
        b = jac.T @ (jac * (w2**2 * r2)[:, None])
    d = np.sqrt(np.clip(np.diag(a), 1e-300, None))
    scaled = a / np.outer(d, d)
    try:
        inv = np.linalg.inv(scaled + 1e-15 * np.eye(len(d)))
    except np.linalg.LinAlgError:
        inv = np.linalg.pinv(scaled)
    a_inv = inv / np.outer(d, d)
    dof_scale = len(resid) / max(len(resid) - jac.shape[1], 1)
    return a_inv @ b @ a_inv * dof_scale


def fit_pose(
    model: PoseModel,
    matches: Mapping[str, CameraMatches],
    theta0: np.ndarray,
    free: tuple[bool, ...] | None = None,
    iterations: int = 12,
    tol: float = 1e-7,
    calibrate: bool = False,
) -> PoseFit:
    """Robust weighted Levenberg-Marquardt fit of the free parameters to matched centroids.

    Parameters not ``free`` stay at ``theta0``; their covariance is still reported
    (from the information the matches hold about them), so an unobservable
    position comes back with a huge 1-sigma, never a confident number.

    ``calibrate`` (the final fit of matches known to be right; stars only, each with the
    detector's sigma): every star's variance is the detector's (at least SATURATED_SIGMA_PX
    for a saturated one) plus a floor estimated from the fit's own residuals
    (:func:`centroid_floor_variance`), the pose fitted again with those weights and the
    covariance the weighted fit's ``(J^T W J)^-1`` times its chi^2 per degree of freedom
    where that exceeds 1.  Otherwise the stars are weighted by their relative sigmas and the
    covariance is the sandwich of :func:`_covariance`.
    """
    theta = np.asarray(theta0, dtype=np.float64).copy()
    freemask = np.ones(theta.size, dtype=bool) if free is None else np.asarray(free, dtype=bool)
    obs = observed(matches)
    n = obs.size // 2
    if n < 2:
        raise ValueError("at least two matched stars are needed")
    isbody = np.concatenate([np.full(len(m), bool(m.bodies)) for m in matches.values()])
    with_bodies = bool(isbody.any())
    known_var = None
    absolute = star_sigmas(matches) if calibrate and not with_bodies else None
    if not with_bodies:
        scale = star_scales(matches)  # None: uniform weights (the plain detector); else each star by 1/sigma^2
        inv2 = np.ones(n) if scale is None else 1.0 / scale**2
        unit = np.ones(n) if scale is None else scale
    else:  # bodies: weighted by their own known sigma against the stars' robust scale, never Huber-clipped
        scale = star_scales({k: m for k, m in matches.items() if not m.bodies})
        inv2, unit = np.ones(n), np.ones(n)
        if scale is not None:
            inv2[~isbody], unit[~isbody] = 1.0 / scale**2, scale
        body_sigma = np.concatenate([np.asarray(m.sigma, dtype=np.float64) for m in matches.values() if m.bodies])
        known_var = np.repeat(np.where(isbody, 0.0, np.nan), 2)
        known_var[np.repeat(isbody, 2)] = np.repeat(body_sigma**2, 2)

    def weights(norm: np.ndarray) -> np.ndarray:
        z = norm / unit
        if not with_bodies:
            return np.repeat(huber_weights(z, robust_scale(z)) * inv2, 2)
        zs = z[~isbody]
        s = robust_scale(zs)
        w = np.empty(n)
        w[~isbody] = huber_weights(zs, s) * inv2[~isbody]
        w[isbody] = (s / body_sigma) ** 2
        return np.repeat(w, 2)

    theta, it, full_jac, jac_at = _iterate(model, matches, obs, theta, freemask, weights, iterations, tol)
    floor2 = 0.0
    if absolute is not None:  # the detector's sigmas plus a floor from this frame's own residuals, then fitted again
        resid = model.predict(theta, matches) - obs
        floor2 = centroid_floor_variance(resid, full_jac[:, freemask], absolute**2)
        sigma_i = np.sqrt(absolute**2 + floor2)
        inv2, unit = 1.0 / sigma_i**2, sigma_i
        theta, more, full_jac, jac_at = _iterate(model, matches, obs, theta, freemask, weights, iterations, tol, full_jac, jac_at)
        it += more
    resid = model.predict(theta, matches) - obs
    norm = np.hypot(resid[0::2], resid[1::2])
    w2 = weights(norm)
    dof = max(2 * n - int(freemask.sum()), 1)
    s2 = float(np.sum(w2 * resid**2) / dof)
    jac = model.jacobian(theta, matches) if np.any(np.abs(theta - jac_at) > model.steps) else full_jac
    if absolute is not None:  # each star's variance known (detector + floor): the model's covariance, scaled by chi^2/dof >= 1
        s2 = max(1.0, s2)
        cov = _information_inverse(jac, w2) * s2
        s2 *= 1.0 / float(np.mean(inv2))  # sigma_px: the uniform-weight equivalent centroid sigma
    else:
        cov = _covariance(jac, w2, resid, known_var)
    if with_bodies:  # the stars' RMS (the acceptance test's); the bodies' residuals are in ``residuals``
        norm = norm[~isbody]
    per_camera, at = {}, 0
    for camera, m in matches.items():
        per_camera[camera] = resid[at:at + 2 * len(m)].reshape(-1, 2)
        at += 2 * len(m)
    return PoseFit(theta=theta, cov=cov, rms_px=float(np.sqrt(np.mean(norm**2))), sigma_px=math.sqrt(s2),
                   matched={c: len(m) for c, m in matches.items()}, residuals=per_camera,
                   free=tuple(bool(f) for f in freemask), iterations=it)


def _iterate(model: PoseModel, matches: Mapping[str, CameraMatches], obs: np.ndarray, theta: np.ndarray, freemask: np.ndarray,
             weights, iterations: int, tol: float, full_jac: np.ndarray | None = None,
             jac_at: np.ndarray | None = None) -> tuple[np.ndarray, int, np.ndarray, np.ndarray]:
    """Levenberg-Marquardt steps with IRLS weights ``weights(norm)``; (theta, iterations, Jacobian, where it was taken)."""
    lam = 1e-3
    if full_jac is None or jac_at is None:
        full_jac, jac_at = model.jacobian(theta, matches), theta.copy()
    it = 0
    for it in range(1, iterations + 1):
        resid = model.predict(theta, matches) - obs
        norm = np.hypot(resid[0::2], resid[1::2])
        w2 = weights(norm)
        if it > 1 and np.any(np.abs(theta - jac_at) > 10 * model.steps):
            full_jac, jac_at = model.jacobian(theta, matches), theta.copy()  # pixel motion is nearly linear: refresh rarely
        jac = full_jac[:, freemask]
        cost = float(np.sum(w2 * resid**2))
        a = jac.T @ (jac * w2[:, None])
        g = jac.T @ (w2 * resid)
        step = None
        for _ in range(8):
            try:
                delta = -np.linalg.solve(a + lam * np.diag(np.diag(a) + 1e-12), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            trial = theta.copy()
            trial[freemask] += delta
            new = model.predict(trial, matches) - obs
            if float(np.sum(w2 * new**2)) <= cost:
                step, theta, lam = delta, trial, max(lam / 10, 1e-9)
                break
            lam *= 10
        if step is None or np.all(np.abs(step) <= tol * (1.0 + np.abs(theta[freemask]))):
            break
    return theta, it, full_jac, jac_at
