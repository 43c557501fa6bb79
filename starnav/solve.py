"""The pose solver: detect stars in every camera, identify them, fit the probe's pose.

:class:`PoseSolver` takes one sample's linear images (one per camera of
:mod:`starnav.frames`) and returns a :class:`SolveResult`: ``(x, z, yaw)``, their
1-sigma from the fit, matched stars per camera, the RMS residual and a status,
``solved`` or ``failed: <reason>``.  Bad input (blank, saturated or mirrored frames,
too few stars, a frame of another size or field of view) ends in a failed status,
never an exception and never a confident wrong pose: a solution must match a
large share of the detected stars with sub-pixel residuals through a proper
(unmirrored) camera model.

Position is fitted only where the star distance model makes it observable: when
the whole position range moves stars by less than ``UNOBSERVABLE_PX`` (the real
sky), x and z stay at the prior (or the range's centre) and their reported
1-sigma is the fit's information about them (about 1e9 km or more).  ``y`` is
fitted where the sampler draws it (the seed preset's |y| <= 0.1) and held at 0
elsewhere.  Pure numpy (+ scipy's KD-tree).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from starnav.config import GenConfig
from starnav.detect import Detections, detect_stars  # noqa: F401
from starnav.sensor_render import detect_for_config
from starnav.frames import CAMERAS, UNITS_KM, matrix_to_quaternion, quaternion_to_matrix
from starnav.identify import associate, lost_in_space, reachable_stars
from starnav.posefit import PoseFit, PoseModel, fit_pose
from starnav.poses import position_bounds
from starnav.sky import Sky

MIN_STARS = 6
"""Fewest detected stars (all cameras together) worth a solve."""
MIN_MATCHED_FRACTION = 0.3
"""A solution must match at least this share of the catalogue stars it could match (inside, uncrowded)..."""
MAX_RMS_PX = 1.0
"""...with an RMS residual below this (wrong identifications leave residuals of many px)."""
UNOBSERVABLE_PX = 0.01
"""Position is held fixed when the whole position range moves the median star by less than this."""
SATURATED_FRACTION = 0.5
"""A frame with more than this share of pixels at full scale is saturated."""
GATES = ((16.0, 40), (6.0, 150), (2.5, None), (1.2, None))
SKIP_TO_FINAL = 0.25
"""A pass whose RMS residual is below this share of the final gate jumps to the final gate."""
"""(gate px, brightest-star limit) of the successive association passes; large gates use sparse fields."""


@dataclass
class SolveResult:
    """One sample's solution (NaN pose when failed)."""

    status: str
    x: float = math.nan
    z: float = math.nan
    y: float = math.nan
    yaw_deg: float = math.nan
    sigma_x: float = math.nan
    sigma_z: float = math.nan
    sigma_y: float = math.nan
    sigma_yaw_deg: float = math.nan
    quat: tuple[float, float, float, float] | None = None
    """Body-to-world unit quaternion (w, x, y, z) of the solved attitude (any attitude model)."""
    sigma_attitude_arcsec: tuple[float, float, float] | None = None
    """1-sigma of the attitude about the body axes b1, b2, b3 (general attitudes)."""
    velocity: tuple[float, float, float] | None = None
    """The velocity fitted from stellar aberration (km/s, world), when the dataset has one."""
    sigma_velocity_kms: tuple[float, float, float] | None = None
    matched: dict[str, int] = field(default_factory=dict)
    detected: dict[str, int] = field(default_factory=dict)
    rms_px: float = math.nan
    sigma_px: float = math.nan
    seconds: float = 0.0
    mode: str = "lost-in-space"
    position_observable: bool = True
    note: str = ""

    @property
    def solved(self) -> bool:
        """True for status 'solved'."""
        return self.status == "solved"

    def row(self, cameras: tuple[str, ...] = CAMERAS) -> dict[str, object]:
        """A flat dict for a CSV row (positions in 1e6 km, sigmas in km and arcsec as well)."""
        out: dict[str, object] = {
            "x": self.x, "z": self.z, "y": self.y, "yaw_deg": self.yaw_deg,
            "sigma_x_km": self.sigma_x * UNITS_KM, "sigma_z_km": self.sigma_z * UNITS_KM,
            "sigma_y_km": self.sigma_y * UNITS_KM, "sigma_yaw_arcsec": self.sigma_yaw_deg * 3600.0,
        }
        q = self.quat or (math.nan,) * 4
        a = self.sigma_attitude_arcsec or (math.nan,) * 3
        out.update(qw=q[0], qx=q[1], qy=q[2], qz=q[3], sigma_att1_arcsec=a[0], sigma_att2_arcsec=a[1], sigma_att3_arcsec=a[2])
        v = self.velocity or (math.nan,) * 3
        sv = self.sigma_velocity_kms or (math.nan,) * 3
        out.update(vx=v[0], vy=v[1], vz=v[2], sigma_vx_kms=sv[0], sigma_vy_kms=sv[1], sigma_vz_kms=sv[2])
        for c in cameras:
            out[f"matched_{c}"] = self.matched.get(c, 0)
        for c in cameras:
            out[f"detected_{c}"] = self.detected.get(c, 0)
        out.update(rms_px=self.rms_px, status=self.status, mode=self.mode,
                   position_observable=int(self.position_observable), seconds=round(self.seconds, 5), note=self.note)
        return out


def _failed(reason: str, **kw) -> SolveResult:
    return SolveResult(status=f"failed: {reason}", **kw)


class PoseSolver:
    """Solver for the samples of one dataset configuration (its sky, cameras and pose range)."""

    def __init__(self, config: GenConfig, sky: Sky, cameras: tuple[str, ...] | None = None):
        from starnav.rigs import load_rig

        self.config = config
        self.sky = sky
        self.rig = load_rig(config.rig, config.resolution, config.fov_deg)
        self.cameras = tuple(cameras) if cameras is not None else self.rig.names
        self.yaw_only = config.attitude == "yaw"
        self.fit_velocity = not self.yaw_only and config.aberration and config.velocity != "none"
        self.model = PoseModel(sky, config.resolution, config.fov_deg, self.rig, self.yaw_only, self.fit_velocity)
        self.bounds = position_bounds(config.sampler, config.position_range, config.y_range)
        reach = math.hypot(max(map(abs, self.bounds["x"])), max(map(abs, self.bounds["z"])))
        self.candidates = reachable_stars(self.model, reach, self.cameras)
        f = max(cam.fx for cam in self.rig.cameras)
        self.position_free = bool(f * config.position_range / float(np.median(sky.distance)) >= UNOBSERVABLE_PX)
        self.centre = np.array([0.5 * sum(self.bounds[k]) for k in ("x", "z", "y")])
        y_free = self.bounds["y"][1] > self.bounds["y"][0]
        position = (self.position_free, self.position_free, self.position_free and y_free)
        self.free = position + ((True,) if self.yaw_only else (True, True, True)) + (True,) * (3 * self.fit_velocity)

    # ------------------------------------------------------------------ detection

    def detect(self, image: np.ndarray) -> Detections:
        """Stars in one camera's linear image."""
        return detect_for_config(self.config, image)  # ideal: detect_stars; a sensor: detect_stars_robust, calibrated

    def _frame_problem(self, camera: str, image: np.ndarray) -> str | None:
        """Why a frame cannot be used at all (wrong size, saturated), or None."""
        want_w, want_h = self.model.size(camera)
        h, w = image.shape[:2]
        if (w, h) != (want_w, want_h):
            return f"camera {camera}: image is {w}x{h} px, the configuration's camera is {want_w}x{want_h}"
        if not np.all(np.isfinite(image)):
            return f"camera {camera}: image has NaN or infinite pixels"
        top = np.maximum(np.maximum(image[..., 0], image[..., 1]), image[..., 2]) if image.ndim == 3 else image
        frac = float(np.mean(top >= 0.999))
        if frac > SATURATED_FRACTION:
            return f"camera {camera}: saturated frame ({100 * frac:.0f}% of pixels at full scale)"
        return None

    # ------------------------------------------------------------------ solving

    def solve(self, images: Mapping[str, np.ndarray], prior: np.ndarray | None = None) -> SolveResult:
        """Solve one sample from linear images keyed by camera.

        ``prior``: None (lost in space); (x, z, y, yaw_deg) for yaw-only attitudes;
        (x, z, y, qw, qx, qy, qz[, vx, vy, vz]) for any attitude (the velocity, when given,
        aberrates the model's directions; it is not fitted).
        """
        t0 = time.perf_counter()
        result = self._solve(images, None if prior is None else np.asarray(prior, dtype=np.float64))
        result.seconds = time.perf_counter() - t0
        return result

    def _solve(self, images: Mapping[str, np.ndarray], prior: np.ndarray | None) -> SolveResult:
        detections: dict[str, Detections] = {}
        notes: list[str] = []
        for camera in self.cameras:
            if camera not in images:
                return _failed(f"no image for camera {camera}")
            image = np.asarray(images[camera], dtype=np.float64)
            problem = self._frame_problem(camera, image)
            if problem:
                return _failed(problem)
            detections[camera] = self.detect(image)
        detected = {c: len(d) for c, d in detections.items()}
        total = sum(detected.values())
        usable = {c: d for c, d in detections.items() if len(d) >= MIN_STARS}
        for c in self.cameras:
            if c not in usable:
                notes.append(f"camera {c}: {detected[c]} stars detected, not used")
        if sum(len(d) for d in usable.values()) < MIN_STARS or not usable:
            return _failed(f"{total} stars detected, {MIN_STARS} needed", detected=detected)
        mode = "prior" if prior is not None else "lost-in-space"
        self.model.velocity = None
        starts = [self._start(prior)] if prior is not None else []
        tried_lis = prior is None
        if prior is None:
            starts = self._lost_in_space(usable)
        best: tuple[int, PoseFit | None, str] = (-1, None, "no pose hypothesis (no consistent star pattern)")
        while True:
            for theta0 in starts:
                fit, why = self._refine(theta0, usable)
                n = sum(fit.matched.values()) if fit is not None else 0
                if why is None:
                    return self._result(fit, detected, usable, mode, notes)
                if n > best[0]:
                    best = (n, fit, why)
            if tried_lis:
                break
            notes.append(f"prior rejected ({best[2]}); tried lost in space")
            mode, tried_lis = "lost-in-space after prior", True
            starts = self._lost_in_space(usable)
        return _failed(f"no consistent pose: {best[2]}", detected=detected, mode=mode, note="; ".join(notes))

    def _start(self, prior: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(theta, reference attitude) of a prior."""
        prior = np.asarray(prior, dtype=np.float64)
        if self.yaw_only:
            return prior[:4].copy(), np.eye(3)
        q = prior[3:7] / np.linalg.norm(prior[3:7])
        velocity = prior[7:10] if len(prior) >= 10 else np.zeros(3)
        return np.r_[prior[:3], 0.0, 0.0, 0.0, velocity[:3 * self.fit_velocity]], quaternion_to_matrix(q)

    def _lost_in_space(self, usable: Mapping[str, Detections]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Starting poses without a prior: yaw voting over a position grid, or a star tracker per camera."""
        if self.yaw_only:
            return [(h.theta, np.eye(3)) for h in lost_in_space(self.model, usable, self.bounds, self.candidates)]
        from starnav import tracker
        from starnav.frames import equatorial_to_ecliptic_matrix

        to_world = equatorial_to_ecliptic_matrix() if self.config.frame == "ecliptic" else np.eye(3)
        starts = []
        for camera, det in sorted(usable.items(), key=lambda kv: -len(kv[1])):
            cam = self.rig.camera(camera)
            order = det.order()
            x, y = cam.undistort((det.col[order] - cam.width / 2) / cam.fx, (det.row[order] - cam.height / 2) / cam.fy)
            col, row = cam.width / 2 + cam.fx * x, cam.height / 2 + cam.fx * y  # square pixels for the tracker
            sol = tracker.solve(col, row, cam.width, round(cam.height * cam.fx / cam.fy), cam.hfov_deg, distortion=False)
            if not sol.solved:
                continue
            r_cw = to_world @ np.asarray(sol.rotation)  # camera (x right, y down, z boresight) to world
            axes = np.stack([r_cw[:, 0], -r_cw[:, 1], r_cw[:, 2]])  # rows right, up, forward in world
            starts.append((np.r_[self.centre, 0.0, 0.0, 0.0, np.zeros(3 * self.fit_velocity)], axes.T @ cam.mount))
        return starts

    def _refine(self, start: tuple[np.ndarray, np.ndarray], detections: Mapping[str, Detections]) -> tuple[PoseFit | None, str | None]:
        """Associate and fit with shrinking gates from a start; (fit, None) when it is accepted, else (fit, why)."""
        theta0, reference = start
        self.model.reference = reference
        theta = np.asarray(theta0, dtype=np.float64).copy()
        free = self.free
        fit: PoseFit | None = None
        eligible = 0
        k = 0
        while k < len(GATES):
            gate, limit = GATES[k]
            matches = associate(self.model, theta, detections, self.candidates, gate, limit)
            n = sum(len(m) for m in matches.values())
            if n < MIN_STARS:
                return fit, f"{n} stars matched within {gate:g} px, {MIN_STARS} needed"
            eligible = sum(m.eligible for m in matches.values())
            matches = {c: m for c, m in matches.items() if len(m)}
            last = k == len(GATES) - 1
            fit = fit_pose(self.model, matches, theta, free, iterations=10 if last else 4)
            theta = fit.theta
            # converged far inside this gate (a good prior): go straight to the final gate
            k = len(GATES) - 1 if not last and fit.rms_px < SKIP_TO_FINAL * GATES[-1][0] else k + 1
        n = sum(fit.matched.values())
        if n < MIN_MATCHED_FRACTION * eligible:
            return fit, f"{n} of {eligible} matchable catalogue stars matched ({100 * MIN_MATCHED_FRACTION:.0f}% needed)"
        if not fit.rms_px < MAX_RMS_PX:
            return fit, f"residual {fit.rms_px:.2f} px RMS (at most {MAX_RMS_PX:g})"
        return fit, None

    def _result(self, fit: PoseFit, detected: dict[str, int], usable, mode: str, notes: list[str]) -> SolveResult:
        std = fit.std
        attitude = self.model.attitude(fit.theta)
        general = {}
        if self.yaw_only:
            general.update(yaw_deg=float(fit.theta[3] % 360.0), sigma_yaw_deg=float(std[3]))
        else:
            general.update(sigma_attitude_arcsec=tuple(float(a * 206264.80624709636) for a in std[3:6]))
            if self.fit_velocity:
                general.update(velocity=tuple(float(v) for v in fit.theta[6:9]), sigma_velocity_kms=tuple(float(v) for v in std[6:9]))
        return SolveResult(
            status="solved", x=float(fit.theta[0]), z=float(fit.theta[1]), y=float(fit.theta[2]),
            sigma_x=float(std[0]), sigma_z=float(std[1]), sigma_y=float(std[2]),
            quat=tuple(float(v) for v in matrix_to_quaternion(attitude)), **general,
            matched={c: fit.matched.get(c, 0) for c in self.cameras}, detected=detected, rms_px=fit.rms_px, sigma_px=fit.sigma_px,
            mode=mode, position_observable=self.position_free, note="; ".join(notes),
        )


def load_linear(path: Path) -> np.ndarray:
    """A dataset image as linear light: sRGB PNG (8/16 bit) decoded, or an EXR read as is.  Raises ValueError/OSError."""
    path = Path(path)
    if path.suffix.lower() == ".exr":
        from starnav.imaging import read_exr

        return np.asarray(read_exr(path), dtype=np.float64)
    from starnav.imaging import linear_from_png_pixels
    from starnav.pngio import read_png

    return linear_from_png_pixels(read_png(path))
