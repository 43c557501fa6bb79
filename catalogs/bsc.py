"""Readers for the Yale Bright Star Catalogue, 5th ed. (BSC5), into ``StarTable``.

Pure numpy + stdlib.  Three formats:

* ``read_bsc5_binary``: the WCSTools/TDC binary ``BSC5`` file (as used by
  StarrySky and tetra3).  28-byte header of seven int32 (STAR0, STAR1, STARN,
  STNUM, MPROP, NMAG, NBENT; STARN < 0 means J2000 coordinates), then 32-byte
  records: float32 number, float64 RA (rad), float64 Dec (rad), 2-char
  spectral type, int16 V*100, float32 pmRA, float32 pmDec (rad/yr).  Little
  endian; a big-endian (Sun byte order) file is recognised too.  The binary
  file has no B-V: it is estimated from the spectral class (see
  ``bv_from_spectral_type``), or ``DEFAULT_BV`` when the class is not one of
  O B A F G K M.
* ``read_bsc5_ascii``: the VizieR V/50 ``catalog`` file, 197-byte records.
* ``read_xplanet_bsc``: xplanet's ``stars/BSC`` text file: per line
  ``Dec RA Mag "Name" BSN HD SAO``.  xplanet's own reader (``drawStars.cpp``,
  xplanet 1.x) scans ``Dec RA Vmag`` and converts *both* from degrees, so RA is
  taken in degrees, unless the file is a sizeable catalogue (>= 100 stars) whose
  RAs all lie within 0-24, which means hours; ``ra_unit`` forces either.

Positions are J2000 coordinates at epoch J2000 already: no propagation.
Entries with RA = Dec = 0 (the 14 deleted non-stellar entries) or with blank
coordinates are dropped.  No BSC format carries distances except V/50's
parallax; elsewhere ``distance_flagged`` is true and ``distance_pc`` is
``FAR_DISTANCE_PC``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .colour import bv_to_linear_rgb
from .errors import CatalogError
from .table import DEFAULT_BV, FAR_DISTANCE_PC, StarTable

BSC5_HEADER_BYTES = 28
BSC5_RECORD_BYTES = 32
V50_RECORD_BYTES = 197

_SPECTRAL_ANCHORS = {"O": -0.33, "B": -0.30, "A": 0.00, "F": 0.30, "G": 0.58, "K": 0.81, "M": 1.40}
_SPECTRAL_NEXT = {"O": -0.30, "B": 0.00, "A": 0.30, "F": 0.58, "G": 0.81, "K": 1.40, "M": 1.80}


def _record_dtype(endian: str) -> np.dtype:
    """numpy dtype of one 32-byte BSC5 binary record."""
    return np.dtype([("xno", endian + "f4"), ("ra", endian + "f8"), ("dec", endian + "f8"),
                     ("sp", "S2"), ("mag", endian + "i2"), ("pmra", endian + "f4"),
                     ("pmdec", endian + "f4")])


def bv_from_spectral_type(sp: str) -> float:
    """Approximate B-V of a main-sequence star from a spectral type like ``"A1"`` or ``"K5"``.

    Linear between the dwarf colours at subclass 0 (O -0.33, B -0.30, A 0.00,
    F 0.30, G 0.58, K 0.81, M 1.40, "M10" 1.80); a missing subclass digit counts
    as 5.  Any other class letter (C, N, R, S, W, blank, ...) gives ``DEFAULT_BV``.
    """
    s = sp.strip().upper()
    if not s or s[0] not in _SPECTRAL_ANCHORS:
        return DEFAULT_BV
    sub = int(s[1]) if len(s) > 1 and s[1].isdigit() else 5
    lo, hi = _SPECTRAL_ANCHORS[s[0]], _SPECTRAL_NEXT[s[0]]
    return round(lo + (hi - lo) * sub / 10.0, 3)


def _make_table(ident: np.ndarray | list[int], ra: np.ndarray, dec: np.ndarray, mag: np.ndarray,
                bv: np.ndarray, parallax_mas: np.ndarray, name: str, meta: dict) -> StarTable:
    """Assemble a ``StarTable`` from BSC columns, dropping deleted (RA = Dec = 0) entries."""
    ident = np.asarray(ident, dtype=np.int64)
    ra = np.asarray(ra, dtype=np.float64)
    dec = np.asarray(dec, dtype=np.float64)
    mag = np.asarray(mag, dtype=np.float64)
    bv = np.asarray(bv, dtype=np.float64)
    plx = np.asarray(parallax_mas, dtype=np.float64)
    keep = ~((ra == 0.0) & (dec == 0.0)) & np.isfinite(ra) & np.isfinite(dec) & np.isfinite(mag)
    ident, ra, dec, mag, bv, plx = (a[keep] for a in (ident, ra, dec, mag, bv, plx))
    bv = np.where(np.isfinite(bv), bv, DEFAULT_BV)
    flagged = ~(plx > 0)
    plx = np.where(np.isfinite(plx), plx, 0.0)
    distance = np.where(flagged, FAR_DISTANCE_PC, 1000.0 / np.where(flagged, 1.0, plx))
    meta = {"epoch": "J2000.0", "frame": "J2000 equatorial (FK5)", "dropped_entries": int((~keep).sum()), **meta}
    return StarTable(ident=ident, ra_rad=np.mod(ra, 2 * np.pi), dec_rad=dec, parallax_mas=plx,
                     distance_pc=distance, distance_flagged=flagged, mag=mag, bv=bv,
                     rgb=bv_to_linear_rgb(bv).reshape(-1, 3), name=name, mag_system="V", meta=meta)


def _read_bytes(path: str | Path) -> bytes:
    """File contents, or ``CatalogError`` naming the file."""
    p = Path(path)
    try:
        return p.read_bytes()
    except OSError as exc:
        raise CatalogError(f"{p}: cannot read ({exc.__class__.__name__}: {exc.strerror or exc})") from None


def bsc5_binary_header(data: bytes) -> tuple[str, tuple[int, ...]] | None:
    """(byte-order char, header ints) if ``data`` looks like a BSC5 binary file, else None."""
    if len(data) < BSC5_HEADER_BYTES:
        return None
    for endian in ("<", ">"):
        hdr = tuple(int(v) for v in np.frombuffer(data[:BSC5_HEADER_BYTES], dtype=endian + "i4"))
        starn, nbent = hdr[2], hdr[6]
        if 0 < abs(starn) <= 10_000_000 and 0 < nbent <= 1024 and \
                len(data) == BSC5_HEADER_BYTES + abs(starn) * nbent:
            return endian, hdr
    return None


def read_bsc5_binary(path: str | Path) -> StarTable:
    """Read a binary ``BSC5`` file (J2000 coordinates required)."""
    p = Path(path)
    data = _read_bytes(p)
    found = bsc5_binary_header(data)
    if found is None:
        raise CatalogError(f"{p}: not a BSC5 binary file (header does not match the file size)")
    endian, (star0, star1, starn, stnum, mprop, nmag, nbent) = found
    if nbent != BSC5_RECORD_BYTES or abs(nmag) != 1:
        raise CatalogError(f"{p}: BSC5 binary with {nbent}-byte records and {nmag} magnitudes is not supported")
    if starn > 0:
        raise CatalogError(f"{p}: BSC5 binary has B1950 coordinates (STARN > 0); a J2000 file is needed")
    rec = np.frombuffer(data, dtype=_record_dtype(endian), count=-starn, offset=BSC5_HEADER_BYTES)
    ident = np.rint(rec["xno"]).astype(np.int64) if stnum != 0 else star1 + np.arange(len(rec))
    sp = [s.decode("latin-1") for s in rec["sp"]]
    bv = np.array([bv_from_spectral_type(s) for s in sp], dtype=np.float64)
    return _make_table(ident, rec["ra"], rec["dec"], rec["mag"] / 100.0, bv, np.full(len(rec), np.nan),
                       "bsc5", {"format": "bsc5-binary", "path": str(p),
                                "bv_source": "spectral class (approximate, dwarf colours)"})


def _num(s: str) -> float:
    """Float of a fixed-width field, NaN when blank."""
    s = s.strip()
    return float(s) if s else np.nan


def looks_like_v50(lines: list[str]) -> bool:
    """Whether text lines look like VizieR V/50 ``catalog`` records."""
    if not lines or any(len(ln) > V50_RECORD_BYTES for ln in lines):
        return False
    long = sum(len(ln) >= 107 for ln in lines)
    return long * 2 >= len(lines) and all(ln[:4].strip().isdigit() for ln in lines)


def read_bsc5_ascii(path: str | Path) -> StarTable:
    """Read the VizieR V/50 ASCII ``catalog`` file (197-byte records, J2000 positions)."""
    p = Path(path)
    data = _read_bytes(p)
    lines = [ln.rstrip("\r") for ln in data.decode("latin-1").split("\n") if ln.strip()]
    if not looks_like_v50(lines):
        raise CatalogError(f"{p}: not a BSC5 V/50 ASCII catalog (records are not 197-byte lines with HR in bytes 1-4)")
    n = len(lines)
    ident = np.empty(n, np.int64)
    ra, dec, mag, bv, plx = (np.full(n, np.nan) for _ in range(5))
    try:
        for i, raw in enumerate(lines):
            ln = raw.ljust(V50_RECORD_BYTES)
            ident[i] = int(ln[0:4])
            rah, ram, ras = _num(ln[75:77]), _num(ln[77:79]), _num(ln[79:83])
            ded, dem, des = _num(ln[84:86]), _num(ln[86:88]), _num(ln[88:90])
            sign = -1.0 if ln[83] == "-" else 1.0
            ra[i] = np.radians(15.0 * (rah + ram / 60.0 + ras / 3600.0))
            dec[i] = sign * np.radians(ded + dem / 60.0 + des / 3600.0)
            mag[i] = _num(ln[102:107])
            bv[i] = _num(ln[109:114])
            plx[i] = _num(ln[161:166]) * 1000.0
    except ValueError as exc:
        raise CatalogError(f"{p}: bad V/50 record on data line {i + 1} ({exc})") from None
    if np.any(np.abs(dec[np.isfinite(dec)]) > np.pi / 2 + 1e-9):
        raise CatalogError(f"{p}: V/50 catalog has declinations beyond +-90 degrees")
    return _make_table(ident, ra, dec, mag, bv, plx, "bsc5", {"format": "bsc5-v50", "path": str(p),
                                                              "bv_source": "catalogue B-V"})


_XPLANET_LINE = re.compile(r'^\s*(\S+)\s+(\S+)\s+(\S+)\s*(?:"[^"]*")?\s*(.*)$')


def _xplanet_rows(lines: list[str]) -> list[tuple[float, float, float, str]] | None:
    """(dec, ra, mag, rest) of every data line, or None if a line does not fit the format."""
    rows = []
    for ln in lines:
        m = _XPLANET_LINE.match(ln)
        if m is None:
            return None
        try:
            rows.append((float(m.group(1)), float(m.group(2)), float(m.group(3)), m.group(4)))
        except ValueError:
            return None
    return rows


def _data_lines(text: str) -> list[str]:
    """Non-blank, non-comment lines."""
    return [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


def looks_like_xplanet(lines: list[str]) -> bool:
    """Whether text lines look like an xplanet star map (``Dec RA Mag ...``)."""
    return bool(lines) and _xplanet_rows(lines) is not None


XPLANET_HOURS_MIN_STARS = 100
"""An xplanet file with at least this many stars and every RA <= 24 is read as hours."""


def read_xplanet_bsc(path: str | Path, ra_unit: str | None = None) -> StarTable:
    """Read xplanet's ``stars/BSC`` text: ``Dec RA Mag "Name" BSN HD SAO`` per line.

    ``ra_unit`` is ``"deg"`` (xplanet's own convention), ``"h"``, or None to
    guess: hours when the file has >= ``XPLANET_HOURS_MIN_STARS`` stars and no
    RA above 24, else degrees.  The first integer after the name is taken as
    the BSC (HR) number; without one, the line number is used.
    """
    p = Path(path)
    if ra_unit not in (None, "deg", "h"):
        raise ValueError(f"ra_unit must be 'deg', 'h' or None, not {ra_unit!r}")
    text = _read_bytes(p).decode("latin-1")
    rows = _xplanet_rows(_data_lines(text))
    if not rows:
        raise CatalogError(f"{p}: not an xplanet star map (lines are not 'Dec RA Mag \"Name\" ...')")
    dec_deg = np.array([r[0] for r in rows])
    ra_val = np.array([r[1] for r in rows])
    mag = np.array([r[2] for r in rows])
    if ra_unit is None:
        ra_unit = "h" if len(rows) >= XPLANET_HOURS_MIN_STARS and ra_val.max() <= 24.0 else "deg"
    ra_deg = ra_val * 15.0 if ra_unit == "h" else ra_val
    if np.any(np.abs(dec_deg) > 90.0) or np.any(ra_deg < 0.0) or np.any(ra_deg > 360.0):
        raise CatalogError(f"{p}: xplanet star map has RA/Dec out of range")
    ident = []
    for i, r in enumerate(rows):
        first = r[3].split()[:1]
        ident.append(int(first[0]) if first and first[0].isdigit() else i + 1)
    return _make_table(ident, np.radians(ra_deg), np.radians(dec_deg), mag, np.full(len(rows), np.nan),
                       np.full(len(rows), np.nan), "bsc5",
                       {"format": "xplanet-bsc", "path": str(p), "ra_unit": ra_unit,
                        "bv_source": f"none (DEFAULT_BV {DEFAULT_BV:g})"})
