"""Proper motions of a starnav star table, and the table moved to another epoch.

Pure numpy + stdlib.  The star table itself (``hip2_hp6.5.csv``) holds J2000.0
positions and no motions; ``catalogs.build`` writes the motions beside it, one
row per star, in ``<table stem>_pm.csv``::

    # starnav proper motions v1
    # key: value          (source, epoch, ...)
    hip,pmra_masyr,pmdec_masyr
    32349,-546.010,-1223.070

``pmra_masyr`` includes the cos(dec) factor.  The motions are the tangent-plane
velocity *at the J2000.0 position* of the linear space motion (zero radial
velocity) that ``hipparcos.propagate`` applies from J1991.25, so that
``at_epoch(table, year)`` moved from J2000.0 follows the same straight line as
propagating hip2.dat's J1991.25 positions directly (the fastest star of the
bundled table, 61 Cyg A at 5.3"/yr, within 0.03 mas at 2024 and 0.4 mas at
2100).  The motions live in their own file, so the star table (and every render made
from it) does not depend on them.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np

from .errors import CatalogError, record_error
from .hipparcos import HIP2_EPOCH_JYEAR, J2000_JYEAR, MAS_TO_RAD, propagate
from .table import StarTable

PM_MAGIC = "# starnav proper motions v1"
PM_COLUMNS = ("hip", "pmra_masyr", "pmdec_masyr")
PM_HEADER = ",".join(PM_COLUMNS)
PM_LIMIT_MASYR = 20_000.0
"""Largest accepted |proper motion| component (Barnard's star: 10,300 mas/yr)."""

EPOCH_RANGE = (1800.0, 2200.0)
"""Epochs (Julian years) ``at_epoch`` accepts: linear motion is good to well under an arcsecond there."""

_PLAIN = re.compile(r"-?\d+(?:\.\d+)?\Z")
_NOT_PM_CHARS = re.compile(r"[^0-9.,\-\n]")


def pm_path(table_path: str | Path) -> Path:
    """The proper-motion file that belongs to a star table: ``<stem>_pm.csv`` beside it."""
    p = Path(table_path)
    return p.with_name(f"{p.stem}_pm.csv")


def _basis(ra: np.ndarray, dec: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors r (direction), p (east) and q (north) at (ra, dec)."""
    sa, ca, sd, cd = np.sin(ra), np.cos(ra), np.sin(dec), np.cos(dec)
    r = np.stack([cd * ca, cd * sa, sd], axis=-1)
    p = np.stack([-sa, ca, np.zeros_like(ra)], axis=-1)
    q = np.stack([-sd * ca, -sd * sa, cd], axis=-1)
    return r, p, q


def j2000_proper_motions(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(pmra, pmdec) in mas/yr at the J2000.0 position for raw ``hipparcos.read_hip2`` columns.

    With ``r0`` the J1991.25 direction and ``mu`` the catalogue's motion vector,
    the straight-line model is ``P(t) = r0 + mu t``; its direction's rate at
    J2000.0 is ``(mu - u (u . mu)) / |P|`` with ``u = P / |P|``, resolved on the
    east/north vectors there.  It differs from the J1991.25 motion only by the
    turn of the tangent plane (4.5 mas/yr for Barnard's star, about 1 mas/yr at
    most for the stars of the bundled table, near the poles, where east and north turn fastest).
    """
    ra0, dec0 = cols["ra_rad"], cols["dec_rad"]
    r0, p0, q0 = _basis(ra0, dec0)
    mu = (cols["pmra_masyr"][:, None] * p0 + cols["pmdec_masyr"][:, None] * q0)  # mas/yr
    big = r0 + (J2000_JYEAR - HIP2_EPOCH_JYEAR) * mu * MAS_TO_RAD
    norm = np.linalg.norm(big, axis=-1, keepdims=True)
    u = big / norm
    rate = (mu - u * np.sum(u * mu, axis=-1, keepdims=True)) / norm
    ra, dec = propagate(ra0, dec0, cols["pmra_masyr"], cols["pmdec_masyr"], J2000_JYEAR - HIP2_EPOCH_JYEAR)
    _, p, q = _basis(ra, dec)
    return np.sum(rate * p, axis=-1), np.sum(rate * q, axis=-1)


def format_pm_table(ident: np.ndarray, pmra_masyr: np.ndarray, pmdec_masyr: np.ndarray,
                    meta: dict[str, str]) -> str:
    """The proper motions as deterministic text (three decimals of mas/yr)."""
    lines = [PM_MAGIC]
    for key, value in meta.items():
        if "\n" in f"{key}{value}" or ":" in key:
            raise ValueError(f"bad metadata entry {key!r}")
        lines.append(f"# {key}: {value}")
    lines.append(PM_HEADER)
    for h, a, d in zip(np.asarray(ident), np.asarray(pmra_masyr, dtype=np.float64),
                       np.asarray(pmdec_masyr, dtype=np.float64)):
        lines.append(f"{int(h):d},{float(a):.3f},{float(d):.3f}")
    return "\n".join(lines) + "\n"


def read_pm_table(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(hip, pmra_masyr, pmdec_masyr) of a proper-motion file; ``CatalogError`` names the file, line and field."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise CatalogError(f"{p}: cannot read proper motions ({exc.__class__.__name__})") from None
    if not text.startswith(PM_MAGIC):
        raise CatalogError(f"{p}: not a starnav proper-motion file (first line is not {PM_MAGIC!r})")
    if not text.endswith("\n"):
        raise CatalogError(f"{p}: the last row has no newline: the file is cut short")
    lines = text.replace("\r\n", "\n").split("\n")[:-1]
    k = 0
    while k < len(lines) and lines[k].startswith("#"):
        k += 1
    if k >= len(lines) or lines[k].strip() != PM_HEADER:
        raise CatalogError(f"{p}: line {k + 1}: header is not {PM_HEADER!r}")
    rows = lines[k + 1:]
    body = "\n".join(rows)
    out = None
    if all(row.count(",") == 2 for row in rows) and not _NOT_PM_CHARS.search(body):
        try:
            out = np.array(body.replace("\n", ",").split(",") if rows else [], dtype=np.float64).reshape(-1, 3)
        except ValueError:
            out = None
    if out is None or not np.isfinite(out).all():
        out = np.empty((len(rows), 3))
        for i, row in enumerate(rows):  # slow path: find the bad field and name it
            fields = row.split(",")
            if len(fields) != 3:
                raise record_error(p, f"line {k + 2 + i}", PM_COLUMNS[min(len(fields), 2)],
                                   f"row has {len(fields)} fields, expected 3")
            for j, value in enumerate(fields):
                if not _PLAIN.match(value):
                    raise record_error(p, f"line {k + 2 + i}", PM_COLUMNS[j], f"not a number: {value!r}")
                out[i, j] = float(value)
    bad = np.flatnonzero((np.abs(out[:, 1:]) > PM_LIMIT_MASYR).any(axis=1) | (out[:, 0] != np.rint(out[:, 0])))
    if bad.size:
        raise record_error(p, f"line {k + 2 + int(bad[0])}", "pmra_masyr",
                           f"beyond ±{PM_LIMIT_MASYR:g} mas/yr or a non-integer hip")
    return out[:, 0].astype(np.int64), out[:, 1].copy(), out[:, 2].copy()


def proper_motions(table: StarTable) -> tuple[np.ndarray, np.ndarray]:
    """(pmra, pmdec) in mas/yr, row for row, of a table read from a file that has a ``_pm.csv`` beside it.

    ``CatalogError`` (one line) when the table came from no file, has no
    proper-motion file, or a star of the table is missing from it: only tables
    built by ``python -m catalogs.build`` (the bundled one included) carry motions.
    """
    path = table.meta.get("path")
    if not path:
        raise CatalogError(f"catalogue {table.name!r}: no proper motions (it was not read from a starnav table file)")
    pm_file = pm_path(path)
    if not pm_file.is_file():
        raise CatalogError(f"{path}: no proper motions ({pm_file.name} not found beside it; tables built by "
                           "`python -m catalogs.build` have them)")
    hip, pmra, pmdec = read_pm_table(pm_file)
    order = np.argsort(hip, kind="stable")
    hip, pmra, pmdec = hip[order], pmra[order], pmdec[order]
    ident = np.asarray(table.ident, dtype=np.int64)
    at = np.clip(np.searchsorted(hip, ident), 0, max(len(hip) - 1, 0))
    found = (hip[at] == ident) if len(hip) else np.zeros(ident.shape, dtype=bool)
    if not found.all():
        raise CatalogError(f"{pm_file}: no proper motion for star {int(ident[~found][0])} of {path}")
    return pmra[at], pmdec[at]


def at_epoch(table: StarTable, year: float) -> StarTable:
    """The table with every position moved from J2000.0 to the Julian epoch ``year`` by its proper motion.

    Same rows in the same order, same magnitudes and colours; zero radial
    velocity, as the J2000 positions were made.  ``meta["epoch"]`` says the new
    epoch.  ``ValueError`` for an epoch outside ``EPOCH_RANGE``; ``CatalogError``
    when the table has no proper motions (see :func:`proper_motions`).
    """
    y = float(year)
    if not (EPOCH_RANGE[0] <= y <= EPOCH_RANGE[1]):
        raise ValueError(f"epoch must be a year between {EPOCH_RANGE[0]:g} and {EPOCH_RANGE[1]:g}, got {year}")
    pmra, pmdec = proper_motions(table)
    ra, dec = propagate(table.ra_rad, table.dec_rad, pmra, pmdec, y - J2000_JYEAR)
    meta = dict(table.meta)
    meta["epoch"] = f"J{y:g} (moved from J2000.0 by proper motion, zero radial velocity)"
    return dataclasses.replace(table, ra_rad=ra, dec_rad=dec, meta=meta)
