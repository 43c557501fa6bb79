"""``starnav solve-image IMAGE --fov DEG``: lost-in-space attitude of one photograph of the sky.

Reads PNG (8/16-bit, grey or colour) with :mod:`starnav.io.png`, TIFF (and other
formats Pillow knows, such as JPEG) with Pillow, FITS with ``astropy.io.fits``;
detects stars with :func:`starnav.solve.detect.detect_stars_robust`; solves with
:mod:`starnav.solve.tracker`.  Prints one line; ``--json`` writes the keys ``status``,
``ra_deg``, ``dec_deg``, ``roll_deg``, ``fov_deg``, ``matched``, ``rmse_arcsec``,
``rotation`` (3x3, camera to ICRS; camera x right, y down, z boresight),
``seconds`` (centroiding + solving) and also ``detected``, ``k1``, ``epoch``, ``image``.
``--epoch YEAR`` moves the catalogue's stars from J2000.0 to the frame's date by
their proper motions (``catalogs.at_epoch``) before verifying and fitting; the
boresight stays in ICRS axes.  :func:`solve_file` is the command's whole run; the
command line is :mod:`starnav.cli.solve_image` (exit status 0 solved, 1 the solve
failed, the status says why, 2 a usage error or an unreadable file, one line on stderr).

FITS arrays are taken in storage order with row 0 at the top, unless the header
says ``ROWORDER = 'BOTTOM-UP'``; a frame in the other convention is a mirrored image.
"""

from __future__ import annotations

import json
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from starnav.solve.detect import detect_stars_robust
from starnav.solve.robust import unusable_pixels
from starnav.solve.tracker import FOV_MAX, FOV_MIN, MIN_STARS, PatternDatabase, Solution, at_positions, load_database, solve

FIELD_STARS_WANTED = 40.0
"""Catalogue stars an average field should hold at the default depth: with fewer, the pattern match and its
verification run short of stars in sparse fields (an 11.4 x 8.6 degree field holds about 19 stars of the Hp 6.5
table on average, and as few as 7)."""

FIELD_ASPECT = 0.75
"""Height / width of the field assumed when the default depth is chosen (before the image is read): 4:3."""

SATURATED_FRACTION = 0.5
"""A frame with this fraction of its pixels at the top code is called saturated."""


class ImageError(ValueError):
    """An image file that cannot be read; the one-line message names the file."""


class UsageError(Exception):
    """A command-line mistake; one line."""


def _int_max(a: np.ndarray) -> float:
    """The top code: the dtype's largest integer, or the largest finite float32-range value of float data (>= 1e-30)."""
    if np.issubdtype(a.dtype, np.integer):
        return float(np.iinfo(a.dtype).max)
    finite = a[np.abs(a) <= np.finfo(np.float32).max]  # what the detector counts as pixels (NaN and inf not)
    return max(float(finite.max()), 1e-30) if finite.size else 1e-30


def _read_pillow(path: Path, kind: str) -> np.ndarray:
    try:
        from PIL import Image
    except ImportError:
        raise ImageError(f"{path}: reading {kind} needs Pillow (pip install Pillow)") from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Pillow warns about odd EXIF; the image is what counts
            im = Image.open(path)
            with im:
                arr = np.array(im.convert("RGB") if im.mode in ("P", "PA", "CMYK", "YCbCr", "LAB", "HSV") else im)
    except Exception as exc:  # Pillow raises many types for corrupt files
        raise ImageError(f"{path}: cannot read {kind} ({exc.__class__.__name__}: {exc})") from None
    if arr.dtype == bool:
        arr = arr.astype(np.uint8) * 255
    return arr


def _read_fits(path: Path) -> np.ndarray:
    try:
        from astropy.io import fits
    except ImportError:
        raise ImageError(f"{path}: reading FITS needs astropy (pip install astropy)") from None
    try:
        with fits.open(path, memmap=False) as hdul:
            for hdu in hdul:
                if hdu.data is not None and getattr(hdu.data, "ndim", 0) >= 2:
                    data = np.array(hdu.data)
                    bottom_up = str(hdu.header.get("ROWORDER", "")).strip().upper() == "BOTTOM-UP"
                    break
            else:
                raise ImageError(f"{path}: FITS file holds no image")
    except ImageError:
        raise
    except Exception as exc:
        raise ImageError(f"{path}: cannot read FITS ({exc.__class__.__name__}: {exc})") from None
    if data.ndim == 3:
        data = np.moveaxis(data, 0, -1) if data.shape[0] in (3, 4) else data[0]
    elif data.ndim > 3:
        raise ImageError(f"{path}: FITS image has {data.ndim} axes, expected 2 or 3")
    if bottom_up:
        data = data[::-1]
    if not np.issubdtype(data.dtype, np.integer):
        data = data.astype(np.float64)  # NaN and inf are read_image's to replace (nan_to_num made +inf 1.8e308)
    return np.ascontiguousarray(data)


def read_image(path: str | Path, notes: list[str] | None = None) -> tuple[np.ndarray, float]:
    """Pixels (H, W) or (H, W, C) of a PNG, TIFF or FITS file (else anything Pillow reads) and its top code.

    The top code is the file's largest possible value (255 for 8-bit, 65535 for
    16-bit data), or the largest value present for float data.  ``ImageError``
    with a one-line message naming the file for anything unreadable.  Non-finite
    float pixels (NaN, +-inf: a FITS frame's masked or overflowed pixels) are set to
    the median of the others (:func:`starnav.solve.robust.unusable_pixels`: beyond float32 too), with a line
    appended to ``notes``.
    """
    p = Path(path)
    try:
        with p.open("rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise ImageError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if not head:
        raise ImageError(f"{p}: empty file")
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        from starnav.io.png import PNGError, read_png

        try:
            arr = read_png(p)
        except PNGError as exc:
            raise ImageError(str(exc)) from None
    elif head[:4] in (b"II*\x00", b"MM\x00*"):
        arr = _read_pillow(p, "TIFF")
    elif head.startswith(b"SIMPLE  ="):
        arr = _read_fits(p)
    else:
        arr = _read_pillow(p, "image")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim not in (2, 3) or arr.shape[0] < 8 or arr.shape[1] < 8:
        raise ImageError(f"{p}: not an image of at least 8 x 8 pixels (shape {arr.shape})")
    bad = unusable_pixels(arr)  # the detector's own rule (it would set them to sky again, unannounced)
    count = int(np.count_nonzero(bad))
    if count == bad.size:
        raise ImageError(f"{p}: no finite pixel (every one is NaN, inf or beyond float32)")
    if count:
        arr = np.where(bad, np.median(arr[~bad]), arr)
        if notes is not None:
            notes.append(f"{p}: {count} non-finite pixel{'s' if count > 1 else ''} (NaN, inf or beyond float32) "
                         "set to the frame's median")
    return arr, _int_max(arr)


def saturated_fraction(pixels: np.ndarray, max_code: float) -> float:
    """Fraction of pixels (any channel) at the frame's top code, when that code is the file's top or near it."""
    a = np.asarray(pixels)
    top = a.max(axis=2) if a.ndim == 3 else a
    hi = float(top.max())
    if hi <= 0 or hi < 0.5 * max_code:
        return 0.0
    return float(np.count_nonzero(top >= hi)) / top.size


_EPOCH_DBS: dict[tuple[int, float], tuple[PatternDatabase, PatternDatabase]] = {}


def epoch_database(stars, fov_deg: float, epoch: float | None = None) -> PatternDatabase:
    """The database for ``fov_deg`` with its stars at the Julian ``epoch`` (None: the table's own, J2000.0).

    The patterns come from :func:`starnav.solve.tracker.load_database` (cached on
    disk); the positions are the table moved by :func:`catalogs.at_epoch`,
    kept in memory per database and epoch.  ``CatalogError`` when the table has
    no proper motions, ``ValueError`` for an epoch outside 1800..2200.
    """
    db = load_database(stars, fov_deg)
    if epoch is None:
        return db
    key = (id(db), float(epoch))
    hit = _EPOCH_DBS.get(key)
    if hit is None or hit[0] is not db:
        from catalogs import at_epoch

        hit = (db, at_positions(db, at_epoch(stars, float(epoch))))
        _EPOCH_DBS[key] = hit
    return hit[1]


def solve_pixels(pixels: np.ndarray, fov_deg: float, max_code: float | None = None, stars=None,
                 distortion: bool = True, max_stars: int = 60, psf_sigma: float = 1.2,
                 epoch: float | None = None) -> tuple[Solution, int]:
    """Detect and solve one frame; returns the :class:`Solution` (``seconds`` covers both) and the detection count.

    ``epoch`` (a Julian year, e.g. 2024.5) moves the catalogue stars to the
    frame's date by proper motion (see :func:`epoch_database`); None uses the
    table's J2000.0 positions.  Never raises on bad pixels: blank, saturated or
    starless frames give a failed status with the reason.
    """
    if stars is None:
        from catalogs import load_catalog

        stars = load_catalog()
    db = epoch_database(stars, fov_deg, epoch)  # outside the timing: built once, then cached
    arr = np.asarray(pixels)
    code = _int_max(arr) if max_code is None else float(max_code)
    t0 = time.perf_counter()
    frac = saturated_fraction(arr, code)
    if frac >= SATURATED_FRACTION:
        return Solution(status=f"failed: saturated frame ({frac:.0%} of pixels at the top code)",
                        seconds=time.perf_counter() - t0), 0
    det = detect_stars_robust(arr, psf_sigma=psf_sigma, max_code=code)
    h, w = arr.shape[:2]
    sol = solve(det.col, det.row, w, h, fov_deg, stars, det.saturated, distortion=distortion,
                max_stars=max_stars, db=db)
    sol.detected = len(det)
    if not sol.solved and len(det) < MIN_STARS:
        sol.status = f"failed: {len(det)} stars detected, {MIN_STARS} needed"
    sol.seconds = time.perf_counter() - t0
    return sol, len(det)


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def solution_dict(sol: Solution, image: str = "", epoch: float | None = None) -> dict:
    """The JSON record of a solve (NaN becomes null); ``epoch`` is the catalogue epoch used (None: J2000.0)."""
    rot = sol.rotation if sol.solved else None
    return {
        "status": sol.status,
        "ra_deg": _finite(sol.ra_deg), "dec_deg": _finite(sol.dec_deg), "roll_deg": _finite(sol.roll_deg),
        "fov_deg": _finite(sol.fov_deg), "matched": int(sol.matched), "rmse_arcsec": _finite(sol.rmse_arcsec),
        "rotation": None if rot is None else [[float(v) for v in r] for r in rot],
        "seconds": round(float(sol.seconds), 6),
        "detected": int(sol.detected), "k1": _finite(sol.k1) if sol.solved else None,
        "epoch": 2000.0 if epoch is None else float(epoch), "image": image,
    }


def format_line(sol: Solution) -> str:
    """One human line for a solve."""
    if not sol.solved:
        return f"{sol.status} ({sol.detected} stars detected, {sol.seconds:.3f} s)"
    return (f"solved: RA {sol.ra_deg:.5f} Dec {sol.dec_deg:+.5f} roll {sol.roll_deg:.4f} deg, "
            f"FOV {sol.fov_deg:.4f} deg, k1 {sol.k1:+.4f}, {sol.matched} of {sol.detected} stars matched, "
            f"rmse {sol.rmse_arcsec:.1f} arcsec, {sol.seconds:.3f} s")


def field_mag_limit(fov_deg: float) -> float:
    """The default catalogue depth of the bundled Hipparcos tables for a field ``fov_deg`` wide: Hp 6.5 where an
    average field (:data:`FIELD_ASPECT`) holds :data:`FIELD_STARS_WANTED` of its stars (fields wider than ~16.6
    degrees), else the deeper committed table's Hp 8, about what such a star camera sees and tetra3's default depth."""
    from catalogs import DEEP_MAG_LIMIT, DEFAULT_MAG_LIMIT, expected_star_count

    sky_deg2 = 4 * math.pi * (180 / math.pi) ** 2
    in_field = expected_star_count(DEFAULT_MAG_LIMIT) * fov_deg ** 2 * FIELD_ASPECT / sky_deg2
    return DEFAULT_MAG_LIMIT if in_field >= FIELD_STARS_WANTED else DEEP_MAG_LIMIT


def solve_file(image: str | Path, fov_deg: float, *, catalog: str | Path | None = None, mag_limit: float | None = None,
               json_path: str | Path | None = None, max_stars: int = 60, psf_sigma: float = 1.2,
               epoch: float | None = None, distortion: bool = True, log: Callable[[str], object] = print) -> Solution:
    """`starnav solve-image`: check the settings, read and solve ``image``, log its line, write ``json_path``.

    ``fov_deg`` is the horizontal field of view (:data:`~starnav.solve.tracker.FOV_MIN` to
    :data:`~starnav.solve.tracker.FOV_MAX`, known to 5%); ``catalog`` a star table (None: the
    bundled Hipparcos) cut at ``mag_limit`` (None: :func:`field_mag_limit` for the bundled tables, 6.5 for
    ``catalog``); ``epoch`` a Julian year (see :func:`solve_pixels`).
    Returns the :class:`Solution`, solved or failed.  A bad setting raises :class:`UsageError`,
    an unreadable image :class:`ImageError`, a bad catalogue ``CatalogError`` (or ``ValueError``
    for an epoch it cannot serve), each with a one-line message.
    """
    from catalogs import DEFAULT_MAG_LIMIT, load_catalog

    if not (math.isfinite(fov_deg) and FOV_MIN <= fov_deg <= FOV_MAX):
        raise UsageError(f"--fov must be between {FOV_MIN:g} and {FOV_MAX:g} degrees, got {fov_deg:g}")
    if max_stars < MIN_STARS:
        raise UsageError(f"--max-stars must be at least {MIN_STARS}, got {max_stars}")
    if not (math.isfinite(psf_sigma) and 0.3 <= psf_sigma <= 10):
        raise UsageError(f"--psf-sigma must be between 0.3 and 10 px, got {psf_sigma:g}")
    auto_deep = mag_limit is None and catalog is None and field_mag_limit(fov_deg) > DEFAULT_MAG_LIMIT
    if mag_limit is None:
        mag_limit = field_mag_limit(fov_deg) if catalog is None else DEFAULT_MAG_LIMIT
    if not math.isfinite(mag_limit):
        raise UsageError(f"--mag-limit must be a number, got {mag_limit}")
    if epoch is not None and not (math.isfinite(epoch) and 1800.0 <= epoch <= 2200.0):
        raise UsageError(f"--epoch must be a year between 1800 and 2200, got {epoch:g}")
    stars = load_catalog(catalog, mag_limit)
    if len(stars) < 50:
        raise UsageError(f"the catalogue has {len(stars)} stars at mag <= {mag_limit:g}; at least 50 needed")
    if epoch is not None:
        epoch_database(stars, fov_deg, epoch)  # a catalogue without proper motions fails before the image is read
    notes: list[str] = []
    pixels, code = read_image(image, notes)
    for note in notes:
        print(f"starnav: note: {note}", file=sys.stderr)
    sol, _ = solve_pixels(pixels, fov_deg, code, stars, distortion=distortion, max_stars=max_stars,
                          psf_sigma=psf_sigma, epoch=epoch)
    if auto_deep and not sol.solved and sol.detected >= MIN_STARS:
        # A camera that sees less deep than Hp 8 (a short exposure) can miss the deep table's verification:
        # the Hp 6.5 table's fewer, brighter stars are its field.
        shallow, _ = solve_pixels(pixels, fov_deg, code, load_catalog(None, DEFAULT_MAG_LIMIT), distortion=distortion,
                                  max_stars=max_stars, psf_sigma=psf_sigma, epoch=epoch)
        if shallow.solved:
            print(f"starnav: note: {image}: solved with the Hp 6.5 table ({sol.status} with the Hp 8 one)",
                  file=sys.stderr)
            shallow.seconds += sol.seconds
            sol = shallow
    log(format_line(sol))
    if json_path:
        try:
            Path(json_path).write_text(json.dumps(solution_dict(sol, str(image), epoch), indent=2) + "\n")
        except OSError as exc:
            raise UsageError(f"--json {json_path}: cannot write ({exc.strerror})") from None
    return sol
