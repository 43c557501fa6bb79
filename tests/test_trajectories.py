"""Built-in arcs and the Lambert solver (starnav.sky.trajectories), against published numbers and the ephemeris."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starnav.errors import ConfigError
from starnav.sky import trajectories as T
from starnav.sky.ephemeris import load_ephemeris, parse_epoch, world_matrix
from starnav.sky.gravity import AU_KM, DAY_S, GM_KM3_S2


@pytest.fixture(scope="module")
def eph():
    return load_ephemeris()


def test_lambert_gives_the_textbooks_example():
    """Curtis, Orbital Mechanics for Engineering Students, example 5.2 (geocentric, one hour)."""
    v1, v2 = T.lambert(np.array([5000.0, 10000.0, 2100.0]), np.array([-14600.0, 2500.0, 7000.0]), 3600.0, 398600.0)
    assert np.allclose(v1, [-5.9925, 1.9254, 3.2456], atol=2e-4)
    assert np.allclose(v2, [-3.3125, -4.1966, -0.38529], atol=2e-4)


def test_the_lambert_arc_from_earth_reaches_mars_about_the_sun(eph):
    jd_dep, jd_arr = parse_epoch(T.EARTH_MARS_DEPARTURE), parse_epoch(T.EARTH_MARS_ARRIVAL)
    earth, mars = T._heliocentric(eph, "earth", jd_dep), T._heliocentric(eph, "mars", jd_arr)
    v1, v2 = T.lambert(earth[:3], mars[:3], (jd_arr - jd_dep) * DAY_S, GM_KM3_S2["sun"])
    end = T.kepler_propagate(np.r_[earth[:3], v1], (jd_arr - jd_dep) * DAY_S, GM_KM3_S2["sun"])
    assert np.linalg.norm(end[:3] - mars[:3]) < 1.0 and np.linalg.norm(end[3:] - v2) < 1e-6
    assert 2.0 < np.linalg.norm(v1 - earth[3:]) < 4.5  # km/s: a 2026 window's departure excess speed


def _helio_world(eph, body: str, jd: float) -> np.ndarray:
    return world_matrix("ecliptic") @ (eph.barycentric_km(body, jd) - eph.barycentric_km("sun", jd)) / 1e6


def test_earth_mars_2026_leaves_the_earth_and_passes_mars(eph):
    tr = T.builtin("earth-mars-2026", eph)
    jd_arr = parse_epoch(T.EARTH_MARS_ARRIVAL)
    st = T.states(tr, [tr.jd0_tdb, tr.jd0_tdb + 30.0, jd_arr], eph)
    assert np.linalg.norm(st[0, :3] - _helio_world(eph, "earth", tr.jd0_tdb)) > 3.0  # 1e6 km: out of its sphere of influence
    assert np.linalg.norm(st[2, :3] - _helio_world(eph, "mars", jd_arr)) < 2.0  # ballistic, no correction: ~0.9e6 km
    assert 0.98 < np.linalg.norm(st[1, :3]) * 1e6 / AU_KM < 1.2


def test_the_cruises_keep_their_radius_and_jupiter_cruise_has_no_planet_near(eph):
    cruise = T.builtin("cruise-1au", eph)
    jd = cruise.jd0_tdb + np.arange(0.0, 30.01, 5.0)
    st = T.states(cruise, jd, eph)
    assert np.allclose(np.linalg.norm(st[:, :3], axis=1) * 1e6 / AU_KM, 1.0, atol=1e-3)
    earth = _helio_world(eph, "earth", cruise.jd0_tdb)
    lag = math.degrees(math.atan2(earth[1], earth[0]) - math.atan2(st[0, 1], st[0, 0])) % 360.0
    assert lag == pytest.approx(T.CRUISE_LAG_DEG, abs=0.01)
    far = T.builtin("jupiter-cruise", eph)
    jd = far.jd0_tdb + np.arange(0.0, 30.01, 5.0)
    st = T.states(far, jd, eph)
    assert np.allclose(np.linalg.norm(st[:, :3], axis=1) * 1e6 / AU_KM, T.JUPITER_CRUISE_AU, atol=1e-3)
    for body in ("mars", "jupiter", "saturn", "earth"):
        near = min(np.linalg.norm(st[k, :3] - _helio_world(eph, body, t)) for k, t in enumerate(jd))
        assert near * 1e6 / AU_KM > 1.5, body


def test_bad_trajectory_input_is_one_line(eph):
    with pytest.raises(ConfigError, match="--trajectory: 'venus-flyby' is not a built-in trajectory .*earth-mars-2026"):
        T.builtin("venus-flyby", eph)
    tr = T.builtin("cruise-1au", eph)
    with pytest.raises(ConfigError, match="sorted"):
        T.states(tr, [tr.jd0_tdb + 2.0, tr.jd0_tdb + 1.0], eph)
    with pytest.raises(ConfigError, match="--trajectory: .* outside the valid range"):
        T.states(tr, [tr.jd0_tdb, tr.jd0_tdb + 365.25 * 40], eph)
