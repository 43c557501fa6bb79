"""Star identification: which detected star is which catalogue star, with a prior pose or from scratch.

*With a prior pose*: project the catalogue (:class:`starnav.solve.fit.PoseModel`),
pair detections and projected stars by mutual nearest neighbour inside a gate;
the caller shrinks the gate as the fit converges.

*Lost in space* (no prior): the probe's attitude is a yaw about the world Z axis
(frames: camera axes at yaw psi are Rz(psi) times those at yaw 0), so a detected
star's polar angle from Z does not depend on yaw, and its azimuth is the catalogue
star's minus psi.  On a star sphere the probe's position shifts every apparent
direction by up to reach/radius (degrees for the sphere presets), so the search
runs over a grid of positions: at each, catalogue stars' apparent polar angles are
compared with the detections' (and fluxes within a factor), and every compatible
pair votes for a yaw.  The grid point and yaw with the most consistent votes seed
the fit.  For the real sky (Hipparcos distances) the shift is below a microradian
and the grid is one point.

*With an uncertain prior* (a network's pose, with its 1-sigma): the same search, restricted
to a window of ``WINDOW_SIGMAS`` around the prior (:func:`window_search`): the grid points
near the prior's position and the yaws near its yaw.  Pure numpy (+ scipy's KD-tree for neighbour queries).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np
from scipy.spatial import cKDTree

from starnav.geometry.frames import CAMERAS, apparent_directions
from starnav.solve.detections import Detections
from starnav.solve.fit import CameraMatches, PoseModel

GRID_STEP_RAD = 0.012
"""Position-grid spacing of the lost-in-space search, as an apparent sky shift (0.69 deg)."""
POLAR_TOL_RAD = 0.0095
"""Largest polar-angle difference of a voting pair: the grid's half-diagonal plus centroid slack."""
YAW_BIN_DEG = 2.0
"""Yaw histogram bin (two histograms offset by half a bin catch peaks on bin edges)."""
MIN_POLAR_RAD = math.radians(6.0)
"""Detections closer than this to the yaw axis vote for no yaw (their azimuth is too sensitive)."""
FLUX_FACTOR = 3.0
"""A voting pair's detected flux must lie within this factor of the catalogue flux (saturated: at most 1/factor of it)."""
VOTERS = 25
"""Brightest detections per camera that vote."""
SHIFT_NONE_RAD = 1e-6
"""Below this largest apparent shift the position grid is a single point (position unobservable)."""


@dataclass(frozen=True)
class Hypothesis:
    """A candidate pose from the lost-in-space search and its vote count."""

    theta: np.ndarray
    votes: float


def mutual_matches(det_col: np.ndarray, det_row: np.ndarray, ref_col: np.ndarray, ref_row: np.ndarray,
                   gate: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (det, ref) of mutual nearest neighbours closer than ``gate`` px."""
    if len(det_col) == 0 or len(ref_col) == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z
    det_xy = np.stack([det_col, det_row], axis=1)
    ref_xy = np.stack([ref_col, ref_row], axis=1)
    d1, ref_of_det = cKDTree(ref_xy).query(det_xy, distance_upper_bound=gate)
    _, det_of_ref = cKDTree(det_xy).query(ref_xy, distance_upper_bound=gate)
    ok = np.isfinite(d1)
    det = np.flatnonzero(ok)
    ref = ref_of_det[ok]
    mutual = det_of_ref[ref] == det
    return det[mutual], ref[mutual]


def crowded(col: np.ndarray, row: np.ndarray, flux: np.ndarray, min_sep: float, contrast: float = 0.02) -> np.ndarray:
    """Mask of stars with a neighbour within ``min_sep`` px brighter than ``contrast`` times their flux."""
    out = np.zeros(len(col), dtype=bool)
    if len(col) < 2:
        return out
    pairs = cKDTree(np.stack([col, row], axis=1)).query_pairs(min_sep, output_type="ndarray")
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        out[i[flux[j] > contrast * flux[i]]] = True
        out[j[flux[i] > contrast * flux[j]]] = True
    return out


def associate(model: PoseModel, theta: np.ndarray, detections: Mapping[str, Detections], candidates: Mapping[str, np.ndarray],
              gate: float, limit: int | None = None, edge: float = 3.0, min_sep: float = 5.0) -> dict[str, CameraMatches]:
    """Pair each camera's detections with the catalogue projected at ``theta`` (mutual nearest neighbours in ``gate`` px).

    Catalogue stars crowded by a neighbour (``min_sep`` px) or within ``edge`` px of
    the border are left out: their centroids are biased.  With ``limit``, only the
    ``limit`` brightest detections and the ``2 limit`` brightest projected stars take
    part (large gates need sparse fields to stay unambiguous).
    """
    out: dict[str, CameraMatches] = {}
    for camera, det in detections.items():
        width, height = model.size(camera)
        cand = candidates[camera]
        col, row, inside = model.pixels(theta, camera, cand)
        idx = cand[inside]
        col, row = col[inside], row[inside]
        flux = model.sky.flux[idx]
        good = ~crowded(col, row, flux, min_sep)
        good &= (col > edge) & (col < width - edge) & (row > edge) & (row < height - edge)
        idx, col, row, flux = idx[good], col[good], row[good], flux[good]
        eligible = len(idx)
        dsel = np.arange(len(det))
        if limit is not None:
            dsel = det.order()[:limit]
            keep = np.argsort(-flux, kind="stable")[: 2 * limit]
            idx, col, row = idx[keep], col[keep], row[keep]
        d, r = mutual_matches(det.col[dsel], det.row[dsel], col, row, gate)
        d = dsel[d]
        sigma = getattr(det, "sigma", None)
        saturated = getattr(det, "saturated", None)
        out[camera] = CameraMatches(col=det.col[d], row=det.row[d], star=idx[r], eligible=eligible,
                                    sigma=None if sigma is None else sigma[d], saturated=None if saturated is None else saturated[d])
    return out


def reachable_stars(model: PoseModel, reach: float, cameras: tuple[str, ...] = CAMERAS) -> dict[str, np.ndarray]:
    """Sky indices of the stars that can appear in each camera from any position within ``reach`` (1e6 km), any yaw."""
    sky = model.sky
    shift = np.arcsin(np.minimum(1.0, reach / sky.distance))
    out = {}
    for camera in cameras:
        cam = model.rig.camera(camera)
        fwd = cam.mount[2]
        if not model.yaw_only or abs(abs(fwd[2]) - 1.0) > 1e-12 or cam.distorted:
            out[camera] = np.arange(len(sky))  # the boresight can point anywhere
            continue
        half_diag = math.atan(math.hypot((cam.width / 2.0 + 8.0) / cam.fx, (cam.height / 2.0 + 8.0) / cam.fy))
        angle = np.arccos(np.clip(sky.unit @ np.array([0.0, 0.0, float(np.sign(fwd[2]))]), -1.0, 1.0))
        out[camera] = np.flatnonzero(angle <= half_diag + shift + 2e-3 + 1e-6)
    return out


def _position_grid(bounds: Mapping[str, tuple[float, float]], max_shift_rad: float, reach: float) -> np.ndarray:
    """(G, 2) grid of (x, z) positions whose apparent-sky shifts are GRID_STEP_RAD apart."""
    (x0, x1), (z0, z1) = bounds["x"], bounds["z"]
    if max_shift_rad < SHIFT_NONE_RAD:
        return np.array([[0.5 * (x0 + x1), 0.5 * (z0 + z1)]])
    step = GRID_STEP_RAD * reach / max_shift_rad
    xs = np.arange(x0 + step / 2, x1, step) if x1 - x0 > step else np.array([0.5 * (x0 + x1)])
    zs = np.arange(z0 + step / 2, z1, step) if z1 - z0 > step else np.array([0.5 * (z0 + z1)])
    gx, gz = np.meshgrid(xs, zs, indexing="ij")
    return np.stack([gx.ravel(), gz.ravel()], axis=1)


def _reach(bounds: Mapping[str, tuple[float, float]]) -> float:
    """The largest distance (1e6 km) of the position range from the origin (at least 1e-9)."""
    reach = math.sqrt(max(abs(bounds["x"][0]), abs(bounds["x"][1])) ** 2 + max(abs(bounds["z"][0]), abs(bounds["z"][1])) ** 2)
    return max(reach, 1e-9)


@dataclass(frozen=True)
class _Voters:
    """One camera's voting detections (yaw-0 polar angles and azimuths) and the catalogue stars they may be."""

    polar: np.ndarray
    azimuth_deg: np.ndarray
    ok: np.ndarray
    """(detections, stars) flux-compatible pairs, detections near the yaw axis left out."""
    stars: np.ndarray


def _voters(model: PoseModel, detections: Mapping[str, Detections], candidates: Mapping[str, np.ndarray]) -> list[_Voters]:
    """The voters of every camera with at least three detections."""
    sky = model.sky
    out = []
    for camera, det in detections.items():
        order = det.order()
        order = order[:VOTERS]
        if len(order) < 3:
            continue
        d0 = model.rig.camera(camera).unproject(det.col[order], det.row[order], np.eye(3))
        polar_d = np.arccos(np.clip(d0[:, 2], -1.0, 1.0))
        az_d = np.degrees(np.arctan2(d0[:, 1], d0[:, 0]))
        near_axis = (polar_d < MIN_POLAR_RAD) | (polar_d > math.pi - MIN_POLAR_RAD)
        fdet, sat = det.flux[order], det.saturated[order]
        cand = candidates[camera]
        faint = np.min(fdet) / FLUX_FACTOR
        stars = cand[sky.flux[cand] >= faint]
        stars = stars[np.argsort(-sky.flux[stars], kind="stable")[:400]]
        fcat = sky.flux[stars]
        ok_flux = np.where(sat[:, None], fdet[:, None] <= fcat[None, :] * FLUX_FACTOR,
                           (fdet[:, None] <= fcat[None, :] * FLUX_FACTOR) & (fdet[:, None] * FLUX_FACTOR >= fcat[None, :]))
        ok_flux &= ~near_axis[:, None]
        out.append(_Voters(polar_d, az_d, ok_flux, stars))
    return out


def _pairs(model: PoseModel, v: _Voters, x: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    """(detection, yaw_deg) of the pairs whose polar angles agree at position (x, z)."""
    sky = model.sky
    dirs = apparent_directions(sky.unit[v.stars], sky.distance[v.stars], model.position(np.array([x, z, 0.0, 0.0])))
    polar_c = np.arccos(np.clip(dirs[:, 2], -1.0, 1.0))
    az_c = np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0]))
    a, i = np.nonzero(v.ok & (np.abs(v.polar[:, None] - polar_c[None, :]) < POLAR_TOL_RAD))
    return a, (az_c[i] - v.azimuth_deg[a]) % 360.0


def _vote(model: PoseModel, voters: list[_Voters], grid: np.ndarray, yaw_window: tuple[float, float] | None = None) -> np.ndarray:
    """(2, G, bins) yaw votes per grid position (two histograms offset by half a bin).

    ``yaw_window``: (centre, half width) in degrees; pairs whose yaw lies outside it do not vote.
    """
    nbins = int(round(360.0 / YAW_BIN_DEG))
    votes = np.zeros((2, len(grid), nbins))
    for v in voters:
        for g, (x, z) in enumerate(grid):
            a, yaw = _pairs(model, v, x, z)
            if yaw_window is not None:
                inside = np.abs((yaw - yaw_window[0] + 180.0) % 360.0 - 180.0) <= yaw_window[1]
                a, yaw = a[inside], yaw[inside]
            if a.size == 0:
                continue
            for h, offset in enumerate((0.0, 0.5 * YAW_BIN_DEG)):
                b = (((yaw + offset) % 360.0) / YAW_BIN_DEG).astype(np.int64) % nbins
                # one vote per detection and bin: a detection cannot support a yaw twice
                key = np.unique(a * nbins + b)
                votes[h, g] += np.bincount(key % nbins, minlength=nbins)
    return votes


def _hypotheses(votes: np.ndarray, grid: np.ndarray, y: float, hypotheses: int) -> list[Hypothesis]:
    """The best (grid, yaw-bin) cells of a vote, one per grid point and distinct, best first."""
    best = []
    for h, offset in enumerate((0.0, 0.5 * YAW_BIN_DEG)):
        for g in range(len(grid)):
            b = int(np.argmax(votes[h, g]))
            best.append((votes[h, g, b], g, (b + 0.5) * YAW_BIN_DEG - offset))
    best.sort(key=lambda t: -t[0])
    out: list[Hypothesis] = []
    for v, g, yaw in best:
        if v <= 0:
            break
        theta = np.array([grid[g, 0], grid[g, 1], y, yaw % 360.0])
        if any(np.allclose(theta[:2], o.theta[:2]) and abs(((theta[3] - o.theta[3]) + 180) % 360 - 180) < 2 * YAW_BIN_DEG for o in out):
            continue
        out.append(Hypothesis(theta=theta, votes=float(v)))
        if len(out) >= hypotheses:
            break
    return out


def lost_in_space(model: PoseModel, detections: Mapping[str, Detections], bounds: Mapping[str, tuple[float, float]],
                  candidates: Mapping[str, np.ndarray], hypotheses: int = 4, median_yaw: bool = False) -> list[Hypothesis]:
    """Candidate poses, best first, from polar-angle matching over a position grid and yaw voting.

    ``median_yaw``: each candidate's yaw is its cell's median vote (:func:`_median_yaw`) instead of its bin's
    centre, which can be a bin (YAW_BIN_DEG) from the truth: more pixels than a first association gate reaches
    in a sharp camera (2 deg is 62 px at 2048 px and 60 deg).
    """
    reach = _reach(bounds)
    max_shift = float(np.max(np.arcsin(np.minimum(1.0, reach / model.sky.distance))))
    grid = _position_grid(bounds, max_shift, reach)
    voters = _voters(model, detections, candidates)
    out = _hypotheses(_vote(model, voters, grid), grid, 0.5 * sum(bounds["y"]), hypotheses)
    if not median_yaw:
        return out
    return [Hypothesis(theta=np.r_[h.theta[:3], _median_yaw(model, voters, h.theta)], votes=h.votes) for h in out]


WINDOW_SIGMAS = 3.0
"""Half width of a prior's search window, in the prior's 1-sigma (position per axis, yaw)."""


def window_grid(bounds: Mapping[str, tuple[float, float]], max_shift_rad: float, reach: float, centre: np.ndarray,
                half: float) -> np.ndarray:
    """(G, 2) positions of the lost-in-space grid's spacing within ``half`` (1e6 km, per axis) of ``centre``, in the range.

    The grid is centred on ``centre`` (clipped to the range), so its first point is the prior's own position.
    A window narrower than one grid step (and any window where the position is unobservable, ``max_shift_rad``
    below SHIFT_NONE_RAD) is ``centre`` alone, unclipped: the fit starts, or holds the position, where the prior
    puts it, as with an exact prior.
    """
    (x0, x1), (z0, z1) = bounds["x"], bounds["z"]
    step = GRID_STEP_RAD * reach / max_shift_rad if max_shift_rad >= SHIFT_NONE_RAD else math.inf
    n = math.floor(max(0.0, half) / step) if math.isfinite(step) else 0
    if n == 0:
        return np.array([[float(centre[0]), float(centre[1])]])
    c = np.array([min(max(float(centre[0]), x0), x1), min(max(float(centre[1]), z0), z1)])
    k = np.arange(-n, n + 1) * step
    k = k[np.argsort(np.abs(k), kind="stable")]  # the centre first
    axes = []
    for cc, lo, hi in ((c[0], x0, x1), (c[1], z0, z1)):
        v = cc + k
        v = v[(v >= lo - 0.5 * step) & (v <= hi + 0.5 * step)]
        axes.append(np.clip(v, lo, hi))
    gx, gz = np.meshgrid(axes[0], axes[1], indexing="ij")
    grid = np.stack([gx.ravel(), gz.ravel()], axis=1)
    order = np.argsort(np.hypot(grid[:, 0] - c[0], grid[:, 1] - c[1]), kind="stable")
    return grid[order]


def window_search(model: PoseModel, detections: Mapping[str, Detections], bounds: Mapping[str, tuple[float, float]],
                  candidates: Mapping[str, np.ndarray], prior: np.ndarray, sigma_position: float, sigma_yaw_deg: float,
                  sigmas: float = WINDOW_SIGMAS, hypotheses: int = 4) -> list[Hypothesis]:
    """Lost-in-space's search restricted to a window around a prior (x, z, y, yaw_deg): candidate poses, best first.

    The position grid (lost in space's spacing) covers ``sigmas`` times ``sigma_position`` (1e6 km, per axis)
    around the prior's position and only pairs whose yaw lies within ``sigmas`` times ``sigma_yaw_deg`` of the
    prior's vote.  Each candidate's yaw is the median of its cell's votes (:func:`_median_yaw`), not the bin's
    centre: arcseconds from the truth on the real sky, tenths of a degree on a star sphere (where the grid's
    spacing limits it), so its refinement can start at a fine gate.
    """
    reach = _reach(bounds)
    max_shift = float(np.max(np.arcsin(np.minimum(1.0, reach / model.sky.distance))))
    grid = window_grid(bounds, max_shift, reach, np.asarray(prior[:2], dtype=np.float64), sigmas * float(sigma_position))
    half_yaw = sigmas * float(sigma_yaw_deg)
    window = None if half_yaw >= 180.0 else (float(prior[3]) % 360.0, max(half_yaw, YAW_BIN_DEG))
    voters = _voters(model, detections, candidates)
    out = _hypotheses(_vote(model, voters, grid, window), grid, float(prior[2]), hypotheses)
    return [Hypothesis(theta=np.r_[h.theta[:3], _median_yaw(model, voters, h.theta)], votes=h.votes) for h in out]


def _median_yaw(model: PoseModel, voters: list[_Voters], theta: np.ndarray) -> float:
    """A hypothesis's yaw (a bin's centre) replaced by the median yaw of its voting pairs (each detection's closest)."""
    offsets = []
    for v in voters:
        a, yaw = _pairs(model, v, float(theta[0]), float(theta[1]))
        d = (yaw - theta[3] + 180.0) % 360.0 - 180.0
        keep = np.abs(d) <= YAW_BIN_DEG
        a, d = a[keep], d[keep]
        order = np.lexsort((np.abs(d), a))
        _, first = np.unique(a[order], return_index=True)
        offsets.append(d[order][first])
    d = np.concatenate(offsets) if offsets else np.zeros(0)
    return float((theta[3] + (np.median(d) if d.size else 0.0)) % 360.0)


# ---------------------------------------------------------------------------------------------------
# Solar-system bodies as beacons (the solar preset): detections no star explains, and positions from them.

BODY_CLEAR_PX = 1.5
"""A detection this close to a projected catalogue star bright enough to have made it is that star's, not a body's."""
FRAGMENT_PX = 4.0
"""Detections closer than this to a saturated one are pieces of its blob (the deblender can split a flat top or a wing)."""
HYPOTHESIS_MIN_SINE = math.sin(math.radians(0.5))
"""Two lines of sight closer than this in direction intersect too obliquely to seed a position."""


@dataclass(frozen=True)
class BodyCandidates:
    """Detections of one camera that no catalogue star explains (saturated fragments merged): possible bodies."""

    col: np.ndarray
    row: np.ndarray
    flux: np.ndarray
    saturated: np.ndarray
    npix: np.ndarray

    def __len__(self) -> int:
        return int(self.col.shape[0])


def _merge_fragments(col, row, flux, sat, npix) -> tuple[np.ndarray, ...]:
    """Detections within FRAGMENT_PX of a saturated one merged with it (flux-weighted centroid of the pieces)."""
    n = len(col)
    parent = np.arange(n)

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    if sat.any() and n > 1:
        for a, b in cKDTree(np.stack([col, row], axis=1)).query_pairs(FRAGMENT_PX):
            if sat[a] or sat[b]:
                parent[root(int(a))] = root(int(b))
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(root(i), []).append(i)
    out = []
    for members in groups.values():
        m = np.array(members)
        w = np.maximum(flux[m], 1e-300)
        out.append((float(np.sum(col[m] * w) / w.sum()), float(np.sum(row[m] * w) / w.sum()), float(flux[m].sum()),
                    bool(sat[m].any()), int(npix[m].sum())))
    if not out:
        return tuple(np.zeros(0) for _ in range(5))
    c, r, f, s, p = (np.array(v) for v in zip(*out))
    return c, r, f, s.astype(bool), p.astype(np.int64)


def body_candidates(model: PoseModel, theta: np.ndarray, camera: str, det: Detections, stars: np.ndarray,
                    edge: float = 3.0) -> BodyCandidates:
    """The detections of ``camera`` that no catalogue star (of ``stars``, projected at ``theta``) explains.

    A detection is a star's when a projected catalogue star lies within BODY_CLEAR_PX and is
    at least 1/FLUX_FACTOR as bright as it (a body much brighter than a nearby faint star stays
    a candidate).  Pieces of one saturated blob are merged; candidates within ``edge`` px of the
    border (cut blobs) are dropped.
    """
    if len(det) == 0:
        z = np.zeros(0)
        return BodyCandidates(z, z, z, np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64))
    col, row, inside = model.pixels(theta, camera, stars, margin=BODY_CLEAR_PX)
    flux = model.sky.flux[stars[inside]]
    explained = np.zeros(len(det), dtype=bool)
    if inside.any():
        tree = cKDTree(np.stack([col[inside], row[inside]], axis=1))
        for i, near in enumerate(tree.query_ball_point(np.stack([det.col, det.row], axis=1), BODY_CLEAR_PX)):
            if near and float(np.max(flux[near])) * FLUX_FACTOR >= det.flux[i]:
                explained[i] = True
    keep = ~explained
    c, r, f, s, p = _merge_fragments(det.col[keep], det.row[keep], det.flux[keep], det.saturated[keep], det.npix[keep])
    width, height = model.size(camera)
    ok = (c > edge) & (c < width - edge) & (r > edge) & (r < height - edge)
    return BodyCandidates(c[ok], r[ok], f[ok], s[ok], p[ok])


def body_position_hypotheses(directions: np.ndarray, bodies: np.ndarray, bounds: Mapping[str, tuple[float, float]],
                             height: float, margin: float = 0.05) -> np.ndarray:
    """Probe positions (H, 3) where two lines of sight through two different bodies cross, in the plane Z = ``height``.

    ``directions``: (K, 3) world unit vectors of the candidate detections; ``bodies``: (N, 3)
    world positions of the bodies.  Each (detection, body) pair puts the probe on the line
    ``body - t direction`` (t > 0); two pairs with different detections and bodies cross at one
    point of the ecliptic plane (label y = world Z held at ``height``; out of the plane the
    lines are checked when the hypotheses are scored).  Positions outside the sampler's
    ``bounds`` (widened by ``margin`` of their span) are dropped.
    """
    k_idx, b_idx = np.meshgrid(np.arange(len(directions)), np.arange(len(bodies)), indexing="ij")
    k_idx, b_idx = k_idx.ravel(), b_idx.ravel()
    e = directions[k_idx, :2]
    b = bodies[b_idx, :2]
    i, j = np.triu_indices(len(k_idx), 1)
    ok = (k_idx[i] != k_idx[j]) & (b_idx[i] != b_idx[j])
    i, j = i[ok], j[ok]
    e1, e2, d = e[i], e[j], b[i] - b[j]
    cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    good = np.abs(cross) > HYPOTHESIS_MIN_SINE * np.maximum(scale, 1e-300)
    i, j, e1, e2, d, cross = i[good], j[good], e1[good], e2[good], d[good], cross[good]
    # b_i - t1 e1 = b_j - t2 e2  <=>  t1 e1 - t2 e2 = d
    t1 = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / cross
    t2 = -(e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / cross
    p = b[i] - t1[:, None] * e1
    front = (t1 > 0) & (t2 > 0)
    (x0, x1), (z0, z1) = bounds["x"], bounds["z"]
    mx, mz = margin * (x1 - x0), margin * (z1 - z0)
    inside = (p[:, 0] >= x0 - mx) & (p[:, 0] <= x1 + mx) & (p[:, 1] >= z0 - mz) & (p[:, 1] <= z1 + mz)
    p = p[front & inside]
    return np.concatenate([p, np.full((len(p), 1), float(height))], axis=1)
