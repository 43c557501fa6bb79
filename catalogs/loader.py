"""``load_catalog``: the committed Hipparcos table or any supported catalogue file.

Pure numpy + stdlib (Blender's bundled Python imports this).
"""

from __future__ import annotations

import math
from pathlib import Path

from . import bsc, tablefile
from .errors import CatalogError
from .table import StarTable

DEFAULT_MAG_LIMIT = 6.5
"""Default faintest magnitude kept."""

DEFAULT_TABLE = Path(__file__).resolve().parent / "data" / "hip2_hp6.5.csv"
"""The committed Hipparcos 2 table (Hp <= 6.5, epoch J2000.0)."""

FORMATS = ("starnav-table", "bsc5-binary", "bsc5-v50", "xplanet-bsc")


def detect_format(path: str | Path) -> str:
    """Which of ``FORMATS`` a file is in; ``CatalogError`` if none (or unreadable)."""
    p = Path(path)
    if not p.exists():
        raise CatalogError(f"{p}: catalogue file not found")
    if p.is_dir():
        raise CatalogError(f"{p}: is a directory, not a catalogue file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise CatalogError(f"{p}: cannot read ({exc.__class__.__name__}: {exc.strerror or exc})") from None
    if not data:
        raise CatalogError(f"{p}: catalogue file is empty")
    if tablefile.is_table_text(data[:64]):
        return "starnav-table"
    if bsc.bsc5_binary_header(data) is not None:
        return "bsc5-binary"
    if b"\x00" not in data:
        text = data.decode("latin-1")
        lines = [ln.rstrip("\r") for ln in text.split("\n") if ln.strip()]
        if bsc.looks_like_v50(lines):
            return "bsc5-v50"
        if bsc.looks_like_xplanet(bsc._data_lines(text)):
            return "xplanet-bsc"
    raise CatalogError(f"{p}: unrecognised catalogue format (expected a starnav table, BSC5 binary, "
                       "VizieR V/50 catalog or xplanet BSC text)")


def _built_limit(table: StarTable, path: Path) -> float:
    """The ``mag_limit`` a starnav table was built with (inf when the header has none)."""
    value = table.meta.get("mag_limit")
    if value is None:
        return math.inf
    try:
        return float(value)
    except ValueError:
        raise CatalogError(f"{path}: star table header has a bad mag_limit {value!r}") from None


def load_catalog(path: str | Path | None = None, mag_limit: float = DEFAULT_MAG_LIMIT) -> StarTable:
    """Load a star catalogue and keep the stars with magnitude <= ``mag_limit``.

    ``path=None`` loads the committed Hipparcos 2 table (name ``"hipparcos2"``,
    magnitudes in Hp).  A path is read in whichever supported format it is in
    (starnav table, BSC5 binary, VizieR V/50 ``catalog``, xplanet ``BSC``).  A
    starnav table cannot serve a fainter limit than it was built with.  Every
    file problem raises ``CatalogError`` with a one-line message naming the file.
    """
    limit = float(mag_limit)
    if math.isnan(limit):
        raise ValueError("mag_limit must be a number, not NaN")
    p = DEFAULT_TABLE if path is None else Path(path)
    fmt = "starnav-table" if path is None else detect_format(p)
    if fmt == "starnav-table":
        table = tablefile.read_table(p)
        built = _built_limit(table, p)
        if limit > built + 1e-9:
            raise CatalogError(
                f"{p}: table was built to magnitude {built:g}, fainter limit {limit:g} asked; run "
                f"`python -m catalogs.build --mag-limit {limit:g} --out FILE` and pass `--catalog FILE`")
    elif fmt == "bsc5-binary":
        table = bsc.read_bsc5_binary(p)
    elif fmt == "bsc5-v50":
        table = bsc.read_bsc5_ascii(p)
    else:
        table = bsc.read_xplanet_bsc(p)
    out = table.brighter_than(limit)
    out.meta["format"] = fmt
    out.meta["mag_limit_applied"] = f"{limit:g}"
    return out
