"""Detections scored against the catalogue's projection, the yardstick of the tests and benchmarks.

:func:`project_catalogue` places the sky's stars in one camera of a pose; :func:`match`
pairs detections with them (mutual nearest neighbours,
:func:`starnav.solve.identify.mutual_matches`); :func:`isolated` marks the stars that no
brighter neighbour crowds (:func:`starnav.solve.identify.crowded`); :func:`compare_to_reference`
detects the stars of one image and scores them (offsets, flux rank correlation by
:func:`spearman`).  :func:`triangle_orientation` tells a mirrored image from a true one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from starnav.geometry.frames import project
from starnav.solve.detect import detect_stars
from starnav.solve.identify import crowded, mutual_matches


@dataclass(frozen=True)
class Projected:
    """Catalogue stars projected into one camera: pixel position, flux and index into the Sky."""

    col: np.ndarray
    row: np.ndarray
    flux: np.ndarray
    index: np.ndarray

    def __len__(self) -> int:
        return int(self.col.shape[0])


@dataclass(frozen=True)
class Matches:
    """Pairs of a detection and a projected star; ``offset`` in px (detected minus expected)."""

    det: np.ndarray
    ref: np.ndarray
    dcol: np.ndarray
    drow: np.ndarray

    def __len__(self) -> int:
        return int(self.det.shape[0])

    @property
    def distance(self) -> np.ndarray:
        return np.hypot(self.dcol, self.drow)


def project_catalogue(sky, pose, camera: str, resolution: int, fov_deg: float, margin: float = 0.0) -> Projected:
    """The sky's stars as the reference geometry places them in one camera of a pose."""
    col, row, inside = project(sky.directions_from(pose.position), pose.yaw_deg, camera, resolution, fov_deg, margin)
    idx = np.flatnonzero(inside)
    return Projected(col=col[idx], row=row[idx], flux=np.asarray(sky.flux)[idx], index=idx)


def isolated(col: np.ndarray, row: np.ndarray, flux: np.ndarray, min_sep: float = 4.0, contrast: float = 0.05) -> np.ndarray:
    """Mask of stars with no neighbour within ``min_sep`` px brighter than ``contrast`` times their flux.

    The complement of :func:`starnav.solve.identify.crowded` (a k-d tree's pairs within
    ``min_sep``, the distance ``min_sep`` itself included), with this module's default contrast.
    """
    c, r, f = (np.asarray(a, dtype=np.float64) for a in (col, row, flux))
    return ~crowded(c, r, f, min_sep, contrast)


def match(det_col: np.ndarray, det_row: np.ndarray, ref_col: np.ndarray, ref_row: np.ndarray, max_dist: float = 1.5) -> Matches:
    """Mutual-nearest-neighbour pairs of detections and projected stars closer than ``max_dist`` px.

    The pairs of :func:`starnav.solve.identify.mutual_matches` (k-d tree queries bounded by
    ``max_dist``), detections in increasing order, with their offsets.
    """
    dc, dr = np.asarray(det_col, dtype=np.float64), np.asarray(det_row, dtype=np.float64)
    rc, rr = np.asarray(ref_col, dtype=np.float64), np.asarray(ref_row, dtype=np.float64)
    det, ref = mutual_matches(dc, dr, rc, rr, max_dist)
    return Matches(det=det, ref=ref, dcol=dc[det] - rc[ref], drow=dr[det] - rr[ref])


def rankdata(a: np.ndarray) -> np.ndarray:
    """Ranks 1..n with ties given their average rank."""
    a = np.asarray(a, dtype=np.float64)
    order = np.argsort(a, kind="mergesort")
    ranks = np.empty(a.size)
    ranks[order] = np.arange(1, a.size + 1)
    _, inverse, counts = np.unique(a, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=ranks)
    return (sums / counts)[inverse]


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation of two equal-length samples."""
    ra, rb = rankdata(a), rankdata(b)
    ra -= ra.mean()
    rb -= rb.mean()
    den = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")


def triangle_orientation(col: np.ndarray, row: np.ndarray) -> float:
    """Signed area of the triangle of three image points in (col, row) coordinates (row down)."""
    c, r = np.asarray(col, dtype=np.float64), np.asarray(row, dtype=np.float64)
    return float(0.5 * ((c[1] - c[0]) * (r[2] - r[0]) - (c[2] - c[0]) * (r[1] - r[0])))


def compare_to_reference(image: np.ndarray, sky, pose, camera: str, resolution: int, fov_deg: float,
                         max_dist: float = 1.5, min_sep: float = 4.0, edge: float = 3.0) -> dict:
    """Detect stars in a linear image and score them against the catalogue projection.

    Scores use matched stars that are isolated (``min_sep``), unsaturated and at least
    ``edge`` px inside the image: ``median_offset`` (px), ``spearman`` of detected vs
    catalogue flux, ``flux_ratio`` (median detected / catalogue flux), and counts.
    """
    det = detect_stars(image)
    ref = project_catalogue(sky, pose, camera, resolution, fov_deg)
    m = match(det.col, det.row, ref.col, ref.row, max_dist)
    iso = isolated(ref.col, ref.row, ref.flux, min_sep)
    inner = (ref.col > edge) & (ref.col < resolution - edge) & (ref.row > edge) & (ref.row < resolution - edge)
    good = iso[m.ref] & inner[m.ref] & ~det.saturated[m.det]
    dist = m.distance[good]
    return {
        "detected": len(det), "projected": len(ref), "matched": len(m), "scored": int(good.sum()),
        "median_offset": float(np.median(dist)) if dist.size else float("nan"),
        "mean_dcol": float(np.mean(m.dcol[good])) if dist.size else float("nan"),
        "mean_drow": float(np.mean(m.drow[good])) if dist.size else float("nan"),
        "spearman": spearman(det.flux[m.det][good], ref.flux[m.ref][good]) if good.sum() > 2 else float("nan"),
        "flux_ratio": float(np.median(det.flux[m.det][good] / ref.flux[m.ref][good])) if dist.size else float("nan"),
        "detections": det, "projection": ref, "matches": m, "good": good,
    }
