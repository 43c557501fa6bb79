"""The probe's dynamics (starnav.sky.gravity) against DE421 itself and closed forms (issue 30's integrator test).

DE421 integrated the planets with these point masses plus relativity, the asteroids and the figures, so a test particle
started on a planet's DE421 state, attracted by every body but that planet, must keep to the planet's DE421 orbit to
within what those left-out terms do in a month (a kilometre or so in the inner solar system).
"""

from __future__ import annotations

import numpy as np
import pytest

from starnav.sky.ephemeris import load_ephemeris, parse_epoch
from starnav.sky.gravity import AU_KM, SOLAR_PRESSURE_1AU_N_M2, Gravity, RadiationPressure, propagate


@pytest.fixture(scope="module")
def eph():
    return load_ephemeris()


@pytest.mark.parametrize("body, km", [("mars", 1.0), ("venus", 5.0), ("earth", 3.0)])
def test_a_particle_started_on_a_planets_de421_state_keeps_to_its_orbit_for_30_days(eph, body, km):
    """Measured: Mars 0.15 km, Venus 1.7 km (relativity's share is largest near the Sun), the Earth 0.64 km."""
    jd0 = parse_epoch("2026-11-01")
    p, v = eph.barycentric_state(body, jd0)
    days = np.array([1.0, 10.0, 30.0])
    out = propagate(Gravity(eph, exclude=(body,)), np.r_[p, v], jd0, jd0 + days)
    for k, d in enumerate(days):
        want = eph.barycentric_km(body, jd0 + d)
        assert np.linalg.norm(out[k, :3] - want) < km, (body, d, np.linalg.norm(out[k, :3] - want))
    # the state's velocity is the ephemeris' derivative (km/s): a finite difference of its positions agrees
    h = 1e-3
    fd = (eph.barycentric_km(body, jd0 + h) - eph.barycentric_km(body, jd0 - h)) / (2 * h * 86400.0)
    assert np.allclose(fd, v, atol=1e-6)


def test_leaving_jupiter_out_moves_mars_by_hundreds_of_km(eph):
    """The force model is not a no-op: without Jupiter the particle leaves Mars's orbit by ~1,200 km in 30 days."""
    jd0 = parse_epoch("2026-11-01")
    p, v = eph.barycentric_state("mars", jd0)
    out = propagate(Gravity(eph, exclude=("mars", "jupiter")), np.r_[p, v], jd0, [jd0 + 30.0])
    assert np.linalg.norm(out[0, :3] - eph.barycentric_km("mars", jd0 + 30.0)) > 300.0


def test_propagating_back_returns_to_the_start(eph):
    jd0 = parse_epoch("2030-03-15")
    p, v = eph.barycentric_state("earth", jd0)
    start = np.r_[p + np.array([2.0e6, -1.0e6, 3.0e5]), v + np.array([0.5, 1.0, -0.2])]  # a probe near the Earth's orbit
    g = Gravity(eph)
    ahead = propagate(g, start, jd0, [jd0 + 20.0])[0]
    back = propagate(g, ahead, jd0 + 20.0, [jd0])[0]
    assert np.linalg.norm(back[:3] - start[:3]) < 1e-3 and np.linalg.norm(back[3:] - start[3:]) < 1e-9


def test_radiation_pressure_pushes_as_its_closed_form(eph):
    """Over a day the pressure's push away from the Sun is 1/2 a t^2 with a = P (au / r)^2 C_R A / m (to 1%)."""
    jd0 = parse_epoch("2028-06-01")
    p, v = eph.barycentric_state("earth", jd0)
    start = np.r_[p + np.array([5.0e6, 0.0, 0.0]), v]
    srp = RadiationPressure(cr=1.5, area_to_mass_m2_kg=0.02)
    plain = propagate(Gravity(eph), start, jd0, [jd0 + 1.0])[0]
    pushed = propagate(Gravity(eph, radiation=srp), start, jd0, [jd0 + 1.0])[0]
    from_sun = start[:3] - eph.barycentric_km("sun", jd0)
    r = np.linalg.norm(from_sun)
    a = SOLAR_PRESSURE_1AU_N_M2 * (AU_KM / r) ** 2 * 1.5 * 0.02 / 1000.0  # km/s^2
    push = pushed[:3] - plain[:3]
    assert np.linalg.norm(push) == pytest.approx(0.5 * a * 86400.0**2, rel=0.01)
    assert push @ from_sun / (np.linalg.norm(push) * r) > 0.999  # away from the Sun
