"""Hipparcos 2 (van Leeuwen 2007, VizieR I/311) ``hip2.dat`` reader and epoch propagation.

Pure numpy + stdlib.  The file is fixed width (276 characters a line); the byte
columns used (1-based, inclusive) are HIP 1-6, RArad 16-28, DErad 30-42 (ICRS,
radians, epoch 1991.25), Plx 44-50 (mas), pmRA 52-59 (mas/yr, includes cos dec),
pmDE 61-68 (mas/yr), Hpmag 130-136 and B-V 153-158.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import CatalogError, parse_number, record_error

HIP2_EPOCH_JYEAR = 1991.25
"""Catalogue epoch of Hipparcos 2 positions (Julian year, TT)."""

J2000_JYEAR = 2000.0

MAS_TO_RAD = np.pi / (180.0 * 3600.0 * 1000.0)

_COLUMNS = {  # name: (first byte, last byte), 1-based inclusive
    "hip": (1, 6),
    "ra_rad": (16, 28),
    "dec_rad": (30, 42),
    "parallax_mas": (44, 50),
    "pmra_masyr": (52, 59),
    "pmdec_masyr": (61, 68),
    "hp_mag": (130, 136),
    "bv": (153, 158),
}


def _field(p: Path, lines: list[tuple[int, str]], name: str, missing: float) -> np.ndarray:
    """One fixed-width column as float64, blanks replaced by ``missing``; CatalogError names line and field."""
    first, last = _COLUMNS[name]
    out = np.empty(len(lines), dtype=np.float64)
    a, b = first - 1, last
    for i, (lineno, line) in enumerate(lines):
        s = line[a:b].strip()
        if not s:
            out[i] = missing
            continue
        value = parse_number(s)
        if value is None:
            raise record_error(p, f"line {lineno}", name, f"not a number: {s!r} (bytes {first}-{last})")
        out[i] = value
    return out


def read_hip2(path: str | Path) -> dict[str, np.ndarray]:
    """Raw columns of ``hip2.dat`` at epoch 1991.25 (no propagation, no magnitude cut).

    Returns a dict of float64 arrays keyed like ``_COLUMNS`` (``hip`` as int64);
    blank B-V is NaN.  Raises ``CatalogError`` for a missing or malformed file,
    naming the line and field of a short, non-numeric or blank required field,
    or of a last line with no newline (a cut file).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise CatalogError(f"{p}: cannot read Hipparcos 2 file ({exc.__class__.__name__}: {exc})") from None
    lines = [(k, ln) for k, ln in enumerate(text.splitlines(), 1) if ln.strip()]
    if not lines:
        raise CatalogError(f"{p}: not a Hipparcos 2 hip2.dat file (no data lines)")
    if not text.endswith("\n"):
        raise record_error(p, f"line {lines[-1][0]}", "record", "the last line has no newline: the file is cut short")
    short = next(((k, ln) for k, ln in lines if len(ln) < 158), None)
    if short is not None:
        raise record_error(p, f"line {short[0]}", "B-V", f"line is {len(short[1])} characters, shorter than "
                                                         "the 158 needed (bytes 153-158): cut short or not hip2.dat")
    cols = {name: _field(p, lines, name, np.nan) for name in _COLUMNS}
    for name in ("hip", "ra_rad", "dec_rad", "hp_mag"):
        blank = np.flatnonzero(~np.isfinite(cols[name]))
        if blank.size:
            raise record_error(p, f"line {lines[int(blank[0])][0]}", name, "blank")
    cols["hip"] = cols["hip"].astype(np.int64)
    for name in ("parallax_mas", "pmra_masyr", "pmdec_masyr"):
        cols[name] = np.nan_to_num(cols[name], nan=0.0)
    return cols


def propagate(
    ra_rad: np.ndarray,
    dec_rad: np.ndarray,
    pmra_masyr: np.ndarray,
    pmdec_masyr: np.ndarray,
    years: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Move positions by their proper motion over ``years`` (rigorous, pole-safe).

    The proper motion is a vector in the tangent plane, ``mu = pmra p + pmdec q``
    with ``p`` (east) and ``q`` (north) the local unit vectors; the new direction
    is ``(r + mu t) / |r + mu t|`` (linear space motion, zero radial velocity).
    ``pmra_masyr`` includes the cos(dec) factor.  Returns (ra in [0, 2 pi), dec).
    """
    ra = np.asarray(ra_rad, dtype=np.float64)
    dec = np.asarray(dec_rad, dtype=np.float64)
    sa, ca = np.sin(ra), np.cos(ra)
    sd, cd = np.sin(dec), np.cos(dec)
    r = np.stack([cd * ca, cd * sa, sd], axis=-1)
    p = np.stack([-sa, ca, np.zeros_like(ra)], axis=-1)
    q = np.stack([-sd * ca, -sd * sa, cd], axis=-1)
    mu_a = np.asarray(pmra_masyr, dtype=np.float64) * MAS_TO_RAD
    mu_d = np.asarray(pmdec_masyr, dtype=np.float64) * MAS_TO_RAD
    u = r + years * (mu_a[..., None] * p + mu_d[..., None] * q)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    ra_new = np.mod(np.arctan2(u[..., 1], u[..., 0]), 2.0 * np.pi)
    dec_new = np.arctan2(u[..., 2], np.hypot(u[..., 0], u[..., 1]))
    return ra_new, dec_new


def to_j2000(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """J2000.0-epoch (ra, dec) in radians for the raw columns from ``read_hip2``."""
    return propagate(cols["ra_rad"], cols["dec_rad"], cols["pmra_masyr"], cols["pmdec_masyr"],
                     J2000_JYEAR - HIP2_EPOCH_JYEAR)
