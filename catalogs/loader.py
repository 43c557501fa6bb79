"""``load_catalog``: the committed Hipparcos table or any supported catalogue file.

Pure numpy + stdlib (Blender's bundled Python imports this).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from . import bsc, tablefile
from .errors import CatalogError
from .table import StarTable

DEFAULT_MAG_LIMIT = 6.5
"""Default faintest magnitude kept."""

DEFAULT_TABLE = Path(__file__).resolve().parent / "data" / "hip2_hp6.5.csv"
"""The committed Hipparcos 2 table (Hp <= 6.5, epoch J2000.0)."""

DEEP_MAG_LIMIT = 8.0
"""The depth of the deeper committed table: about tetra3's default database, what a 10-20 degree star camera sees."""

DEEP_TABLE = DEFAULT_TABLE.with_name(f"hip2_hp{DEEP_MAG_LIMIT:g}.csv")
"""The committed Hipparcos 2 table to Hp <= 8 (37,622 stars, epoch J2000.0); both are built by ``catalogs.build``."""


def bundled_table(mag_limit: float) -> Path:
    """The committed table that serves ``mag_limit``: the Hp 6.5 one when it is deep enough (smaller, quicker to
    read: the generator's default sky), else the Hp 8 one (fainter limits than that raise in :func:`load_catalog`)."""
    return DEFAULT_TABLE if mag_limit <= DEFAULT_MAG_LIMIT + 1e-9 else DEEP_TABLE

FORMATS = ("starnav-table", "bsc5-binary", "bsc5-v50", "xplanet-bsc")

SKY_COUNTS_HP = ((0.0, 2), (0.5, 10), (1.0, 15), (1.5, 23), (2.0, 46), (2.5, 89), (3.0, 165),
                 (3.5, 266), (4.0, 480), (4.5, 837), (5.0, 1471), (5.5, 2617), (6.0, 4559), (6.5, 7982))
"""(m, number of stars on the whole sky with Hp <= m), counted in the bundled Hipparcos 2 table."""

SKY_COUNT_SLOPE = 0.485
"""d log10 N / dm beyond Hp 6.5: the Hipparcos 2 counts at Hp 6.5 and 7.0 (7,982 and 13,943) give 0.4845,
a straight-line fit of log10 N over Hp 3..6.5 gives 0.486."""

SKY_COUNT_MAX_MAG = 12.0
"""The extrapolation is held flat beyond this magnitude.  Real counts grow more slowly than
10^(0.485 m) past about m = 9 (V <= 10: about 324,000 stars, extrapolation 398,000; V <= 12: about
2.3 million, extrapolation 3.7 million), so the expectation is an overestimate there, by up to
about 1.6x at m = 12; ``COUNT_WARN_FRACTION`` leaves room for that."""

COUNT_WARN_FRACTION = 0.5
"""A user catalogue with fewer than this fraction of ``expected_star_count(mag_limit)`` stars is warned about."""

COUNT_WARN_MIN_EXPECTED = 20
"""No count warning when fewer stars than this are expected (bright limits: too few to judge)."""

_warned: set[tuple[str, float, int]] = set()


def expected_star_count(mag_limit: float) -> float:
    """About how many stars on the whole sky are at magnitude <= ``mag_limit``.

    Up to magnitude 6.5: log-linear interpolation of ``SKY_COUNTS_HP``, the
    counts in the bundled Hipparcos 2 table (Hp; V differs by a few hundredths
    to tenths of a magnitude, which is well inside the factor-2 tolerance of
    the warning).  Beyond 6.5: ``N(6.5) * 10**(SKY_COUNT_SLOPE * (m - 6.5))``,
    held flat past ``SKY_COUNT_MAX_MAG``.  Below magnitude 0: 0.
    """
    m = float(mag_limit)
    if m < SKY_COUNTS_HP[0][0]:
        return 0.0
    mags = [g for g, _ in SKY_COUNTS_HP]
    logs = [math.log10(n) for _, n in SKY_COUNTS_HP]
    last_m, last_n = SKY_COUNTS_HP[-1]
    if m <= last_m:
        for k in range(1, len(mags)):
            if m <= mags[k]:
                t = (m - mags[k - 1]) / (mags[k] - mags[k - 1])
                return 10.0 ** (logs[k - 1] + t * (logs[k] - logs[k - 1]))
    return last_n * 10.0 ** (SKY_COUNT_SLOPE * (min(m, SKY_COUNT_MAX_MAG) - last_m))


def count_warning(path: str | Path, n_stars: int, mag_limit: float) -> str | None:
    """The one-line warning for a catalogue with suspiciously few stars for ``mag_limit``, or None."""
    expected = expected_star_count(mag_limit)
    if expected < COUNT_WARN_MIN_EXPECTED or n_stars >= COUNT_WARN_FRACTION * expected:
        return None
    return (f"warning: {path}: found {n_stars} stars with magnitude <= {mag_limit:g}, expected about "
            f"{expected:,.0f} on the whole sky (warning below {COUNT_WARN_FRACTION * expected:,.0f}); "
            "the catalogue may be cut short, partial, or shallower than the magnitude limit")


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
        lines = bsc.text_lines(data)
        if bsc.looks_like_v50(lines):
            return "bsc5-v50"
        if bsc.looks_like_xplanet(lines):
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

    ``path=None`` loads a committed Hipparcos 2 table (name ``"hipparcos2"``,
    magnitudes in Hp): :func:`bundled_table` picks the Hp 6.5 or the Hp 8 one.  A path is read in whichever supported format it is in
    (starnav table, BSC5 binary, VizieR V/50 ``catalog``, xplanet ``BSC``).  A
    starnav table cannot serve a fainter limit than it was built with.  Every
    file problem raises ``CatalogError`` with a one-line message naming the file
    (and, for a bad record, the line and field).

    A user catalogue (any ``path`` but the bundled table) that yields fewer
    than half of ``expected_star_count(mag_limit)`` stars prints one
    ``warning: ...`` line on stderr saying how many it found and how many were
    expected (once per process for the same file, limit and count); the text is
    also in ``meta["count_warning"]``.
    """
    limit = float(mag_limit)
    if math.isnan(limit):
        raise ValueError("mag_limit must be a number, not NaN")
    p = bundled_table(limit) if path is None else Path(path)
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
    if path is not None and p.resolve() not in (DEFAULT_TABLE, DEEP_TABLE):
        message = count_warning(p, len(out), limit)
        if message is not None:
            out.meta["count_warning"] = message
            key = (str(p.resolve()), limit, len(out))
            if key not in _warned:  # once per process: forked render workers and reloads stay quiet
                _warned.add(key)
                print(message, file=sys.stderr, flush=True)
    return out
