"""The probe's dynamics in the solar system: point-mass gravity from DE421 and solar radiation pressure, propagated.

The state is barycentric ICRF (km, km/s) at TDB Julian dates.  The accelerations are Newtonian point masses at the
DE421 positions of the Sun, the planets and the Moon (:data:`GM_KM3_S2`, the values DE421 was fitted with), plus,
optionally, a cannonball solar radiation pressure ``P (AU / r)^2 C_R A / m`` away from the Sun.  Left out, and below a
kilometre over a month in the inner solar system: relativity, the asteroids, the planets' figures.  The propagator is
scipy's DOP853 (an 8th-order Runge-Kutta with error control): the test particle started on Mars's DE421 state keeps to
Mars's DE421 orbit within a few km over 30 days (``tests/test_gravity.py``).

Pure numpy + scipy (not on Blender's path).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

GM_KM3_S2 = {"sun": 132712440040.944, "mercury": 22032.090, "venus": 324858.592, "earth": 398600.436, "moon": 4902.800,
             "mars": 42828.375, "jupiter": 126712764.8, "saturn": 37940585.2, "uranus": 5794548.6, "neptune": 6836535.0}
"""Gravitational parameters (km^3/s^2) of DE421 (Folkner, Williams & Boggs 2008): the Sun, the planets' systems, the Moon."""
AU_KM = 149597870.7
SOLAR_PRESSURE_1AU_N_M2 = 4.56e-6
"""Solar radiation pressure on a black surface facing the Sun at 1 au (1361 W/m^2 / c)."""
DAY_S = 86400.0


@dataclass(frozen=True)
class RadiationPressure:
    """A cannonball probe: reflectivity coefficient ``cr`` (1 black, 2 mirror) and area-to-mass ratio (m^2/kg)."""

    cr: float = 1.3
    area_to_mass_m2_kg: float = 0.01

    def acceleration_km_s2(self, from_sun_km: np.ndarray) -> np.ndarray:
        """The acceleration (km/s^2) at ``from_sun_km`` (the probe's position less the Sun's), pointing away from the Sun."""
        r = float(np.linalg.norm(from_sun_km))
        a_m_s2 = SOLAR_PRESSURE_1AU_N_M2 * (AU_KM / r) ** 2 * self.cr * self.area_to_mass_m2_kg
        return a_m_s2 / 1000.0 * from_sun_km / r


class Gravity:
    """Point-mass accelerations of the DE421 bodies (less ``exclude``) on a probe, plus optional radiation pressure."""

    def __init__(self, eph, exclude: Sequence[str] = (), radiation: RadiationPressure | None = None):
        self.eph = eph
        self.bodies = tuple(b for b in GM_KM3_S2 if b not in set(exclude))
        self.gm = np.array([GM_KM3_S2[b] for b in self.bodies])
        self.radiation = radiation

    def positions_km(self, jd_tdb: float) -> np.ndarray:
        """(n, 3) barycentric ICRF positions (km) of the attracting bodies."""
        return np.stack([self.eph.barycentric_km(b, jd_tdb) for b in self.bodies])

    def acceleration_km_s2(self, jd_tdb: float, position_km: np.ndarray) -> np.ndarray:
        """The probe's barycentric acceleration (km/s^2) at ``position_km`` (barycentric ICRF) and ``jd_tdb``."""
        where = self.positions_km(jd_tdb)
        d = where - position_km[None, :]
        r3 = np.linalg.norm(d, axis=1) ** 3
        acc = (self.gm[:, None] * d / r3[:, None]).sum(axis=0)
        if self.radiation is not None:
            acc = acc + self.radiation.acceleration_km_s2(position_km - self.eph.barycentric_km("sun", jd_tdb))
        return acc


def propagate(gravity: Gravity, state_km_kms: np.ndarray, jd0_tdb: float, jd_out: Sequence[float], rtol: float = 1e-12,
              atol_km: float = 1e-4) -> np.ndarray:
    """The probe's barycentric ICRF states (n, 6) (km, km/s) at ``jd_out``, propagated from ``state_km_kms`` at ``jd0_tdb``.

    DOP853 with relative tolerance ``rtol`` and absolute ``atol_km`` (km, and km/s scaled by a day).  ``jd_out`` may
    lie before or after ``jd0_tdb`` (one direction per call) and must be sorted in that direction.
    """
    from scipy.integrate import solve_ivp

    out_jd = np.asarray(jd_out, dtype=np.float64)
    t_out = (out_jd - jd0_tdb) * DAY_S
    if not t_out.size:
        return np.zeros((0, 6))
    end = float(t_out[np.argmax(np.abs(t_out))])
    if end == 0.0:
        return np.repeat(np.asarray(state_km_kms, dtype=np.float64)[None, :], len(t_out), axis=0)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        return np.concatenate([y[3:], gravity.acceleration_km_s2(jd0_tdb + t / DAY_S, y[:3])])

    atol = np.r_[np.full(3, atol_km), np.full(3, atol_km / DAY_S)]
    sol = solve_ivp(rhs, (0.0, end), np.asarray(state_km_kms, dtype=np.float64), method="DOP853", t_eval=t_out,
                    rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"propagate: the integrator stopped: {sol.message}")
    return sol.y.T
