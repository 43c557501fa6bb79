"""The starnav star-table text format: write (build time) and fast read (load time).

Pure numpy + stdlib.  Layout::

    # starnav star table v1
    # key: value          (source, epoch, frame, mag_system, mag_limit, name, ...)
    hip,ra_deg,dec_deg,parallax_mas,distance_pc,distance_flagged,hp_mag,bv,r,g,b
    32349,101.287155258,-16.716115822,379.21,2.6371,0,-1.0876,0.009,0.871...,...

Every value has a fixed number of decimals, so writing is deterministic.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import CatalogError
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


def read_table(path: str | Path) -> StarTable:
    """Read a starnav star table; ``meta`` holds its ``# key: value`` lines (plus ``path``)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise CatalogError(f"{p}: cannot read star table ({exc.__class__.__name__})") from None
    if not text.startswith(MAGIC):
        raise CatalogError(f"{p}: not a starnav star table (first line is not {MAGIC!r})")
    meta: dict[str, str] = {}
    pos = 0
    while text.startswith("#", pos):
        end = text.index("\n", pos) if "\n" in text[pos:] else len(text)
        line = text[pos + 1:end].strip()
        if ":" in line:
            key, value = line.split(":", 1)
            meta[key.strip()] = value.strip()
        pos = end + 1
    end = text.find("\n", pos)
    header = text[pos:end if end >= 0 else len(text)].strip()
    if header != HEADER:
        raise CatalogError(f"{p}: star table header is {header!r}, expected {HEADER!r}")
    rows = text[end + 1:].split() if end >= 0 else []
    ncol = len(COLUMNS)
    bad = next((i for i, row in enumerate(rows) if row.count(",") != ncol - 1), None)
    if bad is not None:
        raise CatalogError(f"{p}: star table data row {bad + 1} does not have {ncol} columns")
    try:
        flat = np.array(",".join(rows).split(",") if rows else [], dtype=np.float64)
    except ValueError as exc:
        raise CatalogError(f"{p}: star table has a non-numeric value ({exc})") from None
    data = flat.reshape(-1, ncol)
    if not np.all(np.isfinite(data)):
        raise CatalogError(f"{p}: star table has non-finite values")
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
