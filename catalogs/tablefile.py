"""The starnav star-table text format: write (build time) and fast read (load time).

Pure numpy + stdlib.  Layout::

    # starnav star table v1
    # key: value          (source, epoch, frame, mag_system, mag_limit, name, ...)
    hip,ra_deg,dec_deg,parallax_mas,distance_pc,distance_flagged,hp_mag,bv,r,g,b
    32349,101.287155258,-16.716115822,379.21,2.6371,0,-1.0876,0.009,0.871...,...

Every value has a fixed number of decimals, so writing is deterministic.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .errors import BV_RANGE, MAG_RANGE, CatalogError, fmt_range, record_error
from .table import StarTable

MAGIC = "# starnav star table v1"
COLUMNS = ("hip", "ra_deg", "dec_deg", "parallax_mas", "distance_pc", "distance_flagged",
           "hp_mag", "bv", "r", "g", "b")
HEADER = ",".join(COLUMNS)
_FORMATS = ("{:d}", "{:.9f}", "{:.9f}", "{:.2f}", "{:.4f}", "{:d}", "{:.4f}", "{:.3f}",
            "{:.6f}", "{:.6f}", "{:.6f}")


def format_table(table: StarTable, meta: dict[str, str]) -> str:
    """The table as deterministic text, with ``meta`` as ``# key: value`` comment lines."""
    lines = [MAGIC]
    for key, value in meta.items():
        if "\n" in f"{key}{value}" or ":" in key:
            raise ValueError(f"bad metadata entry {key!r}")
        lines.append(f"# {key}: {value}")
    lines.append(HEADER)
    fmt = ",".join(_FORMATS)
    ra_deg = np.degrees(table.ra_rad)
    dec_deg = np.degrees(table.dec_rad)
    for i in range(len(table)):
        row = (int(table.ident[i]), ra_deg[i], dec_deg[i], table.parallax_mas[i],
               table.distance_pc[i], int(bool(table.distance_flagged[i])), table.mag[i],
               table.bv[i], *table.rgb[i])
        lines.append(fmt.format(*(v if isinstance(v, int) else float(v) for v in row)))
    return "\n".join(lines) + "\n"


def is_table_text(head: bytes) -> bool:
    """Whether the first bytes of a file look like a starnav star table."""
    return head.startswith(MAGIC.encode("ascii"))


_NOT_TABLE_CHARS = re.compile(r"[^0-9.,\-\n]")
"""Anything but digits, '.', ',', '-' and newlines in the data rows: the writer never emits it."""

_RANGES: dict[str, tuple[float, float, bool]] = {  # column: (lo, hi, hi exclusive)
    "hip": (1, 10_000_000, False), "ra_deg": (0, 360, True), "dec_deg": (-90, 90, False),
    "parallax_mas": (-1.0e4, 1.0e4, False), "distance_pc": (1.0e-6, 1.0e9, False),
    "distance_flagged": (0, 1, False), "hp_mag": (*MAG_RANGE, False), "bv": (*BV_RANGE, False),
    "r": (0, 1.0e3, False), "g": (0, 1.0e3, False), "b": (0, 1.0e3, False),
}
"""Accepted value range of every column (``hip`` and ``distance_flagged`` must also be integers)."""


_PLAIN_NUMBER = re.compile(r"-?(?:\d+\.?\d*|\.\d+)\Z")
"""One table field as the writer writes it: optional minus, digits, optional decimals."""


def _bad_row(p: Path, first_line: int, rows: list[str]) -> CatalogError:
    """The CatalogError for the first row with a field that is not a plain number."""
    for i, row in enumerate(rows):
        for name, value in zip(COLUMNS, row.split(",")):
            if not _PLAIN_NUMBER.match(value):
                what = "empty" if not value else f"not a number: {value!r}"
                return record_error(p, f"line {first_line + i}", name, what)
    return CatalogError(f"{p}: star table data do not parse as numbers")  # not reached


def read_table(path: str | Path) -> StarTable:
    """Read a starnav star table; ``meta`` holds its ``# key: value`` lines (plus ``path``).

    Every data row is checked: a row without exactly 11 fields, a field that is
    empty or not a plain number, a value out of its column's range (RA 0..<360,
    Dec -90..90, magnitude -2..16, ...), or a last row with no newline (a cut
    file) raises ``CatalogError`` ``"<file>: line N: field <column>: <problem>"``.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise CatalogError(f"{p}: cannot read star table ({exc.__class__.__name__})") from None
    if not text.startswith(MAGIC):
        raise CatalogError(f"{p}: not a starnav star table (first line is not {MAGIC!r})")
    if "\r" in text:
        text = text.replace("\r\n", "\n")
    lines = text.split("\n")
    unterminated = lines[-1] != ""
    if not unterminated:
        lines.pop()
    meta: dict[str, str] = {}
    k = 0
    while k < len(lines) and lines[k].startswith("#"):
        line = lines[k][1:].strip()
        if ":" in line:
            key, value = line.split(":", 1)
            meta[key.strip()] = value.strip()
        k += 1
    header = lines[k].strip() if k < len(lines) else ""
    if header != HEADER:
        raise CatalogError(f"{p}: line {k + 1}: star table header is {header!r}, expected {HEADER!r}")
    first = k + 2  # 1-based line number of the first data row
    rows = lines[k + 1:]
    ncol = len(COLUMNS)
    if unterminated and rows:
        cut = rows[-1]
        raise record_error(p, f"line {first + len(rows) - 1}", COLUMNS[min(cut.count(","), ncol - 1)],
                           "the last row has no newline: the file is cut short")
    bad = next((i for i, row in enumerate(rows) if row.count(",") != ncol - 1), None)
    if bad is not None:
        n = rows[bad].count(",") + 1 if rows[bad] else 0
        field = COLUMNS[min(n, ncol - 1)] if n < ncol else COLUMNS[-1]
        raise record_error(p, f"line {first + bad}", field, f"row has {n} fields, expected {ncol}")
    body = "\n".join(rows)
    if _NOT_TABLE_CHARS.search(body):
        raise _bad_row(p, first, rows)
    try:
        flat = np.array(body.replace("\n", ",").split(",") if rows else [], dtype=np.float64)
    except ValueError:
        raise _bad_row(p, first, rows) from None
    data = flat.reshape(-1, ncol)
    for j, name in enumerate(COLUMNS):
        col = data[:, j]
        lo, hi, open_hi = _RANGES[name]
        ok = np.isfinite(col) & (col >= lo) & ((col < hi) if open_hi else (col <= hi))
        if name in ("hip", "distance_flagged"):
            ok &= col == np.rint(col)
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            raise record_error(p, f"line {first + i}", name,
                               f"{rows[i].split(',')[j]} outside {fmt_range(lo, hi, open_hi)}"
                               + (" or not an integer" if name in ("hip", "distance_flagged") else ""))
    meta["path"] = str(p)
    return StarTable(
        ident=data[:, 0].astype(np.int64),
        ra_rad=np.radians(data[:, 1]),
        dec_rad=np.radians(data[:, 2]),
        parallax_mas=data[:, 3].copy(),
        distance_pc=data[:, 4].copy(),
        distance_flagged=data[:, 5] != 0,
        mag=data[:, 6].copy(),
        bv=data[:, 7].copy(),
        rgb=np.ascontiguousarray(data[:, 8:11]),
        name=meta.get("name", "unnamed"),
        mag_system=meta.get("mag_system", "V"),
        meta=meta,
    )
