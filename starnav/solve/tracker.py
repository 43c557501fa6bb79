"""A lost-in-space star tracker: attitude of one photograph from its star pattern.  Pure numpy.

Method (after tetra3, Brown & Stubis 2017, with its edge-ratio quads):

1. **Database.**  For a field-of-view bucket ``F_b`` (buckets 10 * 1.2^k deg; the
   one nearest the given FOV is used), fields of diameter ``F_b`` are centred on
   a Fibonacci lattice ``FIELD_OVERSAMPLING`` times denser than one per field
   area; the ``FIELD_STARS`` brightest catalogue stars of each field give their
   first ``FIELD_PATTERNS`` quads in breadth-first order of brightness (tetra3's
   lattice fields).  A quad is keyed by its five smaller edges divided by the
   largest (sorted: a similarity invariant, so also mirror invariant), quantised
   into bins of ``2 * RATIO_TOL``.  The database is built at first use (a second
   or two) and cached as an ``.npz`` under ``$XDG_CACHE_HOME/starnav`` (default
   ``~/.cache/starnav``), keyed by a hash of the catalogue and the parameters.
2. **Hypotheses.**  The image's ``PATTERN_STARS`` brightest stars are turned into
   rays with the nominal focal length; their quads, in breadth-first order of
   brightness, are looked up in all neighbouring bins; a hit must agree
   in every ratio within ``RATIO_TOL`` and in scale with the FOV's ±5% (+4%).  The
   star correspondence is the permutation of the four that best matches all
   six edges; the attitude comes from Wahba's problem (SVD).  An optimal
   orthogonal map with determinant -1 is a *reflection*: it is never accepted
   (a mirrored image matches the sky only that way, and is reported as such).
3. **Verification.**  The catalogue is projected with the hypothesis; detections
   within a radius growing from the centre (room for unmodelled distortion)
   count as matches, and the chance of as many matches at random (Poisson, from
   the detection density) must be below ``FALSE_ALARM`` per hypothesis tried.
4. **Refinement.**  Gauss-Newton on all matched stars for the rotation, the focal
   length and (optionally) the radial distortion ``k1`` of
   ``x_d = x (1 + k1 r^2)`` in normalised coordinates, with the match radius
   shrinking to a few times the residual.

Conventions: pixel ``(c, r)`` covers ``[c, c+1) x [r, r+1)``; the FOV is horizontal,
``f = (W/2) / tan(F/2)``.  The camera frame is right-handed (OpenCV's): x = image
right (+column), y = image down (+row), z = forward; in :mod:`starnav.geometry.frames`
words right = x, up = -y, ``right x up = -forward`` (a proper camera).
``rotation`` maps camera vectors to ICRS (its columns are the camera axes in
ICRS, det +1); roll is tetra3's, the angle of celestial north counter-clockwise
from image up.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import itertools
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from starnav.geometry.frames import radec_to_equatorial

DB_VERSION = 1
FOV_MIN, FOV_MAX = 10.0, 70.0
FOV_ERROR = 0.05
"""The given field of view is trusted to this fraction."""
BUCKET_BASE, BUCKET_STEP = 10.0, 1.2
FIELD_OVERSAMPLING = 12
"""Database fields per FOV-sized area of sky."""
FIELD_STARS = 10
"""Brightest stars of a field that form its patterns."""
FIELD_PATTERNS = 60
"""Quads per field, the first in breadth-first order."""
MIN_PAIR = 0.01
"""Stars closer than this fraction of the FOV (a likely blend) are not pattern stars."""
RATIO_TOL = 0.02
"""Largest difference of an edge ratio between the image and the catalogue."""
SCALE_TOL = 0.04
"""Scale difference allowed beyond the FOV error (distortion, the tangent's nonlinearity)."""
PATTERN_STARS = 14
"""Image stars whose quads are looked up."""
MIN_STARS = 6
"""Fewer detections than this and the solver does not try."""
MIN_MATCHED = 8
FALSE_ALARM = 1e-9
"""Largest chance probability of a verified hypothesis, per hypothesis tested."""
MAX_HYPOTHESES = 3000
TIMEOUT_S = 5.0

_PAIRS = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
_PERMS = np.array(list(itertools.permutations(range(4))))


def cache_dir() -> Path:
    """Where databases are cached: ``$XDG_CACHE_HOME/starnav`` or ``~/.cache/starnav``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "starnav"


def fov_bucket(fov_deg: float) -> float:
    """The database bucket FOV (10 * 1.2^k deg) nearest in ratio to ``fov_deg``."""
    k = round(math.log(fov_deg / BUCKET_BASE) / math.log(BUCKET_STEP))
    return BUCKET_BASE * BUCKET_STEP ** max(k, 0)


def _angles(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angles (rad) between unit vectors, accurate for small angles."""
    return 2.0 * np.arcsin(np.clip(np.linalg.norm(u - v, axis=-1) / 2.0, 0.0, 1.0))


def _quad_features(vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge ratios (Q, 5) (sorted small edges over the largest) and largest edge (Q,) of quads (Q, 4, 3)."""
    edges = _angles(vec[:, _PAIRS[:, 0]], vec[:, _PAIRS[:, 1]])
    edges.sort(axis=1)
    largest = edges[:, 5]
    return edges[:, :5] / largest[:, None], largest


def _bin_keys(bins: np.ndarray, nbins: int) -> np.ndarray:
    """Integer keys of (..., 5) bin indices."""
    key = np.zeros(bins.shape[:-1], dtype=np.int64)
    for i in range(bins.shape[-1]):
        key = key * nbins + bins[..., i]
    return key


def _greedy_separated(unit: np.ndarray, min_angle: float) -> np.ndarray:
    """Indices of rows of ``unit`` (already in priority order) kept brightest-first at least ``min_angle`` apart."""
    cos_sep = math.cos(min_angle)
    kept = np.empty((unit.shape[0], 3))
    idx = []
    n = 0
    for i in range(unit.shape[0]):
        if n == 0 or float(np.max(kept[:n] @ unit[i])) < cos_sep:
            kept[n] = unit[i]
            n += 1
            idx.append(i)
    return np.array(idx, dtype=np.int64)


def catalogue_hash(ra_rad: np.ndarray, dec_rad: np.ndarray, mag: np.ndarray) -> str:
    """A short hash of a catalogue's positions and magnitudes (the database cache key)."""
    h = hashlib.sha1()
    for a in (ra_rad, dec_rad, mag):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


@dataclass
class PatternDatabase:
    """Quads of catalogue pattern stars for one FOV bucket, and the catalogue for verification."""

    fov_deg: float
    unit: np.ndarray
    """(N, 3) ICRS unit vectors of all catalogue stars, brightest first."""
    mag: np.ndarray
    quads: np.ndarray
    """(P, 4) int32 indices into ``unit``."""
    ratios: np.ndarray
    largest: np.ndarray
    keys: np.ndarray
    """Sorted bin keys; ``quads``, ``ratios`` and ``largest`` are in the same order."""
    nbins: int
    source: str = "built"

    @property
    def separation(self) -> float:
        """Smallest separation of pattern stars (rad)."""
        return math.radians(MIN_PAIR * self.fov_deg)

    @property
    def span(self) -> float:
        """Longest quad edge in the database (rad): a field's diameter."""
        return math.radians(self.fov_deg)


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (a Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def build_database(unit: np.ndarray, mag: np.ndarray, fov_deg: float) -> PatternDatabase:
    """Build the quad database of a FOV bucket from catalogue unit vectors sorted brightest first.

    Fields of diameter ``fov_deg`` are centred on a lattice ``FIELD_OVERSAMPLING``
    times denser than one field per FOV area; in each, the ``FIELD_STARS``
    brightest stars (no two closer than ``MIN_PAIR`` of the FOV, which would blend
    in an image) give their first ``FIELD_PATTERNS`` quads in breadth-first
    order of brightness, the order in which :func:`solve` tries an image's quads.
    """
    fov = math.radians(fov_deg)
    keep = _greedy_separated(unit, MIN_PAIR * fov)
    cand = unit[keep]
    n_fields = int(math.ceil(FIELD_OVERSAMPLING * 4 * math.pi / fov ** 2))
    centres = fibonacci_sphere(n_fields)
    cos_r = math.cos(fov / 2.0)
    bf = _breadth_first_quads(FIELD_STARS)
    out = []
    for a in range(0, n_fields, 256):
        inside = (centres[a:a + 256] @ cand.T) > cos_r
        rank = np.cumsum(inside, axis=1)
        rows, cols = np.nonzero(inside & (rank <= FIELD_STARS))
        count = np.bincount(rows, minlength=inside.shape[0])
        table = np.full((inside.shape[0], FIELD_STARS), -1, dtype=np.int64)
        table[rows, rank[rows, cols] - 1] = cols
        for k in range(4, FIELD_STARS + 1):
            fields = np.flatnonzero(count == k)
            if fields.size == 0:
                continue
            ncomb = min(math.comb(k, 4), FIELD_PATTERNS)
            combos = bf[:ncomb]
            out.append(table[fields][:, combos].reshape(-1, 4))
    quads = np.concatenate(out) if out else np.zeros((0, 4), dtype=np.int64)
    quads = np.unique(np.sort(keep[quads], axis=1), axis=0) if len(quads) else quads
    ratios, largest = _quad_features(unit[quads]) if len(quads) else (np.zeros((0, 5)), np.zeros(0))
    nbins = int(math.ceil(1.0 / (2 * RATIO_TOL))) + 1
    keys = _bin_keys(np.floor(ratios / (2 * RATIO_TOL)).astype(np.int64), nbins)
    order = np.argsort(keys, kind="stable")
    return PatternDatabase(fov_deg=fov_deg, unit=unit, mag=mag, quads=quads[order].astype(np.int32),
                           ratios=ratios[order].astype(np.float32), largest=largest[order].astype(np.float32),
                           keys=keys[order], nbins=nbins)


_MEMORY: dict[str, PatternDatabase] = {}


def _note(line: str) -> None:
    """One line on stderr: the pattern cache's troubles are notes, never errors (the database lives in memory)."""
    import sys

    print(f"starnav: note: {line}", file=sys.stderr)


def _write_cache(path: Path, db: PatternDatabase) -> None:
    """Write ``db``'s patterns to ``path`` atomically; a failure (full disk, read-only cache) is a note, no file left."""
    from starnav.errors import DatasetError
    from starnav.io.atomic import atomic_file

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()  # in memory first: np.savez's own ZipFile on a full disk fails again in its __del__ (a traceback)
        np.savez(buf, quads=db.quads, ratios=db.ratios, largest=db.largest, keys=db.keys, nbins=np.int64(db.nbins))
        with atomic_file(path) as tmp:
            tmp.write_bytes(buf.getbuffer())
    except DatasetError as exc:  # names the file: "PATH: cannot write it: No space left on device"
        _note(f"{exc} (the pattern cache); solving without it")
    except OSError as exc:
        _note(f"{path}: pattern cache not written ({exc.strerror or exc}); solving without it")


def load_database(stars, fov_deg: float, use_cache: bool = True) -> PatternDatabase:
    """The database for the bucket of ``fov_deg`` from a StarTable: memory, disk cache, or built now."""
    order = np.argsort(np.asarray(stars.mag), kind="stable")
    ra, dec, mag = (np.asarray(a, dtype=np.float64)[order] for a in (stars.ra_rad, stars.dec_rad, stars.mag))
    bucket = fov_bucket(fov_deg)
    params = (f"v{DB_VERSION}-b{bucket:.4f}-o{FIELD_OVERSAMPLING}-k{FIELD_STARS}-p{FIELD_PATTERNS}"
              f"-s{MIN_PAIR}-t{RATIO_TOL}")
    key = f"{catalogue_hash(ra, dec, mag)}-{hashlib.sha1(params.encode()).hexdigest()[:10]}"
    if key in _MEMORY:
        return _MEMORY[key]
    unit = radec_to_equatorial(ra, dec)
    path = cache_dir() / f"tracker-{key}.npz"
    db = None
    if use_cache and path.is_file():
        try:
            with np.load(path) as z:
                db = PatternDatabase(fov_deg=bucket, unit=unit, mag=mag, quads=z["quads"], ratios=z["ratios"],
                                     largest=z["largest"], keys=z["keys"], nbins=int(z["nbins"]), source=str(path))
        except Exception as exc:  # noqa: BLE001 - a cut, empty or foreign file (EOFError, BadZipFile, KeyError, ...)
            _note(f"{path}: unreadable pattern cache ({type(exc).__name__}: {exc or 'empty'}); rebuilding it")
            db = None
    if db is None:
        db = build_database(unit, mag, bucket)
        if use_cache:
            _write_cache(path, db)
    _MEMORY[key] = db
    return db


def at_positions(db: PatternDatabase, stars) -> PatternDatabase:
    """The same patterns, verified and fitted against ``stars``' positions (e.g. the table moved to a frame's epoch).

    ``stars`` must hold the rows and magnitudes of the table ``db`` was built
    from (``catalogs.at_epoch`` keeps both), only the positions differ.  The
    pattern keys stay those of J2000.0: proper motions change a quad's edge
    ratios by well under the ratio tolerance, while the fitted attitude uses
    the moved positions.  ``ValueError`` if the magnitudes do not match.
    """
    order = np.argsort(np.asarray(stars.mag), kind="stable")
    mag = np.asarray(stars.mag, dtype=np.float64)[order]
    if mag.shape != db.mag.shape or not np.array_equal(mag, db.mag):
        raise ValueError("at_positions: the stars are not the rows the database was built from")
    unit = radec_to_equatorial(np.asarray(stars.ra_rad, dtype=np.float64)[order],
                               np.asarray(stars.dec_rad, dtype=np.float64)[order])
    return dataclasses.replace(db, unit=unit, source=f"{db.source} (positions moved)")


@dataclass
class Solution:
    """The result of one solve; on failure only ``status`` (and the counts) are meaningful."""

    status: str
    ra_deg: float = float("nan")
    dec_deg: float = float("nan")
    roll_deg: float = float("nan")
    fov_deg: float = float("nan")
    k1: float = 0.0
    matched: int = 0
    detected: int = 0
    rmse_arcsec: float = float("nan")
    rotation: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))
    false_alarm: float = float("nan")
    hypotheses: int = 0
    seconds: float = 0.0
    match_det: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    match_cat: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def solved(self) -> bool:
        return self.status == "solved"


def _breadth_first_quads(m: int) -> np.ndarray:
    """All 4-subsets of range(m), ordered by their faintest member, then the next, ..."""
    combos = np.array(list(itertools.combinations(range(m), 4)), dtype=np.int64).reshape(-1, 4)
    order = np.lexsort((combos[:, 0], combos[:, 1], combos[:, 2], combos[:, 3]))
    return combos[order]


_QUAD_CACHE: dict[int, np.ndarray] = {}


def _rays(col: np.ndarray, row: np.ndarray, width: int, height: int, f: float, k1: float = 0.0) -> np.ndarray:
    """Camera-frame unit rays (N, 3) of pixel positions (undistorting ``k1`` by fixed-point iteration)."""
    x = (np.asarray(col) - width / 2.0) / f
    y = (np.asarray(row) - height / 2.0) / f
    if k1:
        xu, yu = x.copy(), y.copy()
        for _ in range(5):
            s = 1.0 + k1 * (xu * xu + yu * yu)
            xu, yu = x / s, y / s
        x, y = xu, yu
    v = np.stack([x, y, np.ones_like(x)], axis=1)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _project(unit: np.ndarray, rot: np.ndarray, width: int, height: int, f: float, k1: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cam = unit @ rot
    front = cam[:, 2] > 1e-6
    z = np.where(front, cam[:, 2], 1.0)
    x, y = cam[:, 0] / z, cam[:, 1] / z
    s = 1.0 + k1 * (x * x + y * y)
    return width / 2.0 + f * x * s, height / 2.0 + f * y * s, front


def _wahba(cat: np.ndarray, cam: np.ndarray) -> tuple[np.ndarray, float]:
    """Optimal orthogonal matrix M with cat ~ M cam, and its determinant's sign (+1 rotation, -1 reflection)."""
    b = cat.T @ cam
    u, _, vt = np.linalg.svd(b)
    d = float(np.sign(np.linalg.det(u @ vt))) or 1.0
    return u @ vt, d


def _poisson_tail(k: int, lam: float) -> float:
    """P(X >= k) for X ~ Poisson(lam)."""
    if k <= 0:
        return 1.0
    if lam <= 0:
        return 0.0
    terms = [math.exp(-lam + i * math.log(lam) - math.lgamma(i + 1)) for i in range(k, k + 60)]
    return min(1.0, sum(terms))


def _match(dc: np.ndarray, dr: np.ndarray, pc: np.ndarray, pr: np.ndarray, radius: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest pairs (det index, projected index) closer than the projected star's ``radius``."""
    if dc.size == 0 or pc.size == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z
    d2 = (dc[:, None] - pc[None, :]) ** 2 + (dr[:, None] - pr[None, :]) ** 2
    bp = np.argmin(d2, axis=1)
    bd = np.argmin(d2, axis=0)
    det = np.flatnonzero((bd[bp] == np.arange(dc.size)) & (d2[np.arange(dc.size), bp] <= radius[bp] ** 2))
    return det, bp[det]


class _Problem:
    """One image's detections and the catalogue, with the projection and matching helpers."""

    def __init__(self, db: PatternDatabase, col: np.ndarray, row: np.ndarray, width: int, height: int,
                 weight: np.ndarray):
        self.db, self.col, self.row, self.w, self.h, self.weight = db, col, row, width, height, weight
        self.half_diag = 0.5 * math.hypot(width, height)

    def in_field(self, rot: np.ndarray, f: float, k1: float, margin: float = 2.0, limit: int | None = None):
        """Catalogue indices, cols and rows of stars projected inside the image (brightest first)."""
        fwd = rot[:, 2]
        cone = math.cos(min(math.atan(self.half_diag * 1.2 / f), math.radians(85)))
        near = np.flatnonzero(self.db.unit @ fwd > cone)
        c, r, front = _project(self.db.unit[near], rot, self.w, self.h, f, k1)
        ok = front & (c > -margin) & (c < self.w + margin) & (r > -margin) & (r < self.h + margin)
        idx = near[ok]
        c, r = c[ok], r[ok]
        if limit is not None:
            idx, c, r = idx[:limit], c[:limit], r[:limit]
        return idx, c, r

    def radius(self, c: np.ndarray, r: np.ndarray, base: float, slope: float, f: float,
               distortion: float = 0.0) -> np.ndarray:
        """Match radius (px) at image positions: ``base + (slope + distortion (r/f)^2) r``."""
        rr = np.hypot(c - self.w / 2.0, r - self.h / 2.0)
        return base + (slope + distortion * (rr / f) ** 2) * rr

    def verify(self, rot: np.ndarray, f: float, exclude: int = 4):
        """(matched count, chance probability, det idx, cat idx) of a hypothesis.

        The brightest detections, 1.5 times as many as the catalogue stars in the
        field (at least 15), are matched within :meth:`radius` (room for the
        hypothesis' own error and for |k1| <= 0.12 of unmodelled distortion); the
        chance count is Poisson with the sum over catalogue stars of the
        probability that some detection falls within their radius.
        """
        idx, pc, pr = self.in_field(rot, f, 0.0)
        n_det = min(self.col.size, max(15, int(1.5 * idx.size)))
        idx, pc, pr = idx[:max(20, int(1.5 * n_det))], pc[:max(20, int(1.5 * n_det))], pr[:max(20, int(1.5 * n_det))]
        dc, dr = self.col[:n_det], self.row[:n_det]
        rad = self.radius(pc, pr, 2.5, 0.006, f, 0.12)
        det, ref = _match(dc, dr, pc, pr, rad)
        p = np.minimum(1.0, dc.size * np.pi * rad ** 2 / (self.w * self.h))
        lam = float(p.sum())
        return det.size, _poisson_tail(det.size - exclude, lam), det, idx[ref]

    def refine(self, rot: np.ndarray, f: float, k1: float, det: np.ndarray, cat: np.ndarray,
               fit_k1: bool) -> tuple[np.ndarray, float, float, np.ndarray]:
        """Gauss-Newton on rotation (small-angle in the camera frame), log f and k1; returns residuals (px)."""
        u = self.db.unit[cat]
        mc, mr = self.col[det], self.row[det]
        wt = np.sqrt(self.weight[det])
        npar = 5 if fit_k1 else 4

        def residuals(ps: np.ndarray) -> np.ndarray:
            """Weighted residual vectors (P, 2N [+1]) for P parameter vectors at once."""
            rots = np.einsum("ij,pjk->pik", rot, _small_rotations(ps[:, :3]))
            cam = np.einsum("nj,pjk->pnk", u, rots)
            ff = f * np.exp(ps[:, 3])[:, None]
            kk = (k1 + (ps[:, 4] if fit_k1 else 0.0)) * np.ones(ps.shape[0])
            x, y = cam[..., 0] / cam[..., 2], cam[..., 1] / cam[..., 2]
            sc = 1.0 + kk[:, None] * (x * x + y * y)
            res = np.concatenate([(self.w / 2.0 + ff * x * sc - mc) * wt, (self.h / 2.0 + ff * y * sc - mr) * wt], axis=1)
            if fit_k1:
                res = np.concatenate([res, (kk / 0.1)[:, None]], axis=1)
            return res

        p = np.zeros(npar)
        steps = np.array([1e-6, 1e-6, 1e-6, 1e-6, 1e-5])[:npar]
        for _ in range(5):
            ps = np.vstack([p, p + np.diag(steps)])
            if not fit_k1:
                ps = np.hstack([ps, np.zeros((ps.shape[0], 1))])
            res = residuals(ps)
            jac = ((res[1:] - res[0]) / steps[:, None]).T
            dp, *_ = np.linalg.lstsq(jac, -res[0], rcond=None)
            p = p + dp
            if np.max(np.abs(dp[:4])) < 1e-8 and (not fit_k1 or abs(dp[4]) < 1e-6):
                break
        rot = rot @ _small_rotation(p[:3])
        u_, _, vt = np.linalg.svd(rot)
        rot = u_ @ vt
        f = f * math.exp(p[3])
        k1 = k1 + (p[4] if fit_k1 else 0.0)
        c, r, _ = _project(u, rot, self.w, self.h, f, k1)
        return rot, f, k1, np.hypot(c - mc, r - mr)


def _small_rotations(w: np.ndarray) -> np.ndarray:
    """Rodrigues rotation matrices (P, 3, 3) of rotation vectors (P, 3)."""
    th = np.linalg.norm(w, axis=1)
    k = np.zeros((w.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    safe = np.where(th > 1e-12, th, 1.0)
    a = np.where(th > 1e-12, np.sin(safe) / safe, 1.0)
    b = np.where(th > 1e-12, (1.0 - np.cos(safe)) / safe ** 2, 0.5)
    return np.eye(3)[None] + a[:, None, None] * k + b[:, None, None] * (k @ k)


def _small_rotation(w: np.ndarray) -> np.ndarray:
    """Rodrigues rotation matrix of a rotation vector."""
    th = float(np.linalg.norm(w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + math.sin(th) / th * k + (1.0 - math.cos(th)) / th ** 2 * (k @ k)


def attitude_angles(rot: np.ndarray) -> tuple[float, float, float]:
    """(RA, Dec, roll) in degrees of a camera-to-ICRS rotation; roll as tetra3 (north CCW from image up)."""
    fwd = rot[:, 2]
    ra = math.degrees(math.atan2(fwd[1], fwd[0])) % 360.0
    dec = math.degrees(math.asin(max(-1.0, min(1.0, fwd[2]))))
    a, d = math.radians(ra), math.radians(dec)
    north = np.array([-math.sin(d) * math.cos(a), -math.sin(d) * math.sin(a), math.cos(d)])
    if abs(dec) > 89.9999:  # at a pole "north" is undefined: take the direction of RA 0 + 180
        north = np.array([-math.copysign(1.0, dec), 0.0, 0.0])
    n_cam = rot.T @ north
    roll = math.degrees(math.atan2(-n_cam[0], -n_cam[1])) % 360.0  # north = (-sin, -cos) in (x, y)
    return ra, dec, roll


def _lookup(db: PatternDatabase, qratio: np.ndarray, qlarge: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(image quad, database pattern) pairs agreeing in every ratio and in scale, by quad then by ratio error."""
    if qratio.shape[0] == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z
    width_bin = 2 * RATIO_TOL
    lo = np.floor((qratio - RATIO_TOL) / width_bin).astype(np.int64)
    hi = np.floor((qratio + RATIO_TOL) / width_bin).astype(np.int64)
    bins = np.where(_CORNERS[None, :, :], hi[:, None, :], lo[:, None, :])
    keys = _bin_keys(np.clip(bins, 0, db.nbins - 1), db.nbins)  # (Q, 32): every neighbouring bin
    keys = np.where(np.all(_CORNERS[None] <= (hi > lo)[:, None, :], axis=2), keys, -1)  # drop duplicate corners
    qi, ci = np.nonzero(keys >= 0)
    kk = keys[qi, ci]
    start = np.searchsorted(db.keys, kk, side="left")
    stop = np.searchsorted(db.keys, kk, side="right")
    cnt = stop - start
    total = int(cnt.sum())
    qi = np.repeat(qi, cnt)
    pi = np.repeat(start, cnt) + (np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    err = np.max(np.abs(db.ratios[pi] - qratio[qi]), axis=1)
    scale = db.largest[pi] / qlarge[qi]
    good = (err < RATIO_TOL) & (np.abs(np.log(scale)) < math.log(1.0 + FOV_ERROR + SCALE_TOL))
    qi, pi, err = qi[good], pi[good], err[good]
    order = np.lexsort((err, qi))
    return qi[order], pi[order]


_CORNERS = np.array(list(itertools.product((0, 1), repeat=5)), dtype=bool)


def solve(col: np.ndarray, row: np.ndarray, width: int, height: int, fov_deg: float, stars=None,
          saturated: np.ndarray | None = None, distortion: bool = True, max_stars: int = 60,
          timeout_s: float = TIMEOUT_S, db: PatternDatabase | None = None) -> Solution:
    """Lost-in-space attitude from star centroids (brightest first) of a ``width x height`` image.

    ``fov_deg`` is the horizontal field of view, trusted to ±5%.  ``stars`` is a
    StarTable (default: the bundled Hipparcos table); ``db`` a ready database.
    Never raises on bad data: a failure is a :class:`Solution` whose ``status``
    says why.
    """
    t0 = time.perf_counter()
    col = np.asarray(col, dtype=np.float64)[:max_stars]
    row = np.asarray(row, dtype=np.float64)[:max_stars]
    n = col.size
    sat = np.zeros(n, dtype=bool) if saturated is None else np.asarray(saturated, dtype=bool)[:n]
    if n < MIN_STARS:
        return Solution(status=f"failed: {n} stars detected, {MIN_STARS} needed", detected=n,
                        seconds=time.perf_counter() - t0)
    if db is None:
        if stars is None:
            from catalogs import load_catalog

            stars = load_catalog()
        db = load_database(stars, fov_deg)
    f_nom = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    weight = np.where(sat, 0.2, 1.0)
    prob = _Problem(db, col, row, width, height, weight)

    # image pattern stars: brightest first, separated like the database's
    rays = _rays(col, row, width, height, f_nom)
    sel = _greedy_separated(rays, db.separation)[:PATTERN_STARS]
    m = sel.size
    if m < 4:
        return Solution(status=f"failed: {m} separated stars for a pattern, 4 needed", detected=n,
                        seconds=time.perf_counter() - t0)
    if m not in _QUAD_CACHE:
        _QUAD_CACHE[m] = _breadth_first_quads(m)
    quads = sel[_QUAD_CACHE[m]]
    qratio, qlarge = _quad_features(rays[quads])
    ok = qlarge <= db.span * (1.0 + FOV_ERROR + SCALE_TOL)
    quads, qratio, qlarge = quads[ok], qratio[ok], qlarge[ok]
    if quads.shape[0] == 0:
        return Solution(status="failed: the stars are too spread out for any catalogue pattern", detected=n,
                        seconds=time.perf_counter() - t0)
    tested = 0
    mirrored = 0
    n_det = n
    batches = [0, 15, 70, 210, 495, quads.shape[0]]  # breadth-first: C(6..12, 4) quads of the brightest stars

    def pairs():  # looked up lazily, batch by batch: most frames solve in the first
        for lo_q, hi_q in zip(batches[:-1], batches[1:]):
            if lo_q >= quads.shape[0]:
                return
            qi, pi = _lookup(db, qratio[lo_q:hi_q], qlarge[lo_q:hi_q])
            yield from zip(qi + lo_q, pi)

    for q, p in pairs():
        if tested >= MAX_HYPOTHESES or time.perf_counter() - t0 > timeout_s:
            break
        tested += 1
        img = rays[quads[q]]
        cat = db.unit[db.quads[p]]
        a_img = _angles(img[:, None], img[None, :])
        a_cat = _angles(cat[:, None], cat[None, :])
        s = a_cat.sum() / a_img.sum()
        cost = ((a_img[None] * s - a_cat[_PERMS[:, :, None], _PERMS[:, None, :]]) ** 2).sum(axis=(1, 2))
        perm = _PERMS[int(np.argmin(cost))]
        cat = cat[perm]
        # focal length from the pattern scale (small-angle), then rays again
        f = f_nom / s
        if abs(math.log(f / f_nom)) > math.log(1.0 + FOV_ERROR + SCALE_TOL):
            continue
        img = _rays(col[quads[q]], row[quads[q]], width, height, f)
        rot, sign = _wahba(cat, img)
        fit = float(np.max(_angles((rot @ img.T).T, cat)))
        if fit > 0.05 * a_cat.max():
            continue
        nm, pfa, det, ref = prob.verify(rot, f)
        if sign < 0:
            if nm >= MIN_MATCHED and pfa * tested < FALSE_ALARM:
                mirrored += 1
                if mirrored >= 2:
                    break
            continue
        if nm < MIN_MATCHED or pfa * tested >= FALSE_ALARM:
            continue
        # refinement with a shrinking match radius
        k1 = 0.0
        base, slope, dist = 2.5, 0.006, 0.12
        fit_k1 = False
        for it in range(3):
            fit_k1 = distortion and det.size >= 12 and it >= 1
            rot, f, k1, res = prob.refine(rot, f, k1, det, ref, fit_k1)
            rms = float(np.sqrt(np.mean(res ** 2)))
            base, slope, dist = float(np.clip(5.0 * rms, 1.5, base)), slope * 0.3, dist * (0.3 if fit_k1 else 1.0)
            idx, pc, pr = prob.in_field(rot, f, k1, limit=max(int(2 * n_det), 30))
            det, rr = _match(col[:n_det], row[:n_det], pc, pr, prob.radius(pc, pr, base, slope, f, dist))
            ref = idx[rr]
            if det.size < MIN_MATCHED:
                break
        if det.size < MIN_MATCHED:
            continue
        rot, f, k1, res = prob.refine(rot, f, k1, det, ref, fit_k1)
        keep = res < max(3.0 * float(np.sqrt(np.mean(res ** 2))), 1.0)
        det, ref, res = det[keep], ref[keep], res[keep]
        if det.size < MIN_MATCHED:
            continue
        rms_px = float(np.sqrt(np.mean(res ** 2)))
        if np.linalg.det(rot) < 0.999:
            continue
        idx, pc, pr = prob.in_field(rot, f, k1, limit=max(int(1.5 * n_det), 20))
        p_hit = np.minimum(1.0, n_det * np.pi * (max(3 * rms_px, 1.0)) ** 2 / (width * height))
        pfa_final = _poisson_tail(det.size - 4, float(p_hit * idx.size))
        if pfa_final * tested >= FALSE_ALARM:
            continue
        ra, dec, roll = attitude_angles(rot)
        fov = math.degrees(2 * math.atan(width / 2.0 / f))
        return Solution(status="solved", ra_deg=ra, dec_deg=dec, roll_deg=roll, fov_deg=fov, k1=k1,
                        matched=int(det.size), detected=n,
                        rmse_arcsec=rms_px * math.degrees(1.0 / f) * 3600.0, rotation=rot,
                        false_alarm=pfa_final, hypotheses=tested, seconds=time.perf_counter() - t0,
                        match_det=det, match_cat=ref)
    dt = time.perf_counter() - t0
    if mirrored:
        return Solution(status="failed: the image is mirrored (its stars match the sky only as a reflection, "
                        "det = -1)", detected=n, hypotheses=tested, seconds=dt)
    why = "timed out" if time.perf_counter() - t0 > timeout_s else "no catalogue pattern fits"
    return Solution(status=f"failed: {why} ({tested} hypotheses from {quads.shape[0]} image quads, "
                    f"{n} stars, FOV {fov_deg:g} deg ±{FOV_ERROR:.0%})", detected=n, hypotheses=tested,
                    seconds=dt)
