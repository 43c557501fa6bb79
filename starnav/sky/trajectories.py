"""Heliocentric arcs for a probe to navigate along: a Lambert solver and the built-in trajectories of issue 30.

A :class:`Trajectory` is an epoch and a barycentric ICRF state (km, km/s) from which the truth is propagated in the
solar system's gravity (:mod:`starnav.sky.gravity`).  Built in (:data:`BUILTIN`):

* ``earth-mars-2026``: a ballistic transfer in the 2026 window, found by solving Lambert's problem from the Earth on
  :data:`EARTH_MARS_DEPARTURE` to Mars on :data:`EARTH_MARS_ARRIVAL` about the Sun alone, and taken up
  :data:`EARTH_MARS_START_DAYS` after departure (5.5e6 km from the Earth, clear of its sphere of influence), from
  where the full gravity carries it: with no correction manoeuvre it passes Mars about 0.9e6 km away on arrival day;
* ``cruise-1au``: a circular heliocentric orbit at 1 au in the ecliptic, 30 deg behind the Earth (the Earth and the
  Moon in view);
* ``jupiter-cruise``: a circular orbit at 3.5 au, beyond the asteroid belt, where beacons are scarce.

:func:`states` gives an arc's states at chosen epochs in the dataset's world frame (heliocentric ecliptic J2000,
1e6 km, km/s).  Pure numpy + scipy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from starnav.errors import ConfigError
from starnav.sky.gravity import AU_KM, DAY_S, GM_KM3_S2, Gravity, RadiationPressure, propagate

EARTH_MARS_DEPARTURE = "2026-11-10"
EARTH_MARS_ARRIVAL = "2027-09-05"
EARTH_MARS_START_DAYS = 20.0
CRUISE_EPOCH = "2030-01-01"
CRUISE_LAG_DEG = 30.0
JUPITER_CRUISE_EPOCH = "2031-01-01"
JUPITER_CRUISE_AU = 3.5


@dataclass(frozen=True)
class Trajectory:
    """An arc: its name, start epoch (TDB Julian date) and barycentric ICRF state (km, km/s) there, and its probe."""

    name: str
    jd0_tdb: float
    state_km_kms: np.ndarray
    radiation: RadiationPressure | None = field(default_factory=RadiationPressure)
    description: str = ""


def _stumpff(z: float) -> tuple[float, float]:
    """Stumpff's C(z) and S(z)."""
    if z > 1e-8:
        s = math.sqrt(z)
        return (1.0 - math.cos(s)) / z, (s - math.sin(s)) / s**3
    if z < -1e-8:
        s = math.sqrt(-z)
        return (math.cosh(s) - 1.0) / -z, (math.sinh(s) - s) / s**3
    return 0.5 - z / 24.0, 1.0 / 6.0 - z / 120.0


def lambert(r1: np.ndarray, r2: np.ndarray, tof_s: float, mu: float, prograde: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Velocities (v1, v2) of the conic from ``r1`` to ``r2`` in ``tof_s`` seconds about a mass ``mu`` (one revolution at most).

    Universal variables (Curtis, *Orbital Mechanics for Engineering Students*, algorithm 5.2), with ``z`` found by
    bisection, so no starting guess can fail.  ``prograde``: the transfer turns counter-clockwise about +z.
    """
    r1, r2 = np.asarray(r1, dtype=np.float64), np.asarray(r2, dtype=np.float64)
    n1, n2 = float(np.linalg.norm(r1)), float(np.linalg.norm(r2))
    if not (tof_s > 0.0 and n1 > 0.0 and n2 > 0.0):
        raise ValueError("lambert: the time of flight and both radii must be positive")
    angle = math.acos(max(-1.0, min(1.0, float(r1 @ r2) / (n1 * n2))))
    if (float(np.cross(r1, r2)[2]) < 0.0) == prograde:
        angle = 2.0 * math.pi - angle
    a = math.sin(angle) * math.sqrt(n1 * n2 / (1.0 - math.cos(angle)))

    def y(z: float) -> float:
        c, s = _stumpff(z)
        return n1 + n2 + a * (z * s - 1.0) / math.sqrt(c)

    def flight(z: float) -> float:
        c, s = _stumpff(z)
        yz = y(z)
        return (yz / c) ** 1.5 * s + a * math.sqrt(yz) - math.sqrt(mu) * tof_s

    lo, hi = -4.0 * math.pi**2, 4.0 * math.pi**2 * (1.0 - 1e-9)
    while y(lo) < 0.0:
        lo += 0.01
    f_lo = flight(lo)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        f_mid = flight(mid)
        if (f_mid > 0.0) == (f_lo > 0.0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    yz = y(0.5 * (lo + hi))
    f, g, g_dot = 1.0 - yz / n1, a * math.sqrt(yz / mu), 1.0 - yz / n2
    return (r2 - f * r1) / g, (g_dot * r2 - r1) / g


def kepler_propagate(state_km_kms: np.ndarray, seconds: float, mu: float) -> np.ndarray:
    """A state (6,) carried ``seconds`` along its conic about a fixed mass ``mu`` (DOP853 on the two-body equations)."""
    from scipy.integrate import solve_ivp

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        return np.concatenate([y[3:], -mu * y[:3] / np.linalg.norm(y[:3]) ** 3])

    sol = solve_ivp(rhs, (0.0, seconds), np.asarray(state_km_kms, dtype=np.float64), method="DOP853", rtol=1e-12,
                    atol=np.r_[np.full(3, 1e-6), np.full(3, 1e-12)])
    return sol.y[:, -1]


def _heliocentric(eph, body: str, jd: float) -> np.ndarray:
    p, v = eph.barycentric_state(body, jd)
    ps, vs = eph.barycentric_state("sun", jd)
    return np.r_[p - ps, v - vs]


def _circular(eph, jd: float, radius_km: float, longitude_from: np.ndarray, lag_deg: float) -> np.ndarray:
    """A barycentric state on a circular heliocentric orbit in the ecliptic, ``lag_deg`` behind ``longitude_from``."""
    from starnav.geometry.frames import equatorial_to_ecliptic_matrix

    to_ecl = equatorial_to_ecliptic_matrix()
    d = to_ecl @ longitude_from
    lon = math.atan2(d[1], d[0]) - math.radians(lag_deg)
    r_ecl = radius_km * np.array([math.cos(lon), math.sin(lon), 0.0])
    v_ecl = math.sqrt(GM_KM3_S2["sun"] / radius_km) * np.array([-math.sin(lon), math.cos(lon), 0.0])
    ps, vs = eph.barycentric_state("sun", jd)
    return np.r_[to_ecl.T @ r_ecl + ps, to_ecl.T @ v_ecl + vs]


def builtin(name: str, eph=None) -> Trajectory:
    """One of :data:`BUILTIN` (ConfigError naming them for another name)."""
    from starnav.sky.ephemeris import load_ephemeris, parse_epoch

    if name not in BUILTIN:
        raise ConfigError(f"--trajectory: {name!r} is not a built-in trajectory ({', '.join(BUILTIN)})")
    eph = load_ephemeris() if eph is None else eph
    if name == "earth-mars-2026":
        jd_dep, jd_arr = parse_epoch(EARTH_MARS_DEPARTURE), parse_epoch(EARTH_MARS_ARRIVAL)
        earth, mars = _heliocentric(eph, "earth", jd_dep), _heliocentric(eph, "mars", jd_arr)
        v1, _ = lambert(earth[:3], mars[:3], (jd_arr - jd_dep) * DAY_S, GM_KM3_S2["sun"])
        start = kepler_propagate(np.r_[earth[:3], v1], EARTH_MARS_START_DAYS * DAY_S, GM_KM3_S2["sun"])
        jd0 = jd_dep + EARTH_MARS_START_DAYS
        ps, vs = eph.barycentric_state("sun", jd0)
        return Trajectory(name, jd0, np.r_[start[:3] + ps, start[3:] + vs],
                          description=f"Earth {EARTH_MARS_DEPARTURE} to Mars {EARTH_MARS_ARRIVAL} (Lambert about the Sun), "
                                      f"from {EARTH_MARS_START_DAYS:g} days after departure")
    if name == "cruise-1au":
        jd0 = parse_epoch(CRUISE_EPOCH)
        earth = _heliocentric(eph, "earth", jd0)
        return Trajectory(name, jd0, _circular(eph, jd0, AU_KM, earth[:3], CRUISE_LAG_DEG),
                          description=f"circular at 1 au in the ecliptic, {CRUISE_LAG_DEG:g} deg behind the Earth")
    jd0 = parse_epoch(JUPITER_CRUISE_EPOCH)
    jupiter = _heliocentric(eph, "jupiter", jd0)
    return Trajectory(name, jd0, _circular(eph, jd0, JUPITER_CRUISE_AU * AU_KM, jupiter[:3], 120.0),
                      description=f"circular at {JUPITER_CRUISE_AU:g} au in the ecliptic, 120 deg from Jupiter")


BUILTIN = ("earth-mars-2026", "cruise-1au", "jupiter-cruise")
"""The built-in trajectories' names (:func:`builtin`)."""


def states(trajectory: Trajectory, jd_tdb: Sequence[float], eph=None, frame: str = "ecliptic") -> np.ndarray:
    """The arc's states (n, 6) at ``jd_tdb`` (sorted, at or after its start) in the world frame: heliocentric position
    (1e6 km) and velocity (km/s), propagated in the full gravity with the trajectory's radiation pressure."""
    from starnav.geometry.frames import UNITS_KM
    from starnav.sky.ephemeris import load_ephemeris, world_matrix

    eph = load_ephemeris() if eph is None else eph
    jd = np.asarray(jd_tdb, dtype=np.float64)
    if jd.size and (np.any(np.diff(jd) < 0.0) or jd[0] < trajectory.jd0_tdb):
        raise ConfigError(f"trajectory {trajectory.name}: the epochs must be sorted and at or after its start")
    for j in (jd[:1], jd[-1:]):
        for value in j:
            eph.check(float(value), "--trajectory")
    bary = propagate(Gravity(eph, radiation=trajectory.radiation), trajectory.state_km_kms, trajectory.jd0_tdb, jd)
    rot = world_matrix(frame)
    out = np.empty_like(bary)
    for k, t in enumerate(jd):
        ps, vs = eph.barycentric_state("sun", float(t))
        out[k, :3] = rot @ (bary[k, :3] - ps) / UNITS_KM
        out[k, 3:] = rot @ (bary[k, 3:] - vs)
    return out
