"""The bound along an arc (starnav.observe_arc): issue 30's own estimate, its scaling, and a Monte-Carlo of its algebra."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starnav.errors import ConfigError
from starnav.observe_arc import arc_bound, state_transition
from starnav.sky import trajectories as T
from starnav.sky.ephemeris import load_ephemeris
from starnav.sky.gravity import Gravity

FOCAL_512 = 256.0 / math.tan(math.radians(30.0))  # 512 px across 60 deg
PLANETS = ("mercury", "venus", "earth", "mars", "jupiter", "saturn", "uranus", "neptune")


@pytest.fixture(scope="module")
def eph():
    return load_ephemeris()


@pytest.fixture(scope="module")
def earth_mars(eph):
    return T.builtin("earth-mars-2026", eph)


def test_the_issues_estimate_for_earth_mars(eph, earth_mars):
    """Issue 30: eight planets clear of the Sun every 6 h for 30 days at 0.01 px, 512 px / 60 deg: "about 320 km and
    0.17 m/s" (its Sun-only linearisation); the full gravity gives 355 km and 0.21 m/s."""
    b = arc_bound(earth_mars, 0.25, 30.0, 0.01, FOCAL_512, sun_exclusion_deg=0.0, beacons=PLANETS, eph=eph)
    assert len(b.jd_tdb) == 121 and np.all(b.sightings == 8)
    assert 250.0 < b.final_position_rss_km < 450.0
    assert 0.12 < b.final_velocity_rss_ms < 0.3
    # four times the focal length (2048 px): a quarter of it; 10 deg at 2048 px ("13 km if a 10 deg camera saw every body")
    sharp = arc_bound(earth_mars, 0.25, 30.0, 0.01, 4.0 * FOCAL_512, sun_exclusion_deg=0.0, beacons=PLANETS, eph=eph)
    assert sharp.final_position_rss_km == pytest.approx(b.final_position_rss_km / 4.0, rel=1e-6)
    narrow = 1024.0 / math.tan(math.radians(5.0))
    nav = arc_bound(earth_mars, 0.25, 30.0, 0.01, narrow, sun_exclusion_deg=0.0, beacons=PLANETS, eph=eph)
    assert 8.0 < nav.final_position_rss_km < 20.0


def test_the_sun_exclusion_blinds_and_jupiter_cruise_holds_far_less(eph, earth_mars):
    blind = arc_bound(earth_mars, 0.5, 30.0, 0.01, FOCAL_512, sun_exclusion_deg=45.0, eph=eph)
    clear = arc_bound(earth_mars, 0.5, 30.0, 0.01, FOCAL_512, sun_exclusion_deg=0.0, eph=eph)
    assert blind.sightings.mean() < clear.sightings.mean()
    assert blind.final_position_rss_km > clear.final_position_rss_km
    far = arc_bound(T.builtin("jupiter-cruise", eph), 0.5, 30.0, 0.01, FOCAL_512, eph=eph)
    assert far.final_position_rss_km > 10.0 * blind.final_position_rss_km


def test_the_bound_is_the_scatter_of_the_least_squares_estimate(eph, earth_mars):
    """Monte-Carlo: noisy lines of sight, the initial state by linear least squares, carried to the end: its scatter per
    axis equals the bound's 1-sigma (within the 300 trials' 10%)."""
    span, every, sigma = 10.0, 1.0, 2e-5  # rad
    b = arc_bound(earth_mars, every, span, sigma * FOCAL_512, FOCAL_512, sun_exclusion_deg=0.0, beacons=PLANETS, eph=eph)
    jd = earth_mars.jd0_tdb + np.arange(0.0, span + 1e-9, every)
    nominal, phi = state_transition(Gravity(eph, radiation=earth_mars.radiation), earth_mars.state_km_kms,
                                    earth_mars.jd0_tdb, jd)
    rows = []
    for k, t in enumerate(jd):  # the same measurement model, written out again
        for body in PLANETS:
            d = eph.barycentric_km(body, float(t)) - nominal[k, :3]
            rho = np.linalg.norm(d)
            u = d / rho
            e1 = np.cross(u, [0.0, 0.0, 1.0])
            e1 /= np.linalg.norm(e1)
            rows.append(np.stack([e1, np.cross(u, e1)]) / rho @ phi[k, :3, :])
    a = np.concatenate(rows)
    rng = np.random.default_rng(3)
    est = np.array([np.linalg.lstsq(a, rng.normal(0.0, sigma, a.shape[0]), rcond=None)[0] for _ in range(300)])
    final = est @ phi[-1].T
    assert np.allclose(final[:, :3].std(axis=0), b.position_sigma_km[-1], rtol=0.12)
    assert np.allclose(final[:, 3:].std(axis=0), b.velocity_sigma_kms[-1], rtol=0.12)


def test_impossible_arcs_are_one_line(eph, earth_mars):
    with pytest.raises(ConfigError, match="--every and --span must be positive"):
        arc_bound(earth_mars, 0.0, 30.0, 0.01, FOCAL_512, eph=eph)
    with pytest.raises(ConfigError, match="--trajectory: .* outside the valid range"):
        arc_bound(earth_mars, 30.0, 365.25 * 40, 0.01, FOCAL_512, eph=eph)


def test_observe_trajectory_prints_the_bound_and_writes_json(tmp_path, capsys):
    import json

    from starnav.observe import main

    out = tmp_path / "arc.json"
    assert main(["--trajectory", "earth-mars-2026", "--preset", "solar", "--resolution", "512", "--sigma", "0.01",
                 "--sun-exclusion", "0", "--every", "12h", "--span", "10d", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "trajectory earth-mars-2026: 21 frames, 10 days" in text and "443.4 px" in text
    got = json.loads(out.read_text())
    assert got["every_days"] == 0.5 and len(got["jd_tdb"]) == 21 and got["sightings"] == [9] * 21
    assert got["final_position_rss_km"] == pytest.approx(math.sqrt(sum(s * s for s in got["position_sigma_km"][-1])))
    for argv, word in ((["--trajectory", "mars-direct"], "--trajectory"), (["--trajectory", "cruise-1au", "--every", "0h"], "--every"),
                       (["--trajectory", "cruise-1au", "--span", "forever"], "--span")):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and word in err[0], err
