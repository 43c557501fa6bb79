"""The solar system's ephemeris: JPL DE421, read offline, and the sample epoch.

DE421 is the ``de421.bsp`` SPK kernel that the PyPI package ``skyfield-data`` ships
(1899-07-29 .. 2053-10-09); it is read with ``jplephem`` (pure python + numpy).  Both
come with ``pip install "starnav[solar]"``; nothing is downloaded at run time.

Epochs are TDB.  An epoch is written in ISO 8601 (``2030-06-01``, ``2030-06-01T12:00``,
``2030-06-01T12:00:00.5``, optionally with a ``Z`` or ``TDB`` suffix, which say the same
here) and read as a TDB calendar date (TDB is a uniform time scale: no leap seconds).
Positions come back in the world frame of :mod:`starnav.geometry.frames` (heliocentric ecliptic
J2000, or equatorial for ``frame="equatorial"``) in scene units (1e6 km).
"""

from __future__ import annotations

import datetime as _dt
import re
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np

from starnav.errors import ConfigError
from starnav.geometry.frames import SPEED_OF_LIGHT_KMS, UNITS_KM, equatorial_to_ecliptic_matrix

J2000_JD = 2451545.0
"""Julian date (TDB) of J2000.0."""
UNIX_EPOCH_JD = 2440587.5
"""Julian date of 1970-01-01T00:00:00."""
KERNEL_NAME = "de421.bsp"
LIGHT_TIME_MARGIN_DAYS = 1.0
"""Days kept clear of each end of the kernel's span: a body is evaluated at the epoch less its light time to the probe
(Neptune: about 4 h from the inner solar system; a day covers a probe up to about 170 AU from it)."""

NAIF = {"sun": 10, "mercury": 199, "venus": 299, "earth": 399, "moon": 301, "mars": 499,
        "jupiter": 5, "saturn": 6, "uranus": 7, "neptune": 8}
"""NAIF codes of the bodies (the giant planets by their system barycentres: DE421 holds no planet centres for them,
and the offset is below 1,000 km for Jupiter, under 0.01" from anywhere inside Mars' orbit)."""

_ISO = re.compile(r"^(\d{4})-(\d{2})-(\d{2})(?:[T ](\d{2}):(\d{2})(?::(\d{2})(?:\.(\d{1,9}))?)?)?\s*(Z|TDB)?$")


class EphemerisUnavailable(ConfigError):
    """The kernel or its reader is not installed (``pip install "starnav[solar]"``)."""


def parse_epoch(text: str, option: str = "--epoch") -> float:
    """Julian date (TDB) of an ISO 8601 date-time; ConfigError (one line) when it cannot be read."""
    m = _ISO.match(str(text).strip())
    if not m:
        raise ConfigError(f"{option}: {text!r} is not an ISO 8601 date (YYYY-MM-DD[THH:MM[:SS[.fff]]], TDB)")
    year, month, day = int(m.group(1)), int(m.group(2)), int(m.group(3))
    hour, minute = int(m.group(4) or 0), int(m.group(5) or 0)
    second = int(m.group(6) or 0)
    frac = float("0." + m.group(7)) if m.group(7) else 0.0
    try:
        base = _dt.datetime(year, month, day, hour, minute, second)
    except ValueError as exc:
        raise ConfigError(f"{option}: {text!r} is not a valid date ({exc})") from None
    days = (base - _dt.datetime(1970, 1, 1)).total_seconds() / 86400.0
    return UNIX_EPOCH_JD + days + frac / 86400.0


def format_epoch(jd_tdb: float) -> str:
    """ISO 8601 (TDB, microseconds) of a Julian date; :func:`parse_epoch` reads it back to within 1 us."""
    micro = round((jd_tdb - UNIX_EPOCH_JD) * 86400.0e6)
    t = _dt.datetime(1970, 1, 1) + _dt.timedelta(microseconds=micro)
    return t.strftime("%Y-%m-%dT%H:%M:%S.%f")


INSTALL_HINT = (f'pip install "starnav[solar]", or into this Python (Blender\'s own too): '
                f"{sys.executable} -m pip install jplephem skyfield-data")
"""How to add the ephemeris packages, as the error lines say it (see docs/guides/blender.md for Blender's Python)."""


def kernel_path() -> Path:
    """The installed DE421 kernel (from ``skyfield-data``); EphemerisUnavailable when absent."""
    try:
        import skyfield_data
    except ImportError:
        raise EphemerisUnavailable(f"bodies and epochs need the DE421 kernel (skyfield-data): {INSTALL_HINT}") from None
    path = Path(skyfield_data.__file__).parent / "data" / KERNEL_NAME
    if not path.is_file():
        raise EphemerisUnavailable(f"skyfield-data is installed but holds no {KERNEL_NAME} ({path})")
    return path


class Ephemeris:
    """Barycentric positions of the Sun, Moon and planets from DE421 (ICRF, km), and their world-frame forms."""

    def __init__(self, path: Path | None = None):
        try:
            from jplephem.spk import SPK
        except ImportError:
            raise EphemerisUnavailable(f"bodies and epochs need jplephem: {INSTALL_HINT}") from None
        self.path = Path(path) if path is not None else kernel_path()
        self.kernel = SPK.open(str(self.path))
        self.segments = {(s.center, s.target): s for s in self.kernel.segments}
        for segment in self.kernel.segments:
            # Read every segment's header now: jplephem reads it lazily with seek + read on the kernel's file, whose
            # offset forked render workers share, so two workers reading at once could tear it (a reshape error).
            # The coefficients themselves are memory-mapped, which forks read safely.
            segment._data  # noqa: B018
        starts = [s.start_jd for s in self.kernel.segments]
        ends = [s.end_jd for s in self.kernel.segments]
        self.start_jd, self.end_jd = max(starts), min(ends)

    def span(self) -> tuple[str, str]:
        """The kernel's span as ISO 8601 dates (TDB)."""
        return format_epoch(self.start_jd)[:10], format_epoch(self.end_jd)[:10]

    def valid_span_jd(self) -> tuple[float, float]:
        """The epochs (TDB Julian dates) a sample may have: the kernel's span less :data:`LIGHT_TIME_MARGIN_DAYS` at each end."""
        return self.start_jd + LIGHT_TIME_MARGIN_DAYS, self.end_jd - LIGHT_TIME_MARGIN_DAYS

    def check(self, jd_tdb: float, option: str = "--epoch") -> None:
        """ConfigError (one line, naming ``option`` and the valid range) when an epoch lies outside :meth:`valid_span_jd`."""
        lo_jd, hi_jd = self.valid_span_jd()
        if not (lo_jd <= jd_tdb <= hi_jd):
            lo, hi = self.span()
            raise ConfigError(f"{option}: {format_epoch(jd_tdb)[:19]} is outside the valid range {format_epoch(lo_jd)[:10]} .. "
                              f"{format_epoch(hi_jd)[:10]} (DE421 covers {lo} .. {hi}, less {LIGHT_TIME_MARGIN_DAYS:g} day "
                              f"at each end for light time)")

    def _chain(self, naif: int, jd: np.ndarray) -> np.ndarray:
        """Barycentric ICRF position in km of one NAIF body at Julian dates (TDB), shape (3, n)."""
        if naif in (1, 2, 3, 4, 5, 6, 7, 8, 9, 10):
            return self.segments[(0, naif)].compute(jd)
        if naif in (199, 299, 499):
            bary = naif // 100
            return self.segments[(0, bary)].compute(jd) + self.segments[(bary, naif)].compute(jd)
        if naif in (399, 301):
            return self.segments[(0, 3)].compute(jd) + self.segments[(3, naif)].compute(jd)
        raise KeyError(naif)

    def barycentric_state(self, body: str, jd_tdb: float) -> tuple[np.ndarray, np.ndarray]:
        """Barycentric ICRF position (km) and velocity (km/s) of ``body`` at one Julian date (TDB), each (3,)."""
        naif = NAIF[body]
        if naif <= 10:
            chain = [(0, naif)]
        elif naif in (399, 301):
            chain = [(0, 3), (3, naif)]
        else:
            chain = [(0, naif // 100), (naif // 100, naif)]
        pos, vel = np.zeros(3), np.zeros(3)
        for key in chain:
            p, v = self.segments[key].compute_and_differentiate(float(jd_tdb))
            pos += np.asarray(p, dtype=np.float64)
            vel += np.asarray(v, dtype=np.float64) / 86400.0  # jplephem: km per day
        return pos, vel

    def barycentric_km(self, body: str, jd_tdb: float | np.ndarray) -> np.ndarray:
        """Barycentric ICRF position(s) in km of ``body`` (a key of NAIF): (3,) for a scalar date, (n, 3) otherwise."""
        jd = np.atleast_1d(np.asarray(jd_tdb, dtype=np.float64))
        pos = np.asarray(self._chain(NAIF[body], jd), dtype=np.float64).reshape(3, -1).T
        return pos[0] if np.ndim(jd_tdb) == 0 else pos


def world_matrix(frame: str) -> np.ndarray:
    """Rotation from ICRF (equatorial J2000) to the world frame."""
    return equatorial_to_ecliptic_matrix() if frame == "ecliptic" else np.eye(3)


def apparent_body_vectors(eph: Ephemeris, bodies: tuple[str, ...], jd_tdb: float, probe_world: np.ndarray,
                          frame: str = "ecliptic", iterations: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Light-time corrected vectors from the probe to each body, world frame, in scene units (1e6 km).

    The probe's label position is heliocentric: its barycentric position is that plus the
    Sun's barycentric position at the epoch.  A body is seen where it was at ``t - d/c``
    (``iterations`` fixed-point steps; 3 converge to well below a metre).  Returns
    (vectors (n, 3) to the retarded positions, the retarded bodies' heliocentric positions
    (n, 3) at their emission times (for the phase angle), light times in s (n,)).
    """
    rot = world_matrix(frame)
    sun_now = eph.barycentric_km("sun", jd_tdb)
    probe = rot.T @ (np.asarray(probe_world, dtype=np.float64) * UNITS_KM) + sun_now  # barycentric ICRF km
    vectors, helio, light = [], [], []
    for body in bodies:
        tau = 0.0
        for _ in range(iterations + 1):
            when = jd_tdb - tau / 86400.0
            pos = eph.barycentric_km(body, when)
            v = pos - probe
            tau = float(np.linalg.norm(v)) / SPEED_OF_LIGHT_KMS
        sun_then = eph.barycentric_km("sun", when)
        vectors.append(rot @ v / UNITS_KM)
        helio.append(rot @ (pos - sun_then) / UNITS_KM)
        light.append(tau)
    return np.array(vectors).reshape(-1, 3), np.array(helio).reshape(-1, 3), np.array(light)


@lru_cache(maxsize=2)
def load_ephemeris(path: str | None = None) -> Ephemeris:
    """The process's ephemeris (cached; the kernel is memory-mapped once)."""
    return Ephemeris(None if path is None else Path(path))


def julian_year(jd_tdb: float) -> float:
    """The Julian epoch (e.g. 2030.4) of a Julian date."""
    return 2000.0 + (jd_tdb - J2000_JD) / 365.25
