"""The pose solver: detect stars in every camera, identify them, fit the probe's pose.

:class:`PoseSolver` takes one sample's linear images (one per camera of
:mod:`starnav.geometry.frames`) and returns a :class:`SolveResult`: ``(x, z, yaw)``, their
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
elsewhere.

Solar-system bodies (``--bodies``, the ``solar`` preset) are beacons: after the stars have
fixed the attitude, the detections no catalogue star explains are paired with the bodies
predicted from the ephemeris at the sample's epoch (``epoch_tdb``).  Lines of sight through
two bodies cross at candidate positions; each is refined by one fit of stars and bodies with
the position free, and accepted only when at least ``MIN_BODIES`` distinct bodies match within
a few of their own sigmas, no bright body predicted in view is missing and no other position
explains the images as well.  Otherwise the position stays held and is reported unobservable.
A saturated frame (a camera blinded by the Sun) is then left out instead of failing the sample.
Pure numpy (+ scipy's KD-tree).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Mapping

import numpy as np
from scipy.spatial import cKDTree

from starnav.config import GenConfig
from starnav.geometry.frames import UNITS_KM, matrix_to_quaternion, quaternion_to_matrix
from starnav.probe.poses import position_bounds
from starnav.sky.stars import Sky
from starnav.solve.camera_check import camera_check
from starnav.solve.detect import Detections, detect_stars  # noqa: F401
from starnav.solve.fit import Beacons, CameraMatches, PoseFit, PoseModel, fit_pose
from starnav.solve.identify import (
    FLUX_FACTOR,
    WINDOW_SIGMAS,
    YAW_BIN_DEG,
    associate,
    body_candidates,
    body_position_hypotheses,
    lost_in_space,
    mutual_matches,
    reachable_stars,
    window_search,
)
from starnav.solve.result import SolveResult, _failed  # noqa: F401  (SolveResult: re-exported)
from starnav.solve.sensor_detect import detect_for_config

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
WINDOW_FIRST_GATE = 2
"""Index in GATES (2.5 px) where the refinement of a prior window's best candidate starts: its yaw is the median
of its votes (arcsec on the real sky, tenths of a degree on the sphere presets) and its position the window grid's
nearest point, within the first gates' reach; should it fail, the same candidate is refined from the widest gate."""

MIN_BODIES = 2
"""Fewest distinct bodies for the position to be fitted (one body fixes it only across its line of sight)."""
HYPOTHESIS_GATE_PX = 5.0
"""A candidate position scores a body when a possible body detection lies this close to its predicted pixel."""
HYPOTHESES_REFINED = 6
"""Best-scoring candidate positions refined by a full fit."""
BODY_GATES = (3.0, 1.5, 1.5)
"""Association gates (px) of the successive star-and-body fits (the last refreshes light time at the fitted position)."""
BODY_EDGE_PX = 3.0
"""Bodies predicted closer than this to the border are not used (their blobs are cut)."""
BLEND_PX = 5.0
"""Bodies predicted closer than this to each other are one blob: only the brightest is used, its sigma widened."""
CROWD_PX = 6.0
CROWD_CONTRAST = 0.02
"""A body with a catalogue star within CROWD_PX brighter than this share of its detected flux is not used."""
CROWD_PSF_SIGMAS = 3.0
"""...and within its blob's radius plus this many PSF sigmas: beyond that a star's light does not reach the blob."""
BODY_SIGMA_SATURATED_PX = ((45, 0.02), (50, 0.05), (None, 0.08))
"""Centroid 1-sigma per axis of a saturated body by its blob's pixel count (below 45, below 50, more), at least the
stars' sigma: measured on 512 px reference renders (0.018, 0.037 and 0.069 px RMS; unsaturated bodies: the stars'
0.008).  The larger the blob, the more of the renderer's 7 x 7 px stamp is clipped flat and the less its centroid
says (python bench/bench_solve_bodies.py --n 120 --calibrate)."""
BODY_RESIDUAL_SIGMAS = 5.0
BODY_RESIDUAL_FLOOR_PX = 0.01
"""A fitted body's residual must stay within BODY_RESIDUAL_SIGMAS times (its sigma + this floor), per axis; the worst
beyond it is left out and the fit redone while MIN_BODIES remain."""
MISSING_MAG = 4.0
"""A body at least this bright predicted inside a used camera must be detected, else the position is wrong."""
PRIOR_BODY_MAG = 4.0
"""With an uncertain prior, a single body this bright or brighter may fix the position across its line of sight."""
PRIOR_FAINT_WINDOW_PX = 20.0
"""...and a fainter one (to the magnitude limit) where it is the only candidate detection within the prior's window
around its predicted pixel, a window of at most this radius (far bodies: Uranus at 19 AU under a 5e7 km prior)."""
PRIOR_BODY_MARGIN = 4.0
"""...and the nearest line's point must beat any other more than one prior sigma away by this much chi^2 (a
likelihood ratio of e^2 = 7.4 under the prior); closer rivals hold the position."""
POSITION_SIGMA_MAX = 0.2
"""A position fitted from bodies with a 1-sigma above this share of the position range is held as unobservable."""


class PoseSolver:
    """Solver for the samples of one dataset configuration (its sky, cameras and pose range)."""

    def __init__(self, config: GenConfig, sky: Sky, cameras: tuple[str, ...] | None = None):
        from starnav.geometry.rigs import load_rig

        self.config = config
        self.sky = sky
        self.rig = load_rig(config.rig, config.resolution, config.fov_deg)
        self.cameras = tuple(cameras) if cameras is not None else self.rig.names
        self.yaw_only = config.attitude == "yaw"
        from starnav.sky.bodies import body_names

        self.body_names = tuple(n for n in body_names(config.bodies) if n != "sun")
        """The bodies used as beacons (the Sun never: it is a saturated disc and blinds its camera)."""
        self.use_bodies = bool(self.body_names)
        self.measure_bodies = True
        """Bodies centred by fitting their images (starnav.solve.body_measure); False: the blobs' centroids (the old way)."""
        self._measurer = None
        """A sample's :class:`~starnav.solve.body_measure.BodyMeasurer` while it is solved (None: blob centroids)."""
        self._body_kinds: dict[str, str] = {}
        self._body_left: dict[str, str] = {}
        """Per 'camera:body' of the hypothesis being fitted: how its centre was measured, or why it was left out."""
        self.model_names: tuple[str, ...] = self.body_names
        """The names of the model's Beacons, in their order (set with them)."""
        moving = bool(config.aberration and config.velocity != "none")
        # with bodies the velocity is fitted for yaw-only attitudes too: an unmodelled aberration (30-70 km/s,
        # 20-50 arcsec) biases yaw when a blinded camera breaks the rig's symmetry, and the bodies' lines of sight
        self.fit_velocity = moving and (not self.yaw_only or self.use_bodies)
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
        self.free_with_position = (True, True, y_free) + self.free[3:]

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

    def solve(self, images: Mapping[str, np.ndarray], prior: np.ndarray | None = None, epoch_tdb: str | None = None,
              prior_sigma: tuple[float, float] | None = None) -> SolveResult:
        """Solve one sample from linear images keyed by camera.

        ``prior``: None (lost in space); (x, z, y, yaw_deg) for yaw-only attitudes;
        (x, z, y, qw, qx, qy, qz[, vx, vy, vz]) for any attitude (the velocity, when given,
        aberrates the model's directions; it is not fitted).  ``epoch_tdb``: the sample's time
        (ISO 8601 TDB), which a dataset with bodies needs to use them as beacons.

        ``prior_sigma``: (position 1-sigma per axis in 1e6 km, yaw 1-sigma in degrees) of an
        uncertain prior (a network's poses).  Yaw-only attitudes then search lost in space's
        position grid and yaw votes only within ``WINDOW_SIGMAS`` of them around the prior
        (:func:`starnav.solve.identify.window_search`) and fall back to the full search when no
        candidate of the window solves.  Without it the prior is refined as it is (an exact
        prior: the labels).
        """
        t0 = time.perf_counter()
        self._measurer = None
        if self.use_bodies and self.measure_bodies:
            from starnav.solve.body_measure import BodyMeasurer, image_bits

            self._measurer = BodyMeasurer(images, image_bits(self.config))
        try:
            result = self._solve(images, None if prior is None else np.asarray(prior, dtype=np.float64), epoch_tdb, prior_sigma)
        finally:
            self._measurer = None
        result.seconds = time.perf_counter() - t0
        return result

    def _solve(self, images: Mapping[str, np.ndarray], prior: np.ndarray | None, epoch_tdb: str | None = None,
               prior_sigma: tuple[float, float] | None = None) -> SolveResult:
        detections: dict[str, Detections] = {}
        notes: list[str] = []
        dropped: set[str] = set()
        for camera in self.cameras:
            if camera not in images:
                return _failed(f"no image for camera {camera}")
            image = np.asarray(images[camera], dtype=np.float64)
            problem = self._frame_problem(camera, image)
            if problem and self.use_bodies and "saturated frame" in problem:
                notes.append(f"{problem}, not used (the Sun's glare?)")  # with the Sun in the sky: a blinded camera
                dropped.add(camera)
                continue
            if problem:
                return _failed(problem)
            detections[camera] = self.detect(image)
        detected = {c: len(detections[c]) if c in detections else 0 for c in self.cameras}
        total = sum(detected.values())
        usable = {c: d for c, d in detections.items() if len(d) >= MIN_STARS}
        for c in self.cameras:
            if c not in usable and c not in dropped:
                notes.append(f"camera {c}: {detected[c]} stars detected, not used")
        if sum(len(d) for d in usable.values()) < MIN_STARS or not usable:
            return _failed(f"{total} stars detected, {MIN_STARS} needed", detected=detected)
        mode = "prior" if prior is not None else "lost-in-space"
        self.model.velocity = None
        windowed = prior is not None and prior_sigma is not None and self.yaw_only
        tried_lis = prior is None
        if prior is None:
            starts = self._lost_in_space(usable)
        elif windowed:  # an uncertain prior: lost in space's search within its window
            starts = self._window(usable, prior, prior_sigma)
        else:  # an exact prior: refined as it is
            starts = [self._start(prior)]
        best: tuple[int, PoseFit | None, str] = (-1, None, "no pose hypothesis (no consistent star pattern)")
        while True:
            for theta0 in starts:
                fit, why, left_out = self._refine(theta0, usable)
                n = sum(fit.matched.values()) if fit is not None else 0
                if why is None:
                    notes += [text for _, text in left_out]
                    usable = {c: d for c, d in usable.items() if c not in dict(left_out)}
                    detections = {c: d for c, d in detections.items() if c not in dict(left_out)}
                    observable = None
                    if self.use_bodies:
                        fit, observable, fix = self._with_bodies(fit, detections, usable, prior, epoch_tdb, notes, prior_sigma)
                    return self._result(fit, detected, usable, mode, notes, observable, fix if self.use_bodies else "")
                if n > best[0]:
                    best = (n, fit, why)
            if tried_lis:
                break
            notes.append(f"prior {'window ' if windowed else ''}rejected ({best[2]}); tried lost in space")
            mode, tried_lis = "lost-in-space after prior", True
            starts = self._lost_in_space(usable)
        return _failed(f"no consistent pose: {best[2]}", detected=detected, mode=mode, note="; ".join(notes))

    def _start(self, prior: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(theta, reference attitude) of a prior."""
        prior = np.asarray(prior, dtype=np.float64)
        if self.yaw_only:
            if self.fit_velocity:
                return np.r_[prior[:4], prior[4:7] if len(prior) >= 7 else np.zeros(3)], np.eye(3)
            return prior[:4].copy(), np.eye(3)
        q = prior[3:7] / np.linalg.norm(prior[3:7])
        velocity = prior[7:10] if len(prior) >= 10 else np.zeros(3)
        return np.r_[prior[:3], 0.0, 0.0, 0.0, velocity[:3 * self.fit_velocity]], quaternion_to_matrix(q)

    def _window(self, usable: Mapping[str, Detections], prior: np.ndarray,
                sigma: tuple[float, float]) -> list[tuple]:
        """Starting poses from lost in space's search restricted to a window around an uncertain prior (yaw-only)."""
        tail = (prior[4:7] if len(prior) >= 7 else np.zeros(3)) if self.fit_velocity else np.zeros(0)
        hyps = window_search(self.model, usable, self.bounds, self.candidates, prior[:4], float(sigma[0]), float(sigma[1]))
        starts = [(np.r_[h.theta, tail], np.eye(3)) for h in hyps]
        return [(*starts[0], WINDOW_FIRST_GATE)] + starts if starts else []

    def _lost_in_space(self, usable: Mapping[str, Detections]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Starting poses without a prior: yaw voting over a position grid, or a star tracker per camera."""
        if self.yaw_only:
            tail = np.zeros(3 * self.fit_velocity)
            # a yaw bin wider than the first gate in px (above ~512 px at 60 deg): start from the cell's median vote
            median = math.radians(YAW_BIN_DEG) * max(cam.fx for cam in self.rig.cameras) > GATES[0][0]
            return [(np.r_[h.theta, tail], np.eye(3))
                    for h in lost_in_space(self.model, usable, self.bounds, self.candidates, median_yaw=median)]
        from starnav.geometry.frames import equatorial_to_ecliptic_matrix
        from starnav.solve import tracker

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

    def _refine(self, start: tuple, detections: Mapping[str, Detections]
                ) -> tuple[PoseFit | None, str | None, list[tuple[str, str]]]:
        """Associate and fit with shrinking gates from a start; (fit, None, left out) when accepted, else (fit, why, left out).

        ``start``: (theta, reference attitude[, index of the first gate in GATES]).  ``left out``: the
        (camera, note) of each camera that failed its own check (:func:`starnav.solve.camera_check.camera_check`) and was left
        out of the final fit.
        """
        theta0, reference = start[0], start[1]
        self.model.reference = reference
        theta = np.asarray(theta0, dtype=np.float64).copy()
        free = self.free
        fit: PoseFit | None = None
        eligible = 0
        k = start[2] if len(start) > 2 else 0
        while k < len(GATES):
            gate, limit = GATES[k]
            matches = associate(self.model, theta, detections, self.candidates, gate, limit)
            n = sum(len(m) for m in matches.values())
            if n < MIN_STARS:
                return fit, f"{n} stars matched within {gate:g} px, {MIN_STARS} needed", []
            eligible = sum(m.eligible for m in matches.values())
            matches = {c: m for c, m in matches.items() if len(m)}
            last = k == len(GATES) - 1
            fit = fit_pose(self.model, matches, theta, free, iterations=10 if last else 4, calibrate=last)
            theta = fit.theta
            # converged far inside this gate (a good prior): go straight to the final gate
            k = len(GATES) - 1 if not last and fit.rms_px < SKIP_TO_FINAL * GATES[-1][0] else k + 1
        left_out: list[tuple[str, str]] = []
        while True:  # a camera that fails its own check is left out and the rest fitted again
            bad = camera_check(fit, matches, GATES[-1][0], MIN_MATCHED_FRACTION)
            if bad is None:
                break
            left_out.append(bad)
            detections = {c: d for c, d in detections.items() if c != bad[0]}
            matches = {c: m for c, m in associate(self.model, theta, detections, self.candidates, GATES[-1][0]).items() if len(m)}
            if sum(len(m) for m in matches.values()) < MIN_STARS:
                return fit, f"{bad[1]}; the other cameras match fewer than {MIN_STARS} stars", left_out
            eligible = sum(m.eligible for m in matches.values())
            fit = fit_pose(self.model, matches, theta, free, iterations=10, calibrate=True)
            theta = fit.theta
        n = sum(fit.matched.values())
        if n < MIN_MATCHED_FRACTION * eligible:
            return fit, f"{n} of {eligible} matchable catalogue stars matched ({100 * MIN_MATCHED_FRACTION:.0f}% needed)", left_out
        if not fit.rms_px < MAX_RMS_PX:
            return fit, f"residual {fit.rms_px:.2f} px RMS (at most {MAX_RMS_PX:g})", left_out
        return fit, None, left_out

    # ------------------------------------------------------------------ bodies as beacons

    def _with_bodies(self, fit: PoseFit, detections: Mapping[str, Detections], usable: Mapping[str, Detections],
                     prior: np.ndarray | None, epoch_tdb: str | None, notes: list[str],
                     prior_sigma: tuple[float, float] | None = None) -> tuple[PoseFit, bool, str]:
        """(fit, position observable, how it was fixed): two or more bodies, else one body with an uncertain prior.

        The images alone fix the position where ``MIN_BODIES`` bodies match (:meth:`_two_bodies`,
        fix "bodies").  Failing that, an uncertain prior (``prior_sigma``: a network's poses) and
        one body's line of sight give the point of that line nearest the prior
        (:meth:`_one_body_with_prior`, fix "body+prior").  Otherwise the position is held.
        """
        got, observable = self._two_bodies(fit, detections, usable, prior, epoch_tdb, notes)
        if observable:
            return got, True, "bodies"
        if prior is None or prior_sigma is None or epoch_tdb is None:
            return fit, False, ""
        one = self._one_body_with_prior(fit, detections, prior, prior_sigma, epoch_tdb, notes)
        return (one, True, "body+prior") if one is not None else (fit, False, "")

    def _one_body_with_prior(self, fit: PoseFit, detections: Mapping[str, Detections], prior: np.ndarray,
                             prior_sigma: tuple[float, float], epoch_tdb: str, notes: list[str]) -> PoseFit | None:
        """The star fit with its position moved to the point of one body's line of sight nearest the prior, or None.

        A probe that sees one body of known position lies on the line through the body along
        the detection's (de-aberrated) line of sight: the image fixes the position across that
        line, to the centroid's sigma times the distance, and says nothing along it.  With a
        prior of 1-sigma ``prior_sigma[0]`` per axis, the most probable position is the line's
        point nearest the prior (in the ecliptic plane, label y held), with the prior's sigma
        along the line.  Each candidate detection no star explains is paired with each body of
        magnitude <= PRIOR_BODY_MAG (bright enough for its flux to tell it from stars), and with
        each fainter one (to the magnitude limit) of which it is the only candidate within the
        prior's window around the body's predicted pixel, a window of at most
        PRIOR_FAINT_WINDOW_PX (a far body under a narrow prior: its place tells it).  A pair
        is kept when its point lies within WINDOW_SIGMAS of the prior, inside the sampled range,
        and the detected flux matches the body's at that distance (within FLUX_FACTOR).  The
        kept pairs must agree on the position (within one prior sigma; the Earth and the Moon in
        one blob do), or the nearest must be PRIOR_BODY_MARGIN in chi^2 more probable than any
        other answer; otherwise the position is held.  No crowding test here: a centroid pulled by a
        neighbour star moves the line by the pull times the distance (0.1 px at 19 AU at 256 px: about
        1e6 km), far below the prior's sigma along it.
        """
        from starnav.sky.bodies import body_view_at, heliocentric_positions

        theta = fit.theta.copy()
        sigma = float(prior_sigma[0])
        height = float(theta[2])
        p0 = np.asarray(prior[:2], dtype=np.float64)
        names = self.body_names
        helio = heliocentric_positions(self.config, epoch_tdb, names)
        at_prior = body_view_at(self.config, epoch_tdb, np.array([p0[0], p0[1], height]), names)
        bright = [b for b, n in enumerate(at_prior.names) if n != "sun" and at_prior.mag[b] <= self.config.mag_limit]
        attitude = self.model.attitude(theta)
        (x0, x1), (z0, z1) = self.bounds["x"], self.bounds["z"]
        mx, mz = 0.05 * (x1 - x0), 0.05 * (z1 - z0)
        kept = []
        for c, det in detections.items():
            k = body_candidates(self.model, theta, c, det, self.candidates[c])
            if not len(k) or not bright:
                continue
            cam = self.rig.camera(c)
            dirs = cam.unproject(k.col, k.row, attitude)
            if self.fit_velocity:
                from starnav.geometry.frames import aberrate

                dirs = aberrate(dirs, -np.asarray(theta[4:7] if self.yaw_only else theta[6:9]))
            # a body fainter than PRIOR_BODY_MAG is told from stars by its place: the only candidate within the
            # prior's window around its predicted pixel, a window of at most PRIOR_FAINT_WINDOW_PX
            pcol, prow, pin = cam.project(at_prior.unit, attitude, PRIOR_FAINT_WINDOW_PX)
            placed = {}
            for b in bright:
                if at_prior.mag[b] <= PRIOR_BODY_MAG:
                    continue
                window = WINDOW_SIGMAS * sigma / float(at_prior.distance[b]) * cam.fx + BODY_EDGE_PX
                near = np.flatnonzero(np.hypot(k.col - pcol[b], k.row - prow[b]) <= window)
                if pin[b] and window <= PRIOR_FAINT_WINDOW_PX and len(near) == 1:
                    placed[b] = int(near[0])
            for j in range(len(k)):
                u = dirs[j, :2]
                norm = float(np.hypot(*u))
                if norm < 0.5:  # a line of sight far out of the ecliptic plane crosses it badly
                    continue
                u = u / norm
                for b in bright:
                    if at_prior.mag[b] > PRIOR_BODY_MAG and placed.get(b) != j:
                        continue
                    t = float((helio[b, :2] - p0) @ u)  # the probe at body - t u, t > 0: the body ahead
                    if t <= 0:
                        continue
                    p = helio[b, :2] - t * u
                    if float(np.sum((p - p0) ** 2)) > (WINDOW_SIGMAS * sigma) ** 2:
                        continue
                    if not (x0 - mx <= p[0] <= x1 + mx and z0 - mz <= p[1] <= z1 + mz):
                        continue
                    fp = float(at_prior.flux[b]) * (float(at_prior.distance[b]) / t) ** 2  # phase held at the prior's
                    fd = float(k.flux[j])
                    if not (fd <= fp * FLUX_FACTOR and (bool(k.saturated[j]) or fd * FLUX_FACTOR >= fp)):
                        continue
                    kept.append((float(np.sum((p - p0) ** 2)), c, at_prior.names[b], p, u, t / cam.fx))  # 1e6 km per px
        if not kept:
            notes.append(f"bodies: no body on a line of sight within {WINDOW_SIGMAS:g} sigma of the prior; position held")
            return None
        kept.sort(key=lambda a: a[0])
        d2, c, name, p, u, km_per_px = kept[0]
        rivals = [other for other in kept[1:] if float(np.linalg.norm(other[3] - p)) > sigma]
        if rivals and (rivals[0][0] - d2) / sigma ** 2 < PRIOR_BODY_MARGIN:
            apart = float(np.linalg.norm(rivals[0][3] - p))
            notes.append(f"bodies: {len(kept)} body lines of sight near the prior disagree by {apart * UNITS_KM:.3g} km; "
                         "position held")
            return None
        across = max(fit.sigma_px, BODY_SIGMA_SATURATED_PX[-1][1]) * km_per_px  # 1e6 km across the line
        cov = fit.cov.copy()
        uu = np.outer(u, u)
        cov[:2, :] = 0.0
        cov[:, :2] = 0.0
        cov[:2, :2] = sigma ** 2 * uu + across ** 2 * (np.eye(2) - uu)
        theta[:2] = p
        notes.append(f"bodies: {c}:{name} and the prior (position across its line of sight from the image, along it "
                     "the prior's)")
        return PoseFit(theta=theta, cov=cov, rms_px=fit.rms_px, sigma_px=fit.sigma_px, matched=fit.matched,
                       residuals=fit.residuals, free=fit.free, iterations=fit.iterations)

    def _two_bodies(self, fit: PoseFit, detections: Mapping[str, Detections], usable: Mapping[str, Detections],
                    prior: np.ndarray | None, epoch_tdb: str | None, notes: list[str]) -> tuple[PoseFit, bool]:
        """The star fit with the position fitted from the bodies in view, or the star fit unchanged (position held).

        Returns (fit, position observable).  The position is fitted only when ``MIN_BODIES``
        distinct bodies match one candidate position and no other candidate explains as many.
        """
        if epoch_tdb is None:
            notes.append("bodies: the sample has no epoch_tdb; position held")
            return fit, False
        theta = fit.theta.copy()
        cands = {c: body_candidates(self.model, theta, c, det, self.candidates[c]) for c, det in detections.items()}
        total = sum(len(c) for c in cands.values())
        if total < MIN_BODIES:
            notes.append(f"bodies: {total} point sources not explained by stars, {MIN_BODIES} needed; position held")
            return fit, False
        from starnav.sky.bodies import heliocentric_positions

        helio = heliocentric_positions(self.config, epoch_tdb, self.body_names)
        attitude = self.model.attitude(theta)
        dirs = np.concatenate([self.rig.camera(c).unproject(k.col, k.row, attitude) for c, k in cands.items() if len(k)])
        velocity = theta[4:7] if self.yaw_only else theta[6:9]
        if self.fit_velocity:  # the lines of sight without the fitted aberration (to first order in v/c)
            from starnav.geometry.frames import aberrate

            dirs = aberrate(dirs, -np.asarray(velocity))
        hyps = body_position_hypotheses(dirs, helio, self.bounds, float(self.centre[2]))
        if prior is not None:
            hyps = np.concatenate([np.asarray(prior[:3], dtype=np.float64)[None, :], hyps])
        ranked = self._rank_positions(hyps, helio, attitude, cands)
        accepted: list[tuple[PoseFit, list[str], list[str]]] = []
        reasons: list[str] = []
        saved_steps = self.model.steps.copy()
        try:
            for p in ranked[:HYPOTHESES_REFINED]:
                if any(np.linalg.norm(p - a.theta[:3]) < max(1.0, 5.0 * float(np.max(a.std[:2]))) for a, _, _ in accepted):
                    continue  # the same solution from another pair of lines of sight
                got, why = self._fit_bodies(theta, p, cands, detections, usable, epoch_tdb, fit.sigma_px)
                if got is not None:
                    accepted.append(got)
                else:
                    reasons.append(why)
        finally:
            self.model.steps = saved_steps
        if not accepted:
            why = reasons[0] if reasons else f"no position puts {MIN_BODIES} bodies on the {total} unexplained point sources"
            notes.append(f"bodies: {why}; position held")
            return fit, False
        accepted.sort(key=lambda a: -len(a[1]))
        best, seen, detail = accepted[0]
        for other, other_seen, _ in accepted[1:]:
            apart = np.linalg.norm(other.theta[:3] - best.theta[:3])
            if len(other_seen) == len(seen) and apart > max(1.0, 5.0 * float(np.max(best.std[:2]))):
                notes.append(f"bodies: two positions {apart * UNITS_KM:.3g} km apart explain {len(seen)} bodies; position held")
                return fit, False
        sigma = float(np.max(best.std[:2]))
        span = max(self.bounds["x"][1] - self.bounds["x"][0], self.bounds["z"][1] - self.bounds["z"][0])
        if not sigma <= POSITION_SIGMA_MAX * span:
            notes.append(f"bodies: {' '.join(seen)} fix the position only to {sigma * UNITS_KM:.3g} km; position held")
            return fit, False
        notes.append(f"bodies: {' '.join(detail)}")
        return best, True

    def _rank_positions(self, hyps: np.ndarray, helio: np.ndarray, attitude: np.ndarray, cands) -> list[np.ndarray]:
        """Distinct candidate positions that put at least MIN_BODIES bodies on candidate detections, best first."""
        if len(hyps) == 0:
            return []
        _, first = np.unique(np.round(hyps / 0.2), axis=0, return_index=True)
        hyps = hyps[np.sort(first)]
        v = helio[None, :, :] - hyps[:, None, :]
        v /= np.linalg.norm(v, axis=2, keepdims=True)
        score = np.zeros(len(hyps))
        miss = np.zeros(len(hyps))
        for c, k in cands.items():
            if not len(k):
                continue
            col, row, inside = self.rig.camera(c).project(v.reshape(-1, 3), attitude)
            col, row, inside = col.reshape(len(hyps), -1), row.reshape(len(hyps), -1), inside.reshape(len(hyps), -1)
            d = np.hypot(col[:, :, None] - k.col[None, None, :], row[:, :, None] - k.row[None, None, :])
            hit = (d < HYPOTHESIS_GATE_PX) & inside[:, :, None]
            score += np.minimum(hit.any(axis=2).sum(axis=1), hit.any(axis=1).sum(axis=1))
            miss += np.where(hit, d, 0.0).sum(axis=(1, 2))
        order = np.lexsort((miss, -score))  # most bodies on candidates, then the closest
        return [hyps[i] for i in order if score[i] >= MIN_BODIES]

    def _associate_bodies(self, theta: np.ndarray, view, cands, detections, gate: float, sigma_px: float,
                          usable: Mapping[str, Detections]) -> tuple[dict[str, CameraMatches], list[str], str | None]:
        """Body matches per camera (keyed ``camera:bodies``), the 'camera:body' names, and why the position is wrong (or None).

        A bright body predicted in a camera must be detected there, unless the camera is not ``usable`` (fewer than
        MIN_STARS detections: a frame washed out by the Sun's glare shows neither its stars nor its bodies).
        """
        out: dict[str, CameraMatches] = {}
        seen: list[str] = []
        index = np.arange(len(view.names))
        usable = view.mag <= self.config.mag_limit
        for c, k in cands.items():
            cam = self.rig.camera(c)
            col, row, inside = self.model.pixels(theta, c, index, bodies=True)
            inside &= usable & (col > BODY_EDGE_PX) & (col < cam.width - BODY_EDGE_PX)
            inside &= (row > BODY_EDGE_PX) & (row < cam.height - BODY_EDGE_PX)
            det = detections[c]
            for b in np.flatnonzero(inside & (view.mag <= MISSING_MAG)) if c in usable else ():
                blended = np.sum(np.hypot(col[inside] - col[b], row[inside] - row[b]) < BLEND_PX) > 1
                reach = BLEND_PX if blended else max(gate, 2.0)  # a blend's blob is centred between its bodies
                if not len(det) or np.min(np.hypot(det.col - col[b], det.row - row[b])) > reach:
                    return {}, [], f"{view.names[b]} (mag {view.mag[b]:.1f}) predicted in camera {c} is not there"
            sel = np.flatnonzero(inside)
            if not len(sel) or not len(k):
                continue
            widen = np.zeros(len(sel))
            keep = np.ones(len(sel), dtype=bool)
            for a in range(len(sel)):  # blends: the brightest of bodies closer than BLEND_PX stands for the blob
                sep = np.hypot(col[sel] - col[sel[a]], row[sel] - row[sel[a]])
                near = (sep < BLEND_PX) & (np.arange(len(sel)) != a)
                if near.any():
                    widen[a] = 0.5 * float(sep[near].max())
                    keep[a] = bool(view.flux[sel[a]] >= view.flux[sel[near]].max())
            sel, widen = sel[keep], widen[keep]
            d, r = mutual_matches(k.col, k.row, col[sel], row[sel], gate)
            fd, fp = k.flux[d], view.flux[sel[r]]
            ok = np.where(k.saturated[d], fd <= fp * FLUX_FACTOR, (fd <= fp * FLUX_FACTOR) & (fd * FLUX_FACTOR >= fp))
            d, r = d[ok], r[ok]
            if len(d):  # a catalogue star within CROWD_PX pulls the blob's centroid: such bodies are left out, like stars
                scol, srow, sin = self.model.pixels(theta, c, self.candidates[c], margin=CROWD_PX)
                tree = cKDTree(np.stack([scol[sin], srow[sin]], axis=1)) if sin.any() else None
                sflux = self.sky.flux[self.candidates[c][sin]]
                clear = np.ones(len(d), dtype=bool)
                for j in range(len(d)) if tree is not None else ():
                    reach = min(CROWD_PX, math.sqrt(k.npix[d[j]] / math.pi) + CROWD_PSF_SIGMAS * self.config.psf_sigma)
                    near = tree.query_ball_point([col[sel[r[j]]], row[sel[r[j]]]], reach)
                    clear[j] = not near or float(np.max(sflux[near])) < CROWD_CONTRAST * k.flux[d[j]]
                d, r = d[clear], r[clear]
            if not len(d):
                continue
            if self._measurer is not None:  # each body's centre of figure and covariance from its image
                mcol, mrow, star, sigma = self._measured(c, theta, view, k, d, sel[r], np.flatnonzero(inside), col, row, sel)
            else:  # the blobs' centroids, with sigmas measured on the renders of the 7 x 7 px stamps
                mcol, mrow, star = k.col[d], k.row[d], sel[r]
                sigma = np.hypot(np.maximum(sigma_px, [saturated_sigma(int(n)) if sat else 0.0
                                                        for n, sat in zip(k.npix[d], k.saturated[d])]), widen[r])
            if not len(star):
                continue
            out[f"{c}:bodies"] = CameraMatches(col=mcol, row=mrow, star=star, sigma=sigma, camera=c, bodies=True)
            seen += [f"{c}:{view.names[b]}" for b in star]
        return out, seen, None

    def _measured(self, c: str, theta: np.ndarray, view, k, d: np.ndarray, matched: np.ndarray, inside: np.ndarray,
                  col: np.ndarray, row: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(col, row, body index, sigma) of the matched bodies' centres of figure in camera ``c`` (:mod:`body_measure`).

        A fainter body that was one blob with a matched brighter one (``inside`` but not in ``sel``) is measured too,
        from the brighter one's offset: resolvable pairs give both.  Blends and failed fits are left out, with a note.
        """
        from starnav.solve.body_measure import PredictedBody, centre_sigma

        cam = self.rig.camera(c)
        attitude = self.model.attitude(theta)
        psf = self.rig.camera(c).psf_sigma or self.config.psf_sigma
        scol, srow, sin = self.model.pixels(theta, c, self.candidates[c])
        self._measurer.mask_stars(c, scol[sin], srow[sin], self.sky.flux[self.candidates[c][sin]], psf)
        predicted = {int(b): PredictedBody(int(b), float(col[b]), float(row[b]), float(view.angular_radius[b] * max(cam.fx, cam.fy)))
                     for b in inside}
        todo = [(int(b), (float(k.col[j]), float(k.row[j]))) for j, b in zip(d, matched)]
        for b, guess in list(todo):
            for other in inside:
                if int(other) not in sel and int(other) != b and math.hypot(col[other] - col[b], row[other] - row[b]) < BLEND_PX:
                    todo.append((int(other), (guess[0] + col[other] - col[b], guess[1] + row[other] - row[b])))
        out = []
        for b, guess in todo:
            got = self._measurer.measure(c, cam, attitude, view, predicted[b], guess, psf, list(predicted.values()))
            name = f"{c}:{view.names[b]}"
            if got.kind in ("psf", "limb", "saturated"):
                out.append((got.col, got.row, b, centre_sigma(got)))
                self._body_kinds[name] = got.kind
            else:
                self._body_left[name] = got.note
        if not out:
            return np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0)
        a = np.array(out)
        return a[:, 0], a[:, 1], a[:, 2].astype(np.int64), a[:, 3]

    def _fit_bodies(self, theta0: np.ndarray, p: np.ndarray, cands, detections, usable, epoch_tdb: str,
                    sigma_px: float) -> tuple[tuple[PoseFit, list[str]] | None, str | None]:
        """Stars and bodies fitted together from position ``p``: ((fit, bodies seen, detail), None) when accepted, else (None, why).

        ``detail``: per body used, 'camera:body' with how its centre was measured and its residual (px and in its own
        sigmas) (:meth:`_body_detail`); then the bodies left out and why (a blend, a failed centre fit, a residual
        beyond BODY_RESIDUAL_SIGMAS).
        """
        from starnav.sky.bodies import body_view_at

        theta = np.asarray(theta0, dtype=np.float64).copy()
        theta[:3] = p
        if not self.free_with_position[2]:
            theta[2] = theta0[2]
        fit, seen = None, []
        self._body_kinds, self._body_left = {}, {}
        for n_pass, gate in enumerate(BODY_GATES):
            view = body_view_at(self.config, epoch_tdb, theta[:3], self.body_names)
            self.model_names = view.names
            self.model.beacons = Beacons(vectors=view.unit * view.distance[:, None], origin=theta[:3].copy())
            bodies, seen, wrong = self._associate_bodies(theta, view, cands, detections, gate, sigma_px, usable)
            if wrong:
                return None, wrong
            names = {s.split(":", 1)[1] for s in seen}
            if len(names) < MIN_BODIES:
                left = "".join(f", {n} left out ({why})" for n, why in self._body_left.items())
                return None, f"{len(names)} bodies matched ({' '.join(seen) or 'none'}){left}, {MIN_BODIES} needed"
            nearest = float(np.min(view.distance[[view.names.index(n) for n in names]]))
            self.model.steps = self.model.steps.copy()
            self.model.steps[:3] = min(0.5, 0.01 * nearest)
            stars = associate(self.model, theta, usable, self.candidates, GATES[-1][0])
            stars = {c: m for c, m in stars.items() if len(m)}
            if sum(len(m) for m in stars.values()) < MIN_STARS:
                return None, "the stars no longer match"
            last = n_pass == len(BODY_GATES) - 1
            fit = fit_pose(self.model, {**stars, **bodies}, theta, self.free_with_position, iterations=10 if last else 5)
            theta = fit.theta
        (x0, x1), (z0, z1) = self.bounds["x"], self.bounds["z"]
        mx, mz = 0.05 * (x1 - x0), 0.05 * (z1 - z0)
        if not (x0 - mx <= theta[0] <= x1 + mx and z0 - mz <= theta[1] <= z1 + mz):
            return None, "the fitted position is outside the sampled range"
        if not fit.rms_px < MAX_RMS_PX:
            return None, f"star residual {fit.rms_px:.2f} px RMS with the bodies"
        while True:  # a body whose residual is beyond BODY_RESIDUAL_SIGMAS is left out (a biased blob) while two remain
            worst = max(((float(np.max(np.abs(fit.residuals[key]) / (m.sigma[:, None] + BODY_RESIDUAL_FLOOR_PX))), key, j)
                         for key, m in bodies.items() for j in range(len(m))), default=(0.0, None, 0))
            if worst[0] <= BODY_RESIDUAL_SIGMAS:
                detail = self._body_detail(fit, bodies)
                if self._body_left:
                    detail.append("; bodies left out: " + ", ".join(f"{n} ({why})" for n, why in self._body_left.items()))
                return (fit, seen, detail), None
            key, j = worst[1], worst[2]
            m = bodies[key]
            name = f"{m.camera}:{self.model_names[int(m.star[j])]}"
            rest = [b for b in seen if b != name]
            self._body_left[name] = f"residual {worst[0]:.1f} sigma"
            if len({b.split(":", 1)[1] for b in rest}) < MIN_BODIES:
                return None, f"{name}'s residual is {worst[0]:.1f} sigma, and {MIN_BODIES} bodies are needed without it"
            keep = np.arange(len(m)) != j
            bodies = dict(bodies)
            if keep.any():
                bodies[key] = CameraMatches(col=m.col[keep], row=m.row[keep], star=m.star[keep], sigma=m.sigma[keep],
                                            camera=m.camera, bodies=True)
            else:
                del bodies[key]
            seen = rest
            fit = fit_pose(self.model, {**stars, **bodies}, fit.theta, self.free_with_position, iterations=10)

    def _body_detail(self, fit: PoseFit, bodies: Mapping[str, CameraMatches]) -> list[str]:
        """The solve note's per-body entries: 'camera:body[how its centre was measured,residual px,residual / its sigma]'."""
        out = []
        for key, m in bodies.items():
            for j in range(len(m)):
                name = f"{m.camera}:{self.model_names[int(m.star[j])]}"
                res = float(np.hypot(*fit.residuals[key][j]))
                kind = self._body_kinds.get(name, "blob")
                out.append(f"{name}[{kind},{res:.3f}px,{res / float(m.sigma[j]):.1f}sig]")
        return out

    def _result(self, fit: PoseFit, detected: dict[str, int], usable, mode: str, notes: list[str],
                observable: bool | None = None, fix: str = "") -> SolveResult:
        std = fit.std
        attitude = self.model.attitude(fit.theta)
        general = {}
        if self.yaw_only:
            general.update(yaw_deg=float(fit.theta[3] % 360.0), sigma_yaw_deg=float(std[3]))
            if self.fit_velocity:
                general.update(velocity=tuple(float(v) for v in fit.theta[4:7]), sigma_velocity_kms=tuple(float(v) for v in std[4:7]))
        else:
            general.update(sigma_attitude_arcsec=tuple(float(a * 206264.80624709636) for a in std[3:6]))
            if self.fit_velocity:
                general.update(velocity=tuple(float(v) for v in fit.theta[6:9]), sigma_velocity_kms=tuple(float(v) for v in std[6:9]))
        return SolveResult(
            status="solved", x=float(fit.theta[0]), z=float(fit.theta[1]), y=float(fit.theta[2]),
            sigma_x=float(std[0]), sigma_z=float(std[1]), sigma_y=float(std[2]),
            quat=tuple(float(v) for v in matrix_to_quaternion(attitude)), **general,
            matched={c: fit.matched.get(c, 0) for c in self.cameras}, detected=detected, rms_px=fit.rms_px, sigma_px=fit.sigma_px,
            mode=mode, position_observable=self.position_free if observable is None else observable,
            position_fix=fix or ("stars" if observable is None and self.position_free else ""),
            note="; ".join(notes),
        )


def saturated_sigma(npix: int) -> float:
    """A saturated body's centroid 1-sigma (px per axis) for a blob of ``npix`` pixels (BODY_SIGMA_SATURATED_PX)."""
    for limit, sigma in BODY_SIGMA_SATURATED_PX:
        if limit is None or npix < limit:
            return sigma
    return BODY_SIGMA_SATURATED_PX[-1][1]


def load_linear(path: Path) -> np.ndarray:
    """A dataset image as linear light: sRGB PNG (8/16 bit) decoded, or an EXR read as is.  Raises ValueError/OSError."""
    path = Path(path)
    if path.suffix.lower() == ".exr":
        from starnav.io.imaging import read_exr

        return np.asarray(read_exr(path), dtype=np.float64)
    from starnav.io.imaging import linear_from_png_pixels
    from starnav.io.png import read_png

    return linear_from_png_pixels(read_png(path))
