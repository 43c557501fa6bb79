"""Readers for the Yale Bright Star Catalogue, 5th ed. (BSC5), into ``StarTable``.

Pure numpy + stdlib.  Units and columns come from each format's specification,
never from statistics of the data; every record is checked, and a record that is
cut short, non-numeric or out of range raises ``CatalogError`` naming the file,
the line (or binary record) and the field.  Three formats:

* ``read_bsc5_binary``: the WCSTools/TDC binary ``BSC5`` file (as used by
  StarrySky and tetra3; http://tdc-www.harvard.edu/catalogs/bsc5.header.html).
  28-byte header of seven int32 (STAR0, STAR1, STARN, STNUM, MPROP, NMAG,
  NBENT; STARN < 0 means J2000 coordinates), then ``|STARN|`` records of NBENT
  = 32 bytes: float32 number, float64 RA (rad), float64 Dec (rad), 2-char
  spectral type, int16 V*100, float32 pmRA, float32 pmDec (rad/yr).  Little
  endian; a big-endian (Sun byte order) file is recognised too.  The file size
  must be exactly 28 + ``|STARN|`` * 32 bytes.  The binary file has no B-V: it is
  estimated from the spectral class (see ``bv_from_spectral_type``), or
  ``DEFAULT_BV`` when the class is not one of O B A F G K M.
* ``read_bsc5_ascii``: the VizieR V/50 ``catalog`` file, 197-byte fixed-width
  records (byte columns in ``V50_FIELDS``, from the V/50 ReadMe).  The 14
  deleted (non-stellar) entries have blank coordinates and are dropped.
* ``read_xplanet_bsc``: xplanet's ``stars/BSC`` text file: per line
  ``Dec RA Mag ["Name" BSN HD SAO]``; ``#`` starts a comment line.  Dec is in
  decimal degrees and **RA in decimal hours**.  Sources: xplanet's README, option
  ``-starmap`` ("Declination is in decimal degrees and Right Ascension is in
  decimal hours.  For example, the entry for Sirius is -16.7161 6.7525 -1.46");
  its reader ``src/libmultiple/drawStars.cpp`` scans ``Dec RA Vmag``, multiplies
  both by ``deg_to_rad`` and passes them to ``RADecToXYZ`` in ``src/xpUtil.cpp``,
  which first does ``RA *= 15`` -- hours, end to end.  (The column order became
  Dec, RA, Mag in xplanet 1.0.2, ChangeLog; 1.0.0/1.0.1 files were
  ``Mag RA Dec`` and are refused by the magnitude range check.)  ``ra_unit="deg"``
  reads a file written in degrees instead; nothing is guessed.

Positions are J2000 coordinates at epoch J2000 already: no propagation.
Entries with RA = Dec = 0 (deleted entries in the binary and xplanet files) are
dropped.  No BSC format carries distances except V/50's parallax; elsewhere
``distance_flagged`` is true and ``distance_pc`` is ``FAR_DISTANCE_PC``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .colour import bv_to_linear_rgb
from .errors import BV_RANGE, MAG_RANGE, CatalogError, fmt_range, parse_number, record_error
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


def text_lines(data: bytes) -> list[str]:
    """The physical lines of a text file (latin-1, ``\\r`` stripped); ``lines[i]`` is line ``i + 1``.

    A file that ends with a newline yields no empty last element, so a last
    element exists for the final line exactly when it is unterminated only if
    ``data`` does not end with ``b"\\n"`` (see ``unterminated_last_line``).
    """
    text = data.decode("latin-1")
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return [ln[:-1] if ln.endswith("\r") else ln for ln in lines]


def unterminated_last_line(data: bytes, lines: list[str]) -> int | None:
    """1-based number of the last line if it holds data but no newline ends it (a cut file), else None."""
    if data.endswith(b"\n") or not lines or not lines[-1].strip():
        return None
    return len(lines)


# ---------------------------------------------------------------- BSC5 binary

_HEADER_NAMES = ("STAR0", "STAR1", "STARN", "STNUM", "MPROP", "NMAG", "NBENT")


def _plausible_header(hdr: tuple[int, ...]) -> bool:
    """Whether seven ints read as a BSC5 header have values a real header can have."""
    star0, star1, starn, stnum, mprop, nmag, nbent = hdr
    return (0 <= star0 <= 10_000_000 and 0 <= star1 <= 10_000_000 and 0 < abs(starn) <= 10_000_000
            and 0 <= stnum <= 4 and 0 <= mprop <= 2 and 1 <= abs(nmag) <= 10 and 8 <= nbent <= 1024)


def bsc5_binary_header(data: bytes) -> tuple[str, tuple[int, ...]] | None:
    """(byte-order char, header ints) if ``data`` starts with a plausible BSC5 binary header, else None.

    The file size is not part of recognition (a cut file is still recognised,
    so that ``read_bsc5_binary`` can say what is missing); when both byte orders
    give a plausible header, the one whose star count matches the size wins.
    """
    if len(data) < BSC5_HEADER_BYTES:
        return None
    found = []
    for endian in ("<", ">"):
        hdr = tuple(int(v) for v in np.frombuffer(data[:BSC5_HEADER_BYTES], dtype=endian + "i4"))
        if _plausible_header(hdr):
            found.append((endian, hdr))
    for endian, hdr in found:
        if len(data) == BSC5_HEADER_BYTES + abs(hdr[2]) * hdr[6]:
            return endian, hdr
    return found[0] if found else None


def read_bsc5_binary(path: str | Path) -> StarTable:
    """Read a binary ``BSC5`` file (J2000 coordinates required), checking the size and every record."""
    p = Path(path)
    data = _read_bytes(p)
    found = bsc5_binary_header(data)
    if found is None:
        raise CatalogError(f"{p}: not a BSC5 binary file (the 28-byte header is not seven plausible int32)")
    endian, (star0, star1, starn, stnum, mprop, nmag, nbent) = found
    if nbent != BSC5_RECORD_BYTES or abs(nmag) != 1:
        raise CatalogError(f"{p}: BSC5 binary with {nbent}-byte records and {nmag} magnitudes is not supported")
    n = abs(starn)
    expected = BSC5_HEADER_BYTES + n * nbent
    if len(data) < expected:
        k = (len(data) - BSC5_HEADER_BYTES) // nbent
        have = len(data) - BSC5_HEADER_BYTES - k * nbent
        tail = f"{have} of record {k + 1}'s {nbent} bytes present" if have else f"it ends after record {k}"
        raise CatalogError(f"{p}: record {k + 1} of {n}: cut short: header STARN says {n} records of {nbent} "
                           f"bytes ({expected} bytes in all), the file has {len(data)} bytes ({tail})")
    if len(data) > expected:
        raise CatalogError(f"{p}: header STARN says {n} records of {nbent} bytes ({expected} bytes in all) "
                           f"but the file has {len(data)} bytes ({len(data) - expected} extra)")
    if starn > 0:
        raise CatalogError(f"{p}: BSC5 binary has B1950 coordinates (STARN > 0); a J2000 file is needed")
    rec = np.frombuffer(data, dtype=_record_dtype(endian), count=n, offset=BSC5_HEADER_BYTES)
    ra, dec, mag = rec["ra"].astype(np.float64), rec["dec"].astype(np.float64), rec["mag"] / 100.0
    deleted = (ra == 0.0) & (dec == 0.0)
    checks = [
        ("RA", ra, ~(np.isfinite(ra) & (ra >= 0.0) & (ra <= 2 * np.pi + 1e-9)), "rad, outside 0..2pi"),
        ("Dec", dec, ~(np.isfinite(dec) & (np.abs(dec) <= np.pi / 2 + 1e-9)), "rad, outside -pi/2..pi/2"),
        ("Vmag", mag, ~deleted & ~((mag >= MAG_RANGE[0]) & (mag <= MAG_RANGE[1])),
         f"(V*100 / 100), outside {fmt_range(*MAG_RANGE)}"),
    ]
    if stnum != 0:
        xno = rec["xno"].astype(np.float64)
        checks.insert(0, ("XNO", xno, ~(np.isfinite(xno) & (xno > 0)), "is not a positive catalogue number"))
    bad = [(int(np.flatnonzero(mask)[0]), name, values, problem) for name, values, mask, problem in checks
           if mask.any()]
    if bad:
        i, name, values, problem = min(bad, key=lambda b: b[0])
        raise record_error(p, f"record {i + 1} (byte {BSC5_HEADER_BYTES + i * nbent})", name,
                           f"{values[i]!r} {problem}")
    ident = np.rint(rec["xno"]).astype(np.int64) if stnum != 0 else star1 + np.arange(len(rec))
    sp = [s.decode("latin-1") for s in rec["sp"]]
    bv = np.array([bv_from_spectral_type(s) for s in sp], dtype=np.float64)
    return _make_table(ident, ra, dec, mag, bv, np.full(len(rec), np.nan),
                       "bsc5", {"format": "bsc5-binary", "path": str(p),
                                "bv_source": "spectral class (approximate, dwarf colours)"})


# ---------------------------------------------------------------- VizieR V/50

V50_FIELDS: dict[str, tuple[int, int]] = {
    # name: (first byte, last byte), 1-based inclusive, from the V/50 ReadMe
    "HR": (1, 4), "RAh": (76, 77), "RAm": (78, 79), "RAs": (80, 83), "DE-": (84, 84),
    "DEd": (85, 86), "DEm": (87, 88), "DEs": (89, 90), "Vmag": (103, 107), "B-V": (110, 114),
    "SpType": (128, 147), "pmRA": (149, 154), "pmDE": (155, 160), "Parallax": (162, 166),
}
"""V/50 ``catalog`` byte columns read (and checked) here."""

V50_REQUIRED = ("HR", "RAh", "RAm", "RAs", "DE-", "DEd", "DEm", "DEs", "Vmag")
"""Fields a stellar (not deleted) V/50 record must have; the others may be blank."""

_V50_RANGES: dict[str, tuple[float, float, bool]] = {  # name: (lo, hi, hi exclusive)
    "RAh": (0, 24, True), "RAm": (0, 60, True), "RAs": (0, 60, True), "DEd": (0, 90, False),
    "DEm": (0, 60, True), "DEs": (0, 60, True), "Vmag": (*MAG_RANGE, False), "B-V": (*BV_RANGE, False),
    "pmRA": (-15, 15, False), "pmDE": (-15, 15, False), "Parallax": (-1, 1, False),
}


def _v50_field_at(col: int) -> str:
    """Name of the V/50 field holding 1-based byte ``col``, else of the first field after it (or the last)."""
    for field, (_a, b) in V50_FIELDS.items():
        if col <= b:
            return field
    return next(reversed(V50_FIELDS))


def _v50_number(p: Path, lineno: int, ln: str, name: str, required: bool) -> float:
    """One numeric V/50 field, checked: NaN when blank and optional; CatalogError otherwise."""
    a, b = V50_FIELDS[name]
    where = f"line {lineno}"
    if len(ln) < a:
        if required:
            raise record_error(p, where, name, f"record ends at byte {len(ln)}, before the field "
                                               f"(bytes {a}-{b}): cut short")
        return np.nan
    if len(ln) < b:  # numeric fields are right-justified: a line cannot end inside one
        raise record_error(p, where, name, f"record ends at byte {len(ln)}, inside the field "
                                           f"(bytes {a}-{b}): cut short")
    raw = ln[a - 1:b]
    if not raw.strip():
        if required:
            raise record_error(p, where, name, f"blank (bytes {a}-{b})")
        return np.nan
    value = parse_number(raw)
    if value is None:
        raise record_error(p, where, name, f"not a number: {raw.strip()!r} (bytes {a}-{b})")
    if name in _V50_RANGES:
        lo, hi, open_hi = _V50_RANGES[name]
        if not (lo <= value and (value < hi if open_hi else value <= hi)):
            raise record_error(p, where, name, f"{value:g} outside {fmt_range(lo, hi, open_hi)}")
    return value


def looks_like_v50(lines: list[str]) -> bool:
    """Whether the first data lines of a text file look like VizieR V/50 ``catalog`` records.

    Only the first 20 non-blank lines are looked at (the reader checks every
    record): the first and at least half of them at most 197 bytes with the
    HR number in bytes 1-4, and one long enough to reach Vmag (byte 107).
    """
    head = [ln for ln in lines if ln.strip()][:20]
    if not head:
        return False
    fits = [len(ln) <= V50_RECORD_BYTES and ln[:4].strip().isdigit() for ln in head]
    return fits[0] and 2 * sum(fits) >= len(head) and any(len(ln) >= 107 for ln in head)


def read_bsc5_ascii(path: str | Path) -> StarTable:
    """Read the VizieR V/50 ASCII ``catalog`` file (197-byte records, J2000 positions).

    Every record is checked against the ReadMe's byte columns: a record longer
    than 197 bytes, or one that ends before Vmag or inside a numeric field (cut
    short), a non-numeric field, RA hours >= 24, minutes or seconds >= 60,
    |Dec| > 90, V outside -2..16 or B-V outside -1..6 raises ``CatalogError``
    ``"<file>: line N: field <name>: <problem>"``.  A record whose coordinates
    (bytes 76-90) are all blank is one of the documented deleted entries and is
    dropped.  A last line without a newline is a cut file and an error too.
    """
    p = Path(path)
    data = _read_bytes(p)
    lines = text_lines(data)
    if not looks_like_v50(lines):
        raise CatalogError(f"{p}: not a BSC5 V/50 ASCII catalog (records are not 197-byte lines with HR in bytes 1-4)")
    cut = unterminated_last_line(data, lines)
    if cut is not None:
        field = _v50_field_at(len(lines[-1]))
        raise record_error(p, f"line {cut}", field, f"the last record ends at byte {len(lines[-1])} with no "
                                                    "newline: the file is cut short")
    ident, ra, dec, mag, bv, plx = [], [], [], [], [], []
    dropped = 0
    for lineno, ln in enumerate(lines, 1):
        if not ln.strip():
            continue
        if len(ln) > V50_RECORD_BYTES:
            raise record_error(p, f"line {lineno}", _v50_field_at(V50_RECORD_BYTES),
                               f"record is {len(ln)} bytes, longer than the {V50_RECORD_BYTES}-byte V/50 record")
        hr = ln[0:4].strip()
        if not hr.isdigit():
            raise record_error(p, f"line {lineno}", "HR", f"not a catalogue number: {hr!r} (bytes 1-4)")
        if not ln[75:90].strip():  # documented deleted entry: no coordinates
            dropped += 1
            continue
        v = {name: _v50_number(p, lineno, ln, name, name in V50_REQUIRED)
             for name in V50_FIELDS if name not in ("HR", "DE-", "SpType")}
        sign = ln[83]
        if sign not in "+-":
            raise record_error(p, f"line {lineno}", "DE-", f"declination sign is {sign!r}, not '+' or '-' (byte 84)")
        dec_deg = v["DEd"] + v["DEm"] / 60.0 + v["DEs"] / 3600.0
        if dec_deg > 90.0:
            raise record_error(p, f"line {lineno}", "DEd", f"declination {sign}{dec_deg:.6f} deg beyond +-90")
        ident.append(int(hr))
        ra.append(np.radians(15.0 * (v["RAh"] + v["RAm"] / 60.0 + v["RAs"] / 3600.0)))
        dec.append((-1.0 if sign == "-" else 1.0) * np.radians(dec_deg))
        mag.append(v["Vmag"])
        bv.append(v["B-V"])
        plx.append(v["Parallax"] * 1000.0)
    table = _make_table(ident, ra, dec, mag, bv, plx, "bsc5", {"format": "bsc5-v50", "path": str(p),
                                                               "bv_source": "catalogue B-V"})
    table.meta["dropped_entries"] = dropped + table.meta["dropped_entries"]
    return table


# ---------------------------------------------------------------- xplanet

XPLANET_FIELDS = ("Dec", "RA", "Mag", "Name", "BSN", "HD", "SAO")
"""Column names of an xplanet star map line, in order (the first three are required)."""

XPLANET_RA_UNITS = ("h", "deg")
"""Accepted ``ra_unit`` values: ``"h"`` (xplanet's documented unit, the default) or ``"deg"``."""


def _is_comment(ln: str) -> bool:
    """Blank or ``#`` comment line of an xplanet star map."""
    s = ln.strip()
    return not s or s.startswith("#")


def _xplanet_head_ok(ln: str) -> bool:
    """Whether a line starts with three numbers (the recognisable part of an xplanet record)."""
    tokens = ln.split('"', 1)[0].split()
    return len(tokens) >= 3 and all(parse_number(t) is not None for t in tokens[:3])


def looks_like_xplanet(lines: list[str]) -> bool:
    """Whether the first data lines look like an xplanet star map (``Dec RA Mag ...``).

    The first and at least half of the first 20 non-comment lines must start
    with three numbers; ``read_xplanet_bsc`` checks every record.
    """
    head = [ln for ln in lines if not _is_comment(ln)][:20]
    fits = [_xplanet_head_ok(ln) for ln in head]
    return bool(head) and fits[0] and 2 * sum(fits) >= len(head)


def _xplanet_record(p: Path, lineno: int, ln: str, ra_unit: str) -> tuple[float, float, float, int | None]:
    """(dec deg, ra deg, mag, BSN or None) of one xplanet line, or CatalogError naming the field."""
    where = f"line {lineno}"
    head, quote, tail = ln.partition('"')
    tokens = head.split()
    for k in range(3):
        if k >= len(tokens):
            raise record_error(p, where, XPLANET_FIELDS[k], f"missing: the record has {len(tokens)} of the "
                                                             "3 required fields Dec RA Mag")
    dec, ra, mag = (parse_number(t) for t in tokens[:3])
    for k, value in enumerate((dec, ra, mag)):
        if value is None:
            raise record_error(p, where, XPLANET_FIELDS[k], f"not a number: {tokens[k]!r}")
    if not -90.0 <= dec <= 90.0:
        raise record_error(p, where, "Dec", f"{dec:g} deg outside -90..90")
    ra_max = 24.0 if ra_unit == "h" else 360.0
    if not 0.0 <= ra < ra_max:
        hint = " (RA is read in hours, xplanet's unit; pass ra_unit='deg' for a file in degrees)" \
            if ra_unit == "h" else ""
        raise record_error(p, where, "RA", f"{ra:g} {ra_unit} outside {fmt_range(0, ra_max, True)}{hint}")
    if not MAG_RANGE[0] <= mag <= MAG_RANGE[1]:
        raise record_error(p, where, "Mag", f"{mag:g} outside {fmt_range(*MAG_RANGE)} (columns must be "
                                            "xplanet's Dec RA Mag order)")
    rest = tokens[3:]
    if quote:
        name, close, after = tail.partition('"')
        if not close:
            raise record_error(p, where, "Name", "quoted name has no closing '\"': the record is cut short")
        rest = rest + after.split()
    bsn = int(rest[0]) if rest and rest[0].isdigit() else None
    return dec, ra * 15.0 if ra_unit == "h" else ra, mag, bsn


def read_xplanet_bsc(path: str | Path, ra_unit: str | None = "h") -> StarTable:
    """Read xplanet's ``stars/BSC`` text: ``Dec RA Mag ["Name" BSN HD SAO]`` per line.

    Dec is decimal degrees, RA decimal hours (xplanet's documented units; see
    the module docstring for the sources).  ``ra_unit="deg"`` reads RA in
    degrees instead; the unit is never guessed from the data.  Every data line
    is checked: fewer than three fields, a non-numeric field, |Dec| > 90, RA
    outside 0..<24 h (0..<360 deg), Mag outside -2..16, an unclosed quoted name,
    or a last line with no newline (a cut file) raises ``CatalogError``
    ``"<file>: line N: field <name>: <problem>"``.  The first integer after
    the name is taken as the BSC (HR) number; without one, the line number is used.
    """
    p = Path(path)
    if ra_unit is None:  # None: the spec's unit
        ra_unit = "h"
    if ra_unit not in XPLANET_RA_UNITS:
        raise ValueError(f"ra_unit must be 'h' or 'deg', not {ra_unit!r}")
    data = _read_bytes(p)
    lines = text_lines(data)
    if not looks_like_xplanet(lines):
        raise CatalogError(f"{p}: not an xplanet star map (lines are not 'Dec RA Mag \"Name\" ...')")
    cut = unterminated_last_line(data, lines)
    if cut is not None and not _is_comment(lines[-1]):
        last = lines[-1]
        in_name = last.count('"') == 1
        n_tok = len(last.split('"', 1)[0].split()) if in_name else len(last.replace('"', " ").split())
        field = "Name" if in_name else XPLANET_FIELDS[min(max(n_tok - 1, 0), len(XPLANET_FIELDS) - 1)]
        raise record_error(p, f"line {cut}", field, "the last record has no newline: the file is cut short")
    rows = [(_xplanet_record(p, lineno, ln, ra_unit), lineno) for lineno, ln in enumerate(lines, 1)
            if not _is_comment(ln)]
    dec_deg = np.array([r[0][0] for r in rows])
    ra_deg = np.array([r[0][1] for r in rows])
    mag = np.array([r[0][2] for r in rows])
    ident = [rec[3] if rec[3] is not None else lineno for rec, lineno in rows]
    n = len(rows)
    return _make_table(ident, np.radians(ra_deg), np.radians(dec_deg), mag, np.full(n, np.nan),
                       np.full(n, np.nan), "bsc5",
                       {"format": "xplanet-bsc", "path": str(p), "ra_unit": ra_unit,
                        "bv_source": f"none (DEFAULT_BV {DEFAULT_BV:g})"})
